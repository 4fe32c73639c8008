"""The paper's RL baselines on stock SB3: Residual-SAC (RQL) and Fulltask-SAC, checkpointed and resumable.

Run as a module::

    python -m residual_mppi_gym.pipelines.train_rl_baseline --task halfcheetah --method residual \
        --steps 200000 --out runs/rl_baselines/halfcheetah_residual_sac

Training, checkpoints, resume (and its trust rules), the final ``model.zip`` and ``manifest.json``
are :func:`residual_mppi_gym.pipelines.train_prior.train_prior`'s, with :class:`TrainingHooks` for what
differs; the manifest's ``"rl_baseline"`` says how to rebuild the policy (prior, ω′, scale), and
``rl_baseline.json`` in the output folder holds the settings a resume must share (another
setting refuses the folder, listing the differences; ``--steps`` may grow). Per-episode basic,
add-on and total returns on fixed seeds: :mod:`residual_mppi_gym.eval.rl_baselines`.

**Fulltask-SAC** (Sec. 4.1): SB3's SAC from scratch on the full task's reward ``ω·r + r_R``
(:class:`~residual_mppi_gym.wrappers.AddonRewardWrapper`), SB3's defaults (``ent_coef="auto"``).

**Residual-SAC**: a new SAC on RQL's augmented reward ``ω′·log π(u|x) + r_R`` (Sec. 2.1), which
needs the prior but not its reward (:class:`~residual_mppi_gym.wrappers.residual_sac.RQLRewardWrapper`),
initialised as the paper's "Residual-SAC Training" appendix says: the SAC outputs an additive
correction ``a`` to the prior's action and the env executes ``u = clip(mode π(x) + a)``
(:class:`~residual_mppi_gym.wrappers.residual_sac.ResidualActionWrapper`, ``log π`` scored at
that executed ``u``); the actor's last layer starts at zero (:func:`init_residual_actor`: its mean
head is zero, so the deterministic policy *is* the prior's mode); the randomly initialised critic
learns alone for ``warmup_steps`` with the actor fixed (:class:`CriticWarmup`), then both learn.

**The entropy weights.** Let the prior be max-ent optimal for ``r`` with entropy weight ``α``:
``π(u|x) = exp((Q*(x,u) − V*(x))/α)`` (the paper's Appendix A, Eq. for π*). The customized policy
is to be max-ent optimal for ``ω·r + r_R`` with its own entropy weight ``α̂``. Substituting
``ω·Q* = ω·α·log π + ω·V*`` into the soft Bellman equation of the full task, the ``ω·V*`` terms
cancel against the next state's and what is left is the soft Bellman equation of the reward
``ω·α·log π(u|x) + r_R`` with entropy weight ``α̂``: the augmented MDP, with **ω′ = ω·α**
(RQL's appendix, as Sec. 2.1 cites it; that appendix is not in this repository, the derivation is
written out in ``docs/rl_baselines.md``). So:

* ``prior_weight`` (ω′) defaults to ``ω·α`` with ``α`` the prior's own SAC entropy coefficient,
  read from its model (the shipped HalfCheetah SAC ended training at ``α = 0.117``, Hopper's ``hopper_sac_v2`` at
  ``0.074``). A PPO prior (Swimmer, Ant) has no such ``α``: pass ``prior_weight`` (the values used for
  them, and why: ``docs/rl_baselines.md``, "ω′ for a PPO prior"). The planning
  table's ω′ (1e-7 for HalfCheetah) is not this number: the planner divides its scores by its
  own temperature ``λ``, and its ω′ was tuned for that.
* ``α̂``, the residual SAC's ``ent_coef``, is not fixed by RQL: any ``α̂`` defines a customization
  problem. The default fixes it to **ω′** (``ent_coef="prior_weight"``): the full task at the
  prior's own temperature (``ω·r + r_R`` at ``ω·α`` is ``r + r_R/ω`` at ``α``), and with
  ``r_R = 0`` the augmented problem's optimum is then exactly the prior (the reward
  ``ω′·(log π − log π̂)`` is minus ω′ times a KL divergence), so the residual starts at the
  optimum of the problem without add-on. ``"auto"`` (SB3's tuning to entropy ``−m``) and fixed
  numbers are offered.

SB3's SAC maximizes the entropy of the residual ``a``; ``u = mode π(x) + a`` is a shift by a
function of ``x``, so the two entropies are equal where the clip is inactive (and differ by the
constant log-Jacobian of SB3's ``[-1, 1]`` scaling, which changes no policy).
"""

from __future__ import annotations

import argparse
import functools
import json
import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Literal

import gymnasium as gym

