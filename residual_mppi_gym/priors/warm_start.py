"""Continue training a prior from another one's networks: the trainer's ``init_from`` (``--init-from``).

A prior that is nearly good enough (the shipped Hopper SAC falls in a few of 20 episodes) is
cheaper to improve by training on from its weights than by a longer run from scratch. Its
replay buffer is not shipped (too large to commit), so a warm start carries what the model
file has:

* the policy's networks: for SAC the actor, both critics and their target copies; for PPO the
  actor and the value network (SB3's ``policy.state_dict()``);
* SAC's learned entropy coefficient (``log_ent_coef``), so the first updates use the
  temperature the source ended with rather than SB3's initial 1.0;
* with observation normalization, the source's ``VecNormalize`` statistics, which the new run
  keeps updating.

The replay buffer and the optimizers' moments start empty. A shipped prior loads pickle-free
and hash-checked; any other folder goes through SB3's loader and needs ``trusted=True``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from stable_baselines3.common.callbacks import BaseCallback

from residual_mppi_gym.priors.loading import SHIPPED_PRIORS, read_prior_folder
from residual_mppi_gym.utils.integrity import sha256_file


@dataclass(frozen=True)
class WarmStart:
    """A loaded source prior.

    Attributes:
        model: Its SB3 model.
        vec_normalize: Its frozen ``VecNormalize`` statistics, or ``None``.
        path: Its ``model.zip``.
        sha256: The SHA-256 of that file (recorded in the new manifest).
    """

    model: Any
    vec_normalize: Any | None
    path: Path
    sha256: str

    def record(self, name: str) -> dict[str, Any]:
        """The manifest entry: what the run started from."""
        return {"from": name, "model_zip": str(self.path), "sha256": self.sha256}


def source_path(init_from: str) -> Path:
    """The ``model.zip`` that ``init_from`` names: a shipped prior's name, a prior folder or a zip."""
    shipped = SHIPPED_PRIORS / init_from / "model.zip"
    if "/" not in init_from and shipped.exists():
        return shipped
    path = Path(init_from)
    path = path if path.suffix == ".zip" else path / "model.zip"
    if not path.exists():
        names = sorted(p.name for p in SHIPPED_PRIORS.iterdir() if (p / "model.zip").exists())
        raise FileNotFoundError(
            f"init_from={init_from!r}: expected a shipped prior (one of {names}) or a prior folder, got no {path}"
        )
    return path


def load_warm_start(init_from: str, algo: str, *, trusted: bool = False) -> WarmStart:
    """Load the prior to continue from.

    Args:
        init_from: A shipped prior's name, a prior folder or its ``model.zip``.
        algo: The algorithm of the new run; the source must be the same.
        trusted: Allow SB3's own (unpickling) loader for a source that is not shipped.

    Raises:
        FileNotFoundError: no such prior.
        UntrustedFileError: a source outside the shipped priors without ``trusted``.
        ValueError: the source was trained with another algorithm.
    """
    path = source_path(init_from)
    model, vec = read_prior_folder(path if path.name != "model.zip" else path.parent, algo=algo, trusted=trusted)
    got = type(model).__name__
    if got.upper() != algo.upper():
        raise ValueError(f"init_from={init_from!r} is a {got} model, expected one of the new run's algorithm {algo.upper()}")
    return WarmStart(model=model, vec_normalize=vec, path=path, sha256=sha256_file(path))


def check_normalization(start: WarmStart, normalize: bool, init_from: str) -> None:
    """Refuse a warm start whose source reads other observations than the new run's policy would.

    Raises:
        ValueError: the source normalizes observations and the run does not, or the reverse.
    """
    if (start.vec_normalize is not None) != normalize:
        had = "was trained on normalized observations" if start.vec_normalize is not None else "reads raw observations"
        want = "normalize=True (--normalize)" if start.vec_normalize is not None else "normalize=False"
        raise ValueError(f"init_from={init_from!r} {had}: continue it with {want}, got normalize={normalize}")


def copy_statistics(start: WarmStart, normalizer: Any) -> None:
    """Start the run's ``VecNormalize`` from the source's observation (and return) statistics."""
    import copy

    source = start.vec_normalize
    if source is None:
        raise ValueError("copy_statistics needs a source with observation statistics (check_normalization first)")
    normalizer.obs_rms = copy.deepcopy(source.obs_rms)
    normalizer.ret_rms = copy.deepcopy(source.ret_rms)


def copy_networks(start: WarmStart, model: Any, init_from: str) -> None:
    """Load the source's networks (and SAC's entropy coefficient) into a freshly built ``model``.

    Raises:
        ValueError: the spaces or the network shapes differ (the message names the mismatch).
    """
    import torch

    source = start.model
    for what in ("observation_space", "action_space"):
        ours, theirs = getattr(model, what), getattr(source, what)
        if ours != theirs:
            raise ValueError(f"init_from={init_from!r}: its {what} is {theirs}, the new run's env has {ours}")
    try:
        model.policy.load_state_dict(source.policy.state_dict())
    except RuntimeError as exc:
        raise ValueError(
            f"init_from={init_from!r}: its networks do not fit the new run's (policy_kwargs must match the source's): {exc}"
        ) from exc
    theirs = getattr(source, "log_ent_coef", None)
    ours = getattr(model, "log_ent_coef", None)
    if isinstance(theirs, torch.Tensor) and isinstance(ours, torch.Tensor):
        with torch.no_grad():
            ours.copy_(theirs)


class CriticWarmup(BaseCallback):
    """Train the critic alone for the first ``steps`` env steps: the actor's parameters take no gradient.

    The paper's appendix: "the randomly initialized critic was trained alone with a fixed actor
    first. And then, both networks were trained together." SB3 resets every optimizer's learning
    rate from one schedule before each update (an actor learning rate of 0 would not last), so
    the actor is held by ``requires_grad=False`` instead (Adam leaves a parameter without a
    gradient untouched, its moments too), set on every env step from the step count (a resume
    sets it from the restored one).

    Args:
        steps: The last env step after which only the critic is updated.
    """

    def __init__(self, steps: int) -> None:
        super().__init__(verbose=0)
        self.steps = int(steps)

    def _apply(self) -> None:
        frozen = self.num_timesteps <= self.steps
        actor: Any = getattr(self.model, "actor")  # noqa: B009 - SAC's, not BaseAlgorithm's
        for param in actor.parameters():
            param.requires_grad_(not frozen)

    def _on_training_start(self) -> None:
        self._apply()

    def _on_step(self) -> bool:
        self._apply()
        return True


__all__ = [
    "CriticWarmup",
    "WarmStart",
    "check_normalization",
    "copy_networks",
    "copy_statistics",
    "load_warm_start",
    "source_path",
]
