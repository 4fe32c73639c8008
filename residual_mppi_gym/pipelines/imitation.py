"""Behaviour cloning: an imitation-learned, max-entropy-style prior from an expert SB3 SAC policy.

Residual-MPPI needs a *stochastic* prior with a log-likelihood (Appendix "Residual-MPPI with IL
prior": the paper's IL priors were made with GAIL from its RL experts). This module makes one
by maximum likelihood instead:

1. **Demonstrations.** The expert acts with actions *sampled* from its own distribution
   (``predict(deterministic=False)``), so the clone sees the spread of the expert's actions,
   not only its mode. Observations, actions and episode ids go into a ``TransitionDataset``.
2. **Cloning.** A fresh SB3 ``SAC`` with the expert's ``policy_kwargs`` (same squashed
   Gaussian actor) maximises ``(1/N) Σ log π_θ(a_i|x_i)`` over the demonstrations, with SB3's
   own ``SquashedDiagGaussianDistribution`` on ``actor.get_action_dist_params`` (targets clamped
   to ``±(1 − boundary_eps)``, as :class:`~residual_mppi_gym.priors.SB3Prior` scores them).
   Whole episodes are held out for validation; the best validation weights are kept and
   training stops early when they stop improving.
3. **Files.** The clone is saved as an ordinary SAC ``model.zip`` (load it with
   ``residual_mppi_gym.assets.load_prior(path=..., trusted=True)`` or
   ``SB3Prior.from_file(..., trusted=True)``); the manifest carries the plain data that loads it
   with nothing unpickled once shipped (``"sb3"``) and the files' SHA-256s (``"files"``). Only the
   actor is trained: **the critic is untrained**, so the ``"valued"`` objective (which reads
   the prior's critic) must not be used with a clone. The manifest says so.

**Trust.** An expert given as a path (a SAC ``model.zip`` or a prior folder) is loaded with
SB3's own loader, which unpickles the zip's serialized entries and can execute code: it needs
``trusted=True`` (``--trusted``), only for files you made or trust. A shipped expert (by name)
loads pickle-free and hash-checked.

Run as a module::

    python -m residual_mppi_gym.pipelines.imitation --expert halfcheetah_sac --episodes 50 --out runs/halfcheetah_bc
    python -m residual_mppi_gym.pipelines.imitation --expert runs/my_sac/model.zip --trusted --env-id HalfCheetah-v5 --out runs/bc

``--out`` receives ``model.zip`` and ``manifest.json``; the demonstrations go to
``--demonstrations`` (default ``OUT/demonstrations.npz``, with a ``.json`` of how they were
made), which a rerun with the same expert, episodes and seed reuses instead of collecting
them again.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import gymnasium as gym
import numpy as np
import torch
from tqdm.auto import tqdm

from residual_mppi_gym.errors import NonFiniteModelError, UntrustedFileError
from residual_mppi_gym.priors.base import check_same_box, require_box
from residual_mppi_gym.utils.early_stopping import TrainingHistory, train_with_early_stopping
from residual_mppi_gym.utils.finite import require_finite_action, require_finite_model
from residual_mppi_gym.utils.integrity import read_sealed_json
from residual_mppi_gym.utils.io import atomic_path, atomic_write_json
from residual_mppi_gym.utils.pipeline import add_config_arguments, config_from_args, reproduce_command, write_manifest
from residual_mppi_gym.utils.provenance import machine_description

if TYPE_CHECKING:  # the dynamics package imports priors.base: import it lazily, not at module load
    from residual_mppi_gym.dynamics.dataset import TransitionDataset

Tensor = torch.Tensor


@dataclass(frozen=True)
class BehaviourCloningConfig:
    """How to fit the clone's actor to the demonstrations.

    Attributes:
        batch_size: Demonstration pairs ``(x, a)`` per gradient step.
        learning_rate: Adam's learning rate.
        max_steps: Gradient steps at most.
        eval_every: Gradient steps between validation evaluations.
        patience: Evaluations without a better validation log-likelihood before stopping.
        val_fraction: Share of demonstration *episodes* held out for validation (> 0: early
            stopping and the choice of weights need it).
        boundary_eps: Target actions are clamped to ``±(1 − boundary_eps)`` (SB3 scale) before
            their log-prob: SAC's density at exactly ±1 is degenerate.
        grad_clip: Max gradient norm (``None``: no clipping).
        seed: Seed of the split and the batch sampling.
        progress: Show a tqdm progress bar.
    """

    batch_size: int = 256
    learning_rate: float = 1e-3
    max_steps: int = 20_000
    eval_every: int = 500
    patience: int = 8
    val_fraction: float = 0.1
    boundary_eps: float = 1e-3
    grad_clip: float | None = 10.0
    seed: int = 0
    progress: bool = True

    def __post_init__(self) -> None:
        for name in ("batch_size", "max_steps", "eval_every", "patience"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"BehaviourCloningConfig.{name} must be an integer >= 1, got {value!r}")
        if not 0 < self.val_fraction < 1:
            raise ValueError(f"BehaviourCloningConfig.val_fraction must be in (0, 1), got {self.val_fraction}")
        if not 0 < self.boundary_eps < 1:
            raise ValueError(f"BehaviourCloningConfig.boundary_eps must be in (0, 1), got {self.boundary_eps}")
        if not (np.isfinite(self.learning_rate) and self.learning_rate > 0):
            raise ValueError(f"BehaviourCloningConfig.learning_rate must be > 0, got {self.learning_rate}")
        if self.grad_clip is not None and not self.grad_clip > 0:
            raise ValueError(f"BehaviourCloningConfig.grad_clip must be > 0 or None, got {self.grad_clip}")


def _check_sac(model: Any, what: str) -> None:
    from stable_baselines3 import SAC

    if not isinstance(model, SAC):
        raise TypeError(
            f"behaviour cloning here fits an SB3 SAC actor (a squashed Gaussian); the {what} must be a SAC model, "
            f"got {type(model).__name__}"
        )
    if model.policy.actor.use_sde:
        raise NotImplementedError(f"the {what} uses gSDE (use_sde=True), which behaviour cloning does not support")


def collect_demonstrations(
    expert: Any,
    env: gym.Env,
    episodes: int,
    *,
    seed: int = 0,
    progress: bool = True,
) -> TransitionDataset:
    """Run ``episodes`` whole episodes of the expert, sampling its actions from its own distribution.

    Episode ``i`` is reset with seed ``seed + i``; the expert's sampling is seeded with ``seed``.

    Args:
        expert: An SB3 model (``predict(obs, deterministic=False)`` samples it).
        env: The env it acts in (Box spaces; its time limit ends the episodes).
        episodes: Episodes to run.
        seed: Seed of the resets and of the expert's sampling.
        progress: Show a tqdm progress bar.

    Returns:
        The transitions, ``obs`` ``(N, n)``, ``action`` ``(N, m)`` in the env's units, with
        episode ids ``0 … episodes−1`` and the env's rewards.
    """
    from residual_mppi_gym.dynamics.dataset import TransitionDataset

    if isinstance(episodes, bool) or not isinstance(episodes, int) or episodes < 1:
        raise ValueError(f"episodes must be an integer >= 1, got {episodes!r}")
    box = require_box(env.action_space, "env action space")
    limit = env.spec.max_episode_steps if env.spec is not None else None
    if not limit:
        raise ValueError("collect_demonstrations runs whole episodes: the env needs a time limit (max_episode_steps)")
    data = TransitionDataset(env.observation_space, box, capacity=episodes * limit)
    expert.set_random_seed(seed)
    bar = tqdm(range(episodes), desc="demonstrations", disable=not progress, leave=False)
    for episode in bar:
        obs, _ = env.reset(seed=seed + episode)
        done = False
        while not done:
            action, _ = expert.predict(obs, deterministic=False)
            action = require_finite_action(action, "the expert's sampled action (collect_demonstrations)")
            action = np.clip(action, box.low, box.high).astype(box.dtype)
            next_obs, reward, terminated, truncated, _ = env.step(action)
            data.add(obs, action, next_obs, float(reward), bool(terminated), bool(truncated))
            obs, done = next_obs, terminated or truncated
        data.end_episode()
    bar.close()
    return data


def episode_returns(data: TransitionDataset) -> np.ndarray:
    """``(E,)`` undiscounted return of each episode in ``data`` (in episode-id order)."""
    arrays = data.arrays()
    ids, inverse = np.unique(arrays["episode"], return_inverse=True)
    return np.bincount(inverse, weights=arrays["reward"].astype(np.float64), minlength=len(ids))


def make_clone(expert: Any, env: gym.Env, seed: int = 0) -> Any:
    """A fresh, untrained SB3 SAC with the expert's ``policy_kwargs`` (same actor architecture).

    Args:
        expert: The SB3 SAC expert.
        env: The env the clone will act in (must have the expert's spaces).
        seed: Seed of the clone's initial weights.
    """
    from stable_baselines3 import SAC

    _check_sac(expert, "expert")
    check_same_box(expert.action_space, require_box(env.action_space, "env action space"), "clone vs expert actions")
    if env.observation_space.shape != expert.observation_space.shape:
        raise ValueError(
            f"the env's observations have shape {env.observation_space.shape}, the expert's {expert.observation_space.shape}"
        )
    return SAC("MlpPolicy", env, policy_kwargs=dict(expert.policy_kwargs), seed=seed, device="cpu", verbose=0)


def clone_log_prob(actor: Any, obs: Tensor, actions: Tensor) -> Tensor:
    """``log π_θ(a|x)`` of an SB3 SAC actor, differentiable in its weights.

    Args:
        actor: ``model.policy.actor`` of a SAC model.
        obs: ``(N, n)`` observations.
        actions: ``(N, m)`` actions in SB3's ``[-1, 1]`` scale, strictly inside it.

    Returns:
        ``(N,)`` log-densities (SB3's squashed-Gaussian log-prob, tanh correction included).
    """
    from stable_baselines3.common.distributions import SquashedDiagGaussianDistribution

    mean, log_std, _ = actor.get_action_dist_params(obs)
    return SquashedDiagGaussianDistribution(actions.shape[-1]).proba_distribution(mean, log_std).log_prob(actions)


def _pairs(clone: Any, data: TransitionDataset, starts: np.ndarray, boundary_eps: float) -> tuple[Tensor, Tensor]:
    """``(N, n)`` observations and ``(N, m)`` clamped SB3-scale actions of the slots ``starts``."""
    batch = data.windows(starts, 1)
    actions = clone.policy.scale_action(batch.actions[:, 0].numpy())
    bound = 1.0 - boundary_eps
    return batch.obs.float(), torch.as_tensor(np.clip(actions, -bound, bound), dtype=torch.float32)


@torch.no_grad()
def _mean_log_prob(actor: Any, obs: Tensor, actions: Tensor, chunk: int = 65_536) -> float:
    total = sum(clone_log_prob(actor, obs[i : i + chunk], actions[i : i + chunk]).sum().item() for i in range(0, len(obs), chunk))
    return total / len(obs)


def behaviour_cloning(clone: Any, data: TransitionDataset, config: BehaviourCloningConfig | None = None) -> TrainingHistory:
    """Fit ``clone``'s actor to ``data`` by maximum likelihood; keep the best validation weights.

    Example:
        >>> import gymnasium as gym, numpy as np
        >>> from stable_baselines3 import SAC
        >>> from residual_mppi_gym.dynamics import TransitionDataset
        >>> env = gym.make("Pendulum-v1")
        >>> data = TransitionDataset(env.observation_space, env.action_space)
        >>> rng = np.random.default_rng(0)
        >>> for t in range(400):  # the expert: a = 2·tanh(x₀ + 0.3ε), episodes of 100 steps
        ...     x = rng.normal(size=3).astype(np.float32)
        ...     a = 2 * np.tanh([x[0] + 0.3 * rng.normal()])
        ...     data.add(x, a, x, 0.0, False, t % 100 == 99)
        >>> clone = SAC("MlpPolicy", env, seed=0)
        >>> history = behaviour_cloning(clone, data, BehaviourCloningConfig(max_steps=20, eval_every=10, progress=False))
        >>> history.steps, history.best_step > 0  # step 0 is the untrained clone: the kept weights are better
        (20, True)

    Args:
        clone: An SB3 SAC model (its actor is trained in place; the critic is left alone).
        data: Demonstrations (``obs``, ``action`` in the env's units, episode ids); at least
            two episodes, so that one can be held out.
        config: Training settings.

    Returns:
        The :class:`~residual_mppi_gym.utils.early_stopping.TrainingHistory`: its scores are the mean
        log-likelihood ``log π(a|x)`` (``val``'s step 0 is the untrained clone), ``train_size`` and ``val_size``
        the demonstration pairs on each side.

    Raises:
        ValueError: fewer than two demonstration episodes, or no pair left on a side.
        SpaceMismatchError: the demonstrations were made for other spaces than the clone's.
        NonFiniteDataError: a demonstration row is not finite (named with its episode, step and field).
        NonFiniteModelError: the trained actor's weights are not finite; it is given back its
            weights from before the call.
    """
    from residual_mppi_gym.dynamics.training import split_episodes

    config = config or BehaviourCloningConfig()
    _check_sac(clone, "clone")
    check_same_box(clone.action_space, data.action_space, "demonstration actions vs the clone's")
    if data.observation_space.shape != clone.observation_space.shape:
        raise ValueError(
            f"demonstration observations have shape {data.observation_space.shape}, the clone's {clone.observation_space.shape}"
        )
    data.check_finite("the demonstrations")
    n_episodes = len(data.episode_ids())
    if n_episodes < 2:
        raise ValueError(f"behaviour cloning holds out whole episodes: give at least 2 demonstration episodes, got {n_episodes}")
    train_starts, val_starts = split_episodes(data, 1, config.val_fraction, config.seed)
    if len(train_starts) == 0 or len(val_starts) == 0:
        raise ValueError(f"the split left {len(train_starts)} training and {len(val_starts)} held-out pairs; give more episodes")
    train_obs, train_act = _pairs(clone, data, train_starts, config.boundary_eps)
    val_obs, val_act = _pairs(clone, data, val_starts, config.boundary_eps)
    actor = clone.policy.actor
    initial = {k: v.detach().clone() for k, v in actor.state_dict().items()}
    optimizer = torch.optim.Adam(actor.parameters(), lr=config.learning_rate)
    rng = np.random.default_rng(config.seed)
    actor.set_training_mode(False)
    untrained = _mean_log_prob(actor, val_obs, val_act)  # the untrained clone: step 0, what later weights must beat
    actor.set_training_mode(True)

    def step() -> float:
        idx = torch.as_tensor(rng.integers(0, len(train_obs), config.batch_size))
        loss = -clone_log_prob(actor, train_obs[idx], train_act[idx]).mean()
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        if config.grad_clip is not None:
            torch.nn.utils.clip_grad_norm_(actor.parameters(), config.grad_clip)
        optimizer.step()
        return -loss.item()

    try:
        run = train_with_early_stopping(
            actor, step, lambda: _mean_log_prob(actor, val_obs, val_act), max_steps=config.max_steps,
            eval_every=config.eval_every, patience=config.patience, maximize=True, initial=untrained,
            desc="behaviour cloning", progress=config.progress,
        )  # fmt: skip
    finally:
        actor.set_training_mode(False)
    try:
        require_finite_model(actor, "the behaviour-cloned actor")
    except NonFiniteModelError as exc:
        actor.load_state_dict(initial)
        raise NonFiniteModelError(f"{exc}; the clone was given back its weights from before training") from None
    run.train_size, run.val_size = len(train_obs), len(val_obs)
    return run


# -- the pipeline -------------------------------------------------------------------------------
@dataclass(frozen=True)
class ImitationConfig:
    """One behaviour-cloned prior: the expert, its demonstrations and the fit.

    Attributes:
        expert: Name of a shipped prior (``residual_mppi_gym.assets``), or a path to a SAC ``model.zip``
            or a prior folder (loading a path needs ``trusted=True``, see the module docstring).
        env_id: Gymnasium id; read from the shipped prior's manifest when ``None``.
        env_kwargs: Keyword arguments of ``gym.make`` (a shipped prior's are used when empty).
        episodes: Demonstration episodes.
        episode_steps: Time limit of the demonstration episodes (``None``: the env's own).
        eval_episodes: Episodes of the deterministic clone for the manifest's return.
        seed: Seed of the demonstrations (resets ``seed + i``), the clone's initial weights and
            the cloning; the evaluation resets with ``seed + 10000 + i``, like ``pipelines.train_prior``.
        torch_threads: ``torch.set_num_threads`` for the run.
        training: How the actor is fitted.
    """

    expert: str
    env_id: str | None = None
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    episodes: int = 50
    episode_steps: int | None = None
    eval_episodes: int = 10
    seed: int = 0
    torch_threads: int = 1
    training: BehaviourCloningConfig = field(default_factory=BehaviourCloningConfig)

    def __post_init__(self) -> None:
        if isinstance(self.episodes, bool) or not isinstance(self.episodes, int) or self.episodes < 2:
            raise ValueError(f"ImitationConfig.episodes must be an integer >= 2 (one is held out), got {self.episodes!r}")
        if self.episode_steps is not None and self.episode_steps < 1:
            raise ValueError(f"ImitationConfig.episode_steps must be >= 1 or None, got {self.episode_steps}")
        if self.eval_episodes < 0:
            raise ValueError(f"ImitationConfig.eval_episodes must be >= 0, got {self.eval_episodes}")


def load_expert(config: ImitationConfig, *, trusted: bool = False) -> tuple[Any, str, dict[str, Any], dict[str, Any] | None]:
    """The expert model, its env id and env kwargs, and its manifest (``None`` for a bare zip).

    Args:
        config: Names the expert: a shipped prior, or a path (zip or prior folder).
        trusted: Allow loading an expert path with SB3's loader (it unpickles: can execute code).

    Raises:
        UntrustedFileError: an expert path without ``trusted=True``.
        FileNotFoundError: no such path, or no shipped prior of that name.
    """
    from residual_mppi_gym import assets
    from residual_mppi_gym.priors.loading import load_user_files

    path = Path(config.expert)
    name = config.expert
    if path.suffix == ".zip" or path.is_dir() or any(sep in config.expert for sep in ("/", "\\", os.sep)):
        shipped = assets.shipped_prior_name(path)
        if shipped is None:
            if not path.exists():
                raise FileNotFoundError(f"expert model {path} does not exist")
            model, _, manifest = load_user_files(path, "SAC", trusted=trusted)
            env_id = config.env_id or (manifest or {}).get("env_id")
            if env_id is None:
                raise ValueError("an expert given as a path needs env_id (--env-id): the model file does not name its env")
            stored = dict((manifest or {}).get("config", {}).get("env_kwargs", {}))
            return model, env_id, dict(config.env_kwargs) or stored, manifest
        name = shipped
    manifest = assets.prior_manifest(name)  # raises with the list of shipped priors
    if manifest.get("algo") != "SAC":
        raise TypeError(f"the expert must be a SAC prior; shipped prior {name!r} is {manifest.get('algo')}")
    env_id = config.env_id or manifest["env_id"]
    env_kwargs = dict(config.env_kwargs) or dict(manifest.get("config", {}).get("env_kwargs", {}))
    return assets.load_prior(name), env_id, env_kwargs, manifest


def _demonstrations(
    config: ImitationConfig, expert: Any, env: gym.Env, data_path: Path, env_id: str
) -> tuple[TransitionDataset, float | None]:
    """Reuse ``data_path`` if it was made the same way (its ``.json`` says how), else collect and save it.

    Returns:
        The demonstrations and the seconds their collection took (``None`` if not recorded).
    """
    from residual_mppi_gym.dynamics.dataset import TransitionDataset

    meta = {"expert": config.expert, "env_id": env_id, "episodes": config.episodes, "episode_steps": config.episode_steps,
            "seed": config.seed, "actions": "sampled from the expert's distribution"}  # fmt: skip
    meta_path = data_path.with_suffix(".json")
    if data_path.exists() and meta_path.exists():
        found = read_sealed_json(meta_path, "demonstrations record", "delete it and the demonstrations to collect again")
        seconds = found.pop("collect_seconds", None)
        if found != meta:
            raise ValueError(
                f"{data_path} was made with {found}, this run asks for {meta}; use another --out or delete the demonstrations"
            )
        print(f"reusing {data_path}", flush=True)
        return TransitionDataset.load(data_path, env.observation_space, env.action_space), seconds
    started = time.time()
    data = collect_demonstrations(expert, env, config.episodes, seed=config.seed, progress=config.training.progress)
    seconds = round(time.time() - started, 1)
    data.save(data_path)
    atomic_write_json(meta_path, {**meta, "collect_seconds": seconds}, sealed=True)
    return data, seconds


def clone_expert(
    config: ImitationConfig,
    out_dir: str | os.PathLike,
    *,
    demonstrations: str | os.PathLike | None = None,
    command: str | None = None,
    trusted: bool = False,
) -> dict[str, Any]:
    """Collect demonstrations, clone the expert, evaluate it, write ``model.zip`` and ``manifest.json``.

    Args:
        config: What to clone and how.
        out_dir: Output folder.
        demonstrations: Where the demonstrations are cached (``.npz``; default
            ``out_dir/demonstrations.npz``); reused when made the same way.
        command: The command line to record in the manifest.
        trusted: Allow an expert given as a path (:func:`load_expert`).

    Returns:
        The manifest written to ``out_dir / "manifest.json"``.
    """
    from residual_mppi_gym.dynamics.training import split_episodes
    from residual_mppi_gym.pipelines.prior_evaluation import evaluate_prior

    torch.set_num_threads(config.torch_threads)
    expert, env_id, env_kwargs, expert_manifest = load_expert(config, trusted=trusted)  # before anything is written
    _check_sac(expert, "expert")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    limit: dict[str, Any] = {} if config.episode_steps is None else {"max_episode_steps": config.episode_steps}
    env = gym.make(env_id, **env_kwargs, **limit)
    data_path = Path(demonstrations) if demonstrations is not None else out / "demonstrations.npz"
    data, collect_seconds = _demonstrations(config, expert, env, data_path, env_id)
    returns = episode_returns(data)
    started = time.time()
    clone = make_clone(expert, env, seed=config.seed)
    history = behaviour_cloning(clone, data, config.training)
    train_seconds = time.time() - started
    _, val_starts = split_episodes(data, 1, config.training.val_fraction, config.training.seed)  # the split cloning used
    expert_val = _mean_log_prob(expert.policy.actor, *_pairs(clone, data, val_starts, config.training.boundary_eps))
    with atomic_path(out / "model.zip") as tmp:
        clone.save(tmp)
    from residual_mppi_gym.priors import sb3_files

    plain = sb3_files.describe_model(clone, out / "model.zip")  # the clone has the expert's (plain) policy_kwargs
    mean, std = (evaluate_prior(clone, env_id, env_kwargs, config.eval_episodes, config.seed) if config.eval_episodes
                 else (float("nan"), float("nan")))  # fmt: skip
    env.close()
    manifest = {
        "algo": "SAC",
        "env_id": env_id,
        "method": "behaviour cloning (maximum likelihood of the expert's sampled actions)",
        "expert": config.expert,
        "expert_eval_return_mean": expert_manifest.get("eval_return_mean") if expert_manifest else None,
        "critic_trained": False,
        "warning": "Only the actor was trained; the SAC critic is the untrained initialisation. Do not use the "
        "'valued' objective (or anything reading Q/V) with this prior.",
        "demonstrations": {
            "episodes": config.episodes,
            "transitions": len(data),
            "actions": "sampled from the expert's own distribution (predict(deterministic=False))",
            "reset_seeds": f"{config.seed}..{config.seed + config.episodes - 1}",
            "episode_steps": config.episode_steps or (env.spec.max_episode_steps if env.spec else None),
            "return_note": "return of the sampling (stochastic) expert on these episodes",
            "return_mean": float(returns.mean()),
            "return_std": float(returns.std()),
            "collect_seconds": collect_seconds,
        },
        "training": {
            **asdict(config.training),
            "objective": "maximise mean log π(a|x), SB3 SquashedDiagGaussianDistribution on actor.get_action_dist_params",
            "policy_kwargs": dict(expert.policy_kwargs),
            "train_pairs": history.train_size,
            "val_pairs": history.val_size,
            "steps": history.steps,
            "best_step": history.best_step,
            "stopped_early": history.stopped_early,
            "val_log_likelihood_initial": history.val[0][1],
            "val_log_likelihood_best": max(v for _, v in history.val),
            "val_log_likelihood_expert": expert_val,
            "val_log_likelihood": history.val,
            "train_seconds": round(train_seconds, 1),
        },
        "seed": config.seed,
        # Environment steps the prior was made from (the demonstrations), as an RL prior's manifest counts them.
        "total_steps": len(data),
        "config": {k: v for k, v in asdict(config).items() if k != "training"},
        "eval_return_mean": mean,
        "eval_return_std": std,
        "eval_episodes": config.eval_episodes,
        "eval_note": "deterministic clone, full episodes reset with seeds "
        f"{config.seed + 10_000}..{config.seed + 9_999 + config.eval_episodes}",
        "machine": machine_description(),
        "sb3": plain,
    }
    return write_manifest(out, manifest, files=["model.zip"], command=command)


def main(argv: Sequence[str] | None = None) -> None:
    """Command-line entry point."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    expert_help = "shipped prior name (e.g. halfcheetah_sac), a SAC model.zip or prior folder"
    add_config_arguments(parser, ImitationConfig, skip=("training",), help={"expert": expert_help,
                         "env_id": "Gymnasium id; needed when --expert is a path"})  # fmt: skip
    parser.add_argument(
        "--trusted",
        action="store_true",
        help="allow an --expert path: SB3 model zips unpickle entries and can execute code (only for files you made or trust)",
    )
    parser.add_argument("--out", required=True)
    parser.add_argument("--demonstrations", default=None, help="demonstrations cache (.npz), default OUT/demonstrations.npz")
    # The clone's fit; its seed is --seed (the demonstrations' and the clone's).
    add_config_arguments(parser.add_argument_group("cloning"), BehaviourCloningConfig, flags={"learning_rate": "--lr"},
                         skip=("seed", "boundary_eps", "grad_clip"))  # fmt: skip
    args = parser.parse_args(argv)
    training = config_from_args(BehaviourCloningConfig, args, seed=args.seed)
    config = config_from_args(ImitationConfig, args, training=training)
    command = reproduce_command("python -m residual_mppi_gym.pipelines.imitation", argv)
    try:
        manifest = clone_expert(config, args.out, demonstrations=args.demonstrations, command=command, trusted=args.trusted)
    except UntrustedFileError as exc:
        parser.error(str(exc))
    keys = ("env_id", "expert", "eval_return_mean", "eval_return_std", "expert_eval_return_mean")
    print(json.dumps({k: manifest[k] for k in keys} | {"train_seconds": manifest["training"]["train_seconds"]}))


if __name__ == "__main__":
    from residual_mppi_gym.utils.cli_args import run_module

    run_module(main, "python -m residual_mppi_gym.pipelines.imitation")