from residual_mppi_gym.errors import UntrustedFileError
from residual_mppi_gym.pipelines.prior_config import PriorTrainingConfig, TrainingHooks
from residual_mppi_gym.pipelines.replay_refill import DEFAULT_REFILL_STEPS
from residual_mppi_gym.pipelines.train_prior import train_prior
from residual_mppi_gym.pipelines.trainer_arguments import add_refill_argument, add_resume_trust_argument
from residual_mppi_gym.priors.warm_start import CriticWarmup  # (moved there; still importable from here)
from residual_mppi_gym.tasks import get_task
from residual_mppi_gym.tasks.base import Task
from residual_mppi_gym.utils.integrity import read_sealed_json
from residual_mppi_gym.utils.io import atomic_write_json
from residual_mppi_gym.utils.pipeline import add_config_arguments, config_from_args, reproduce_command

Method = Literal["residual", "fulltask"]
#: The settings file a resume compares (beside ``checkpoints/``).
SETTINGS = "rl_baseline.json"
#: Fields a resume may change: they change how long or how verbosely, not what is trained.
_RESUMABLE_CHANGES = ("total_steps", "checkpoint_every", "eval_episodes", "torch_threads")


@dataclass(frozen=True)
class RLBaselineConfig:
    """How to train one RL baseline of the paper's Table 1.

    Attributes:
        task: The task preset (halfcheetah, hopper, swimmer, ant): env, add-on r_R, ω and the shipped prior.
        method: "residual" (Residual-SAC on RQL's ω′·log π + r_R, residual actions on the prior) or
            "fulltask" (Fulltask-SAC on ω·r + r_R, from scratch).
        total_steps: Environment steps to train for.
        seed: Seed of SAC and the env.
        checkpoint_every: Steps between checkpoints (model and replay buffer).
        warmup_steps: Residual-SAC: env steps during which only the critic learns, the actor fixed at the
            prior (0: none); the actor's first update follows env step warmup_steps + 1.
        prior_weight: Residual-SAC: ω′ of the augmented reward; unset: ω·α with α the prior's own SAC entropy
            coefficient (RQL's relation, see the module docstring; needs a SAC/TQC prior).
        ent_coef: SAC's entropy coefficient: "prior_weight" (fixed to ω′, Residual-SAC's default), "auto"
            (SB3's tuning, Fulltask-SAC's default), "auto_<initial>", or a number.
        residual_scale: Residual-SAC: the residual's range in SB3's normalized units, ±scale·(high − low)/2
            (2: every action is reachable from every prior action).
        initial_log_std: Residual-SAC: the actor's log-std head starts with zero weights and this bias (−1.7
            puts the executed actions' spread at scale 2 near the shipped HalfCheetah prior's own, log-std −1.0).
        eval_episodes: Episodes of the deterministic policy for the manifest's return (of the training reward).
        torch_threads: torch.set_num_threads for the training process.
        env_kwargs: Keyword arguments of gym.make, over the task's own.
        algo_kwargs: SAC's constructor arguments (SB3's defaults otherwise; ent_coef is the field above).
    """

    task: str
    method: Method = "residual"
    total_steps: int = 200_000
    seed: int = 0
    checkpoint_every: int = 25_000
    warmup_steps: int = 10_000
    prior_weight: float | None = None
    ent_coef: str | None = None
    residual_scale: float = 2.0
    initial_log_std: float = -1.7
    eval_episodes: int = 5
    torch_threads: int = 1
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    algo_kwargs: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        get_task(self.task)  # a clear KeyError listing the tasks
        if self.method not in ("residual", "fulltask"):
            raise ValueError(f"method must be 'residual' or 'fulltask', got {self.method!r}")
        if self.total_steps <= 0 or self.checkpoint_every <= 0 or self.eval_episodes <= 0:
            raise ValueError(
                "total_steps, checkpoint_every and eval_episodes must be positive, got "
                f"{self.total_steps}, {self.checkpoint_every} and {self.eval_episodes}"
            )
        if self.warmup_steps < 0:
            raise ValueError(f"warmup_steps must be >= 0, got {self.warmup_steps}")
        if self.prior_weight is not None and not (math.isfinite(self.prior_weight) and self.prior_weight >= 0):
            raise ValueError(f"prior_weight ω′ must be finite and >= 0, got {self.prior_weight}")
        if not self.residual_scale > 0:
            raise ValueError(f"residual_scale must be positive, got {self.residual_scale}")
        if "ent_coef" in self.algo_kwargs:
            raise ValueError("set the entropy coefficient with ent_coef=..., not algo_kwargs['ent_coef']")
        if self.ent_coef is not None:
            _sb3_ent_coef(self.ent_coef, 0.0)  # refuses a malformed value now
        if self.ent_coef == "prior_weight" and self.method == "fulltask":
            raise ValueError("ent_coef='prior_weight' is Residual-SAC's (ω′); Fulltask-SAC has no prior: use 'auto' or a number")


