"""The data of a learned model: transitions of a prior with exploration noise, collected as episodes.

:func:`collect_transitions` (the prior's own distribution by default, or ``N(0, σ²)`` around its deterministic
action), saved atomically every :data:`SAVE_EVERY` steps when given a path; :func:`describe_noise` and
:func:`describe_data` say what was collected, as a manifest records it.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from residual_mppi_gym.dynamics.dataset import TransitionDataset
from residual_mppi_gym.wrappers.collect import ExplorationNoiseCollector, collect

#: ``noise`` meaning "sample the prior's own distribution" (also ``None``).
PRIOR_NOISE = "prior"


#: Steps between atomic saves of a dataset collected to a file.
SAVE_EVERY = 5000


def _noise_std(noise: Any) -> float | np.ndarray | None:
    """``None`` for the prior's own distribution, else the Gaussian std (checked by the collector)."""
    if noise is None or (isinstance(noise, str) and noise == PRIOR_NOISE):
        return None
    if isinstance(noise, str):
        try:
            return float(noise)
        except ValueError:
            raise ValueError(
                f"noise must be {PRIOR_NOISE!r} (the prior's own distribution) or a std σ >= 0, got {noise!r}"
            ) from None
    return noise


def _check_noise(std: float | np.ndarray | None, space: gym.spaces.Box) -> None:
    """Refuse a Gaussian std that is negative, not finite, or not one per action dimension."""
    if std is None:
        return
    try:
        values = np.broadcast_to(np.asarray(std, dtype=float), space.shape)
    except (TypeError, ValueError):
        raise ValueError(f"noise must be one std or one per action dimension (shape {space.shape}), got {std!r}") from None
    if not np.all(np.isfinite(values)) or np.any(values < 0):
        raise ValueError(f"noise must be a finite std >= 0 (or {PRIOR_NOISE!r} for the prior's own distribution), got {std!r}")


def describe_noise(noise: Any) -> str:
    """How the actions are explored, in words (what a manifest records)."""
    std = _noise_std(noise)
    if std is None:
        return "actions sampled from the prior's own distribution"
    if np.all(np.asarray(std) == 0):
        return "the prior's deterministic actions (no exploration noise)"
    return f"the prior's deterministic actions plus Gaussian noise of std {np.asarray(std).tolist()}"


def _require_mujoco(env: gym.Env) -> None:
    """Refuse ``simulator=True`` for an env the true simulator cannot replay.

    That is: not a Gymnasium MuJoCo env, or one whose observation it does not build
    (:data:`~residual_mppi_gym.dynamics.simulator.BUILTIN_OBSERVATIONS`).
    """
    try:
        from gymnasium.envs.mujoco import MujocoEnv
    except ImportError as exc:  # pragma: no cover - mujoco is an optional dependency
        raise ValueError(f"simulator=True needs MuJoCo ({exc}): pip install 'residual-mppi-gym[mujoco]'") from None
    if not isinstance(env.unwrapped, MujocoEnv):
        raise ValueError(
            f"simulator=True replays the true MuJoCo simulator, and {type(env.unwrapped).__name__} is not a Gymnasium "
            "MujocoEnv: leave simulator off (the held-out ranking needs no simulator)"
        )
    from residual_mppi_gym.dynamics.simulator import BUILTIN_OBSERVATIONS, has_builtin_observation

    if not has_builtin_observation(env):  # refused before collecting and training, not after
        raise ValueError(
            f"simulator=True ranks against the true simulator, which builds the observations of "
            f"{', '.join(BUILTIN_OBSERVATIONS)} (v4/v5), not {type(env.unwrapped).__name__}'s: leave simulator off "
            "(the held-out ranking needs no simulator)"
        )


# -- the recipe ----------------------------------------------------------------------------------
def collect_transitions(
    env: gym.Env,
    policy: Any,
    steps: int,
    *,
    noise: Any = None,
    seed: int = 0,
    path: str | os.PathLike[str] | None = None,
    save_every: int = SAVE_EVERY,
    progress: bool = True,
) -> TransitionDataset:
    """``steps`` transitions of ``policy`` in ``env`` with exploration noise; saved to and resumed from ``path``.

    Args:
        env: The env (left open; it is wrapped in an
            :class:`~residual_mppi_gym.wrappers.ExplorationNoiseCollector` for the collection).
        policy: An SB3 model (``noise=None``: sampled, ``predict(deterministic=False)``), or with
            ``noise=σ`` also a callable ``obs -> action``.
        steps: Transitions wanted in all.
        noise: ``None`` (or ``"prior"``): the executed action is a sample of the prior's own
            distribution; ``σ`` (scalar or per action dimension, action units): ``N(0, σ²)`` added
            to the policy's deterministic action (``0``: none).
        seed: Seed of the first reset and of the sampling or noise (a resumed collection offsets
            both by the transitions already there).
        path: An ``.npz`` the dataset is saved to atomically (every ``save_every`` steps and at the
            end) and read back from: a file holding ``steps`` transitions is returned as it is, one
            holding fewer is continued.
        save_every: Steps between saves.
        progress: Show a tqdm progress bar.

    Raises:
        ValueError: ``path`` holds more transitions than ``steps``.
    """
    std = _noise_std(noise)
    file = Path(path) if path is not None else None
    if file is not None and file.exists():
        dataset = TransitionDataset.load(file, env.observation_space, env.action_space, capacity=steps)
        if len(dataset) > steps:
            raise ValueError(f"{file} holds {len(dataset)} transitions, more than the {steps} asked for")
        if len(dataset) == steps:
            return dataset
        print(f"resuming {file}: {len(dataset)} of {steps} transitions", flush=True)
    else:
        dataset = TransitionDataset(env.observation_space, env.action_space, capacity=steps)
    done = len(dataset)
    if std is None:
        collector = ExplorationNoiseCollector(env, dataset, noise_std=None, prior=policy, save_path=file, save_every=save_every)
        policy.set_random_seed(seed + done)
        collect(collector, None, steps - done, seed=seed + done, progress=progress)  # the prior's samples act
    else:
        collector = ExplorationNoiseCollector(
            env, dataset, noise_std=std, seed=seed + done, save_path=file, save_every=save_every
        )
        collect(collector, policy, steps - done, seed=seed + done, progress=progress)
    collector.flush()
    return dataset


def describe_data(data: TransitionDataset) -> str:
    """``"1,000 transitions (5 episodes)"``."""
    return f"{len(data):,} transitions ({len(data.episode_ids())} episodes)"