def _sb3_ent_coef(value: str, prior_weight: float) -> float | str:
    """SB3's ``ent_coef`` for a config's ``ent_coef`` string."""
    if value == "prior_weight":
        return float(prior_weight)
    if value == "auto" or value.startswith("auto_"):
        if value != "auto":
            float(value[len("auto_") :])  # SB3 parses it the same way
        return value
    try:
        number = float(value)
    except ValueError:
        raise ValueError(f"ent_coef must be 'prior_weight', 'auto', 'auto_<initial>' or a number, got {value!r}") from None
    if not (math.isfinite(number) and number >= 0):
        raise ValueError(f"a fixed ent_coef must be finite and >= 0, got {value!r}")
    return number


def prior_entropy_coefficient(prior: Any) -> float | None:
    """The SAC/TQC prior's own entropy weight ``α`` (its final ``ent_coef``), ``None`` for other algorithms.

    Args:
        prior: An SB3 model, or a loaded prior wrapping one (``NormalizedSB3Model``, ``SB3Prior``).
    """
    model = getattr(prior, "model", prior)
    log_ent_coef = getattr(model, "log_ent_coef", None)
    if log_ent_coef is not None:  # "auto": the tuned value
        return float(log_ent_coef.detach().exp().reshape(-1)[0])
    fixed = getattr(model, "ent_coef_tensor", None)
    if fixed is not None:
        return float(fixed.reshape(-1)[0])
    return None


def resolve_weights(config: RLBaselineConfig, task: Task, prior: Any | None) -> dict[str, Any]:
    """``ω``, the prior's ``α``, ``ω′`` and SB3's ``ent_coef`` for ``config`` (the module docstring says why).

    Raises:
        ValueError: Residual-SAC without ``prior_weight`` on a prior with no entropy coefficient (PPO).
    """
    if config.method == "fulltask":
        return {"basic_weight": task.basic_weight, "ent_coef": _sb3_ent_coef(config.ent_coef or "auto", 0.0)}
    alpha = prior_entropy_coefficient(prior)
    if config.prior_weight is not None:
        weight = float(config.prior_weight)
    elif alpha is None:
        raise ValueError(
            f"task {task.name!r}: its prior {task.prior!r} is {type(getattr(prior, 'model', prior)).__name__}, which has "
            "no max-ent entropy weight α to derive ω′ = ω·α from: pass prior_weight (--prior-weight; "
            "docs/rl_baselines.md, 'ω′ for a PPO prior', chose 0.0046 for swimmer and 0.035 for ant)"
        )
    else:
        weight = task.basic_weight * alpha
    return {
        "basic_weight": task.basic_weight,
        "prior_entropy_coefficient": alpha,
        "prior_weight": weight,
        "prior_weight_from": "given" if config.prior_weight is not None else "ω·α of the prior",
        "ent_coef": _sb3_ent_coef(config.ent_coef or "prior_weight", weight),
    }


def init_residual_actor(model: Any, log_std: float) -> None:
    """Zero the SAC actor's last layer: its mean head (weights and bias), and its log-std head's weights.

    The deterministic residual is then ``tanh(0) = 0``: the policy starts as the prior's mode. The
    log-std head's bias is set to ``log_std`` (the exploration around the prior at the start).

    Raises:
        TypeError: not an SB3 SAC/TQC actor (``mu`` and ``log_std`` linear heads, no gSDE).
    """
    import torch

    actor = getattr(model, "actor", None)
    mu, log_std_head = getattr(actor, "mu", None), getattr(actor, "log_std", None)
    if not isinstance(mu, torch.nn.Linear) or not isinstance(log_std_head, torch.nn.Linear) or getattr(actor, "use_sde", False):
        raise TypeError(f"init_residual_actor needs an SB3 SAC/TQC model without gSDE, got {type(model).__name__}")
    with torch.no_grad():
        mu.weight.zero_()
        mu.bias.zero_()
        log_std_head.weight.zero_()
        log_std_head.bias.fill_(float(log_std))


def _residual_env(
    env: gym.Env, *, prior: Any, addon_reward: Any, prior_weight: float, scale: float
) -> gym.Env:  # a module function: make_vec_env's wrapper_class
    from residual_mppi_gym.wrappers.residual_sac import ResidualActionWrapper, RQLRewardWrapper

    return ResidualActionWrapper(RQLRewardWrapper(env, prior, addon_reward, prior_weight), prior, scale=scale)


def _fulltask_env(env: gym.Env, *, addon_reward: Any, weight: float) -> gym.Env:
    from residual_mppi_gym.wrappers.addon import AddonRewardWrapper

    return AddonRewardWrapper(env, addon_reward, weight=weight)


def training_env_wrapper(config: RLBaselineConfig, task: Task, prior: Any | None, weights: dict[str, Any]) -> Any:
    """The function wrapping each training (and evaluation) env: ``env -> env`` with the method's reward and actions."""
    if config.method == "fulltask":
        return functools.partial(_fulltask_env, addon_reward=task.addon_reward, weight=weights["basic_weight"])
    return functools.partial(
        _residual_env,
        prior=prior,
        addon_reward=task.addon_reward,
        prior_weight=weights["prior_weight"],
        scale=config.residual_scale,
    )


def _settings(config: RLBaselineConfig) -> dict[str, Any]:
    return {k: v for k, v in asdict(config).items() if k not in _RESUMABLE_CHANGES}


def _check_settings(out: Path, config: RLBaselineConfig, prior_sha256: str | None) -> None:
    """Write the settings file, or refuse a folder trained with other settings (listing them)."""
    settings = _settings(config)
    wanted = {"format": "residual_mppi_gym.rl_baseline/1", "settings": settings, "prior_sha256": prior_sha256}
    path = out / SETTINGS
    if path.exists():
        found = read_sealed_json(path, "RL-baseline settings file", "use another --out")
        if found != json.loads(json.dumps(wanted)):
            before = {**found.get("settings", {}), "prior_sha256": found.get("prior_sha256")}
            now = {**settings, "prior_sha256": prior_sha256}
            diff = {k: (before.get(k), now.get(k)) for k in sorted(set(before) | set(now)) if before.get(k) != now.get(k)}
            raise ValueError(f"{out} was trained with other settings ({path}): {diff} (was, now); use another --out")
        return
    if (out / "checkpoints").exists() and any((out / "checkpoints").glob("model_*_steps.zip")):
        raise ValueError(f"{out}/checkpoints holds checkpoints but no {SETTINGS}: not an RL-baseline run, use another --out")
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_json(path, wanted, sealed=True)


def run_info(config: RLBaselineConfig, task: Task, prior_sha256: str | None, weights: dict[str, Any]) -> dict[str, Any]:
    """The manifest's ``"rl_baseline"`` section: how to rebuild the trained policy (method, task, prior, ω′, scale).

    Args:
        config: The run's settings.
        task: Its task.
        prior_sha256: The SHA-256 of the prior's ``model.zip`` (Residual-SAC), else ``None``.
        weights: :func:`resolve_weights` of the run.
    """
    residual = config.method == "residual"
    return {
        "method": config.method,
        "label": "residual-sac" if residual else "fulltask-sac",
        "task": task.name,
        "reward": "ω′·log π_prior(u|x) + r_R (RQL's augmented reward)" if residual else "ω·r + r_R (the full task)",
        "prior": task.prior if residual else None,
        "prior_sha256": prior_sha256,
        "residual_scale": config.residual_scale if residual else None,
        "warmup_steps": config.warmup_steps if residual else None,
        "initial_log_std": config.initial_log_std if residual else None,
        "config": asdict(config),
        **weights,
    }


def read_unfinished_run(out_dir: str | Path) -> dict[str, Any]:
    """The ``"rl_baseline"`` section of a run still training (no manifest yet), rebuilt from ``rl_baseline.json``.

    Its checkpoints can then be evaluated while the run goes on (the 200K row of a longer run).
    ``config`` holds the run's settings with ``total_steps`` and the other resumable fields at
    their defaults (the settings file does not record them), and ``"unfinished": True``.

    Raises:
        FileNotFoundError: ``out_dir`` has no ``rl_baseline.json``.
        CorruptFileError: it is not a settings file of this trainer.
    """
    from residual_mppi_gym.errors import CorruptFileError

    path = Path(out_dir) / SETTINGS
    if not path.exists():
        raise FileNotFoundError(f"expected an RL-baseline run's {SETTINGS} at {path}, got no such file")
    try:
        found = read_sealed_json(path, "RL-baseline settings file", "delete it and train again")
    except CorruptFileError as exc:
        raise CorruptFileError(f"{path} is not an RL-baseline settings file ({exc})") from exc
    try:
        settings, prior_sha256 = found["settings"], found["prior_sha256"]
        config = RLBaselineConfig(**settings)
    except (KeyError, TypeError) as exc:
        raise CorruptFileError(f"{path} is not an RL-baseline settings file ({type(exc).__name__}: {exc})") from exc
    task = get_task(config.task)
    prior = task.load_prior() if config.method == "residual" else None
    return {**run_info(config, task, prior_sha256, resolve_weights(config, task, prior)), "unfinished": True}


def train_rl_baseline(
    config: RLBaselineConfig,
    out_dir: str | Path,
    *,
    command: str | None = None,
    trusted: bool = False,
    callbacks: Sequence[Any] = (),
    refill_steps: int = DEFAULT_REFILL_STEPS,
) -> dict[str, Any]:
    """Train (or resume) Residual-SAC or Fulltask-SAC; write ``model.zip`` and ``manifest.json``.

    Args:
        config: What to train.
        out_dir: Output folder; its checkpoints are resumed from (same settings only).
        command: The command line the manifest records.
        trusted: Resume from checkpoints the record does not list (see
            :func:`~residual_mppi_gym.pipelines.train_prior.train_prior`).
        callbacks: More SB3 callbacks (logging, or a test's interruption).
        refill_steps: A resume from a checkpoint without its replay buffer collects this many steps
            first (:func:`~residual_mppi_gym.pipelines.replay_refill.refill_replay_buffer`).

    Returns:
        The manifest.

    Raises:
        ValueError: the folder holds a run with other settings, or ω′ cannot be derived.
    """
    task = get_task(config.task)
    prior, prior_sha256 = None, None
    if config.method == "residual":
        from residual_mppi_gym.assets import prior_manifest

        prior = task.load_prior()
        prior_sha256 = prior_manifest(task.prior)["files"]["model.zip"]["sha256"]
    weights = resolve_weights(config, task, prior)
    out = Path(out_dir)
    _check_settings(out, config, prior_sha256)
    base = PriorTrainingConfig(
        env_id=task.env_id,
        algo="SAC",
        total_steps=config.total_steps,
        seed=config.seed,
        checkpoint_every=config.checkpoint_every,
        eval_episodes=config.eval_episodes,
        env_kwargs={**task.env_kwargs, **config.env_kwargs},
        algo_kwargs={**config.algo_kwargs, "ent_coef": weights["ent_coef"]},
        torch_threads=config.torch_threads,
    )
    info = run_info(config, task, prior_sha256, weights)
    reward = info["reward"]
    extra: list[Any] = list(callbacks)
    prepare = None
    if config.method == "residual":
        prepare = functools.partial(init_residual_actor, log_std=config.initial_log_std)
        extra.insert(0, CriticWarmup(config.warmup_steps))
    hooks = TrainingHooks(
        wrap_env=training_env_wrapper(config, task, prior, weights),
        prepare_model=prepare,
        callbacks=extra,
        manifest={"rl_baseline": info, "eval_return_of": f"the training reward, {reward}"},
    )
    return train_prior(base, out, command=command, trusted=trusted, hooks=hooks, refill_steps=refill_steps)


def main(argv: Sequence[str] | None = None) -> None:
    """Command-line entry point."""
    parser = argparse.ArgumentParser(description=(__doc__ or "").split("\n")[0])
    add_config_arguments(parser, RLBaselineConfig, flags={"total_steps": "--steps"}, required=("task",))
    parser.add_argument("--out", required=True)
    add_resume_trust_argument(parser)
    add_refill_argument(parser)
    args = parser.parse_args(argv)
    config = config_from_args(RLBaselineConfig, args)
    command = reproduce_command("python -m residual_mppi_gym.pipelines.train_rl_baseline", argv)
    try:
        manifest = train_rl_baseline(config, args.out, command=command, trusted=args.trusted, refill_steps=args.refill_steps)
    except (UntrustedFileError, ValueError) as exc:
        parser.error(str(exc))
    keys = ("env_id", "total_steps", "eval_return_mean", "eval_return_std", "train_seconds_last_run", "train_steps_last_run")
    print(json.dumps({**{k: manifest.get(k) for k in keys}, "method": config.method, "task": config.task}))


if __name__ == "__main__":
    from residual_mppi_gym.utils.cli_args import run_module

    run_module(main, "python -m residual_mppi_gym.pipelines.train_rl_baseline")


__all__ = [
    "SETTINGS",
    "CriticWarmup",
    "RLBaselineConfig",
    "init_residual_actor",
    "prior_entropy_coefficient",
    "read_unfinished_run",
    "resolve_weights",
    "run_info",
    "train_rl_baseline",
    "training_env_wrapper",
]
