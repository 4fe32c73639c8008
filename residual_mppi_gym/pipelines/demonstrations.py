"""Demonstrations: whole episodes of an expert acting with actions sampled from its own distribution.

The expert acts with ``predict(deterministic=False)``, so a clone fitted to them
(:mod:`~residual_mppi_gym.pipelines.cloning`) sees the spread of the expert's actions, not only its mode.
Observations, actions and episode ids go into a :class:`~residual_mppi_gym.dynamics.TransitionDataset`.

An expert trained under SB3's ``VecNormalize`` acts on the observations its networks were trained on: it reads
the env's through its statistics (``vec_normalize=``, else the ``VecNormalize`` its ``get_env()`` is or wraps,
as :func:`~residual_mppi_gym.priors.as_prior` finds them; :mod:`residual_mppi_gym.priors.statistics`). The
demonstrations keep the env's own, raw observations.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import gymnasium as gym
import numpy as np
from tqdm.auto import tqdm

from residual_mppi_gym.priors.base import require_box
from residual_mppi_gym.utils.finite import require_finite_action

if TYPE_CHECKING:  # the dynamics package imports priors.base: import it lazily, not at module load
    from residual_mppi_gym.dynamics.dataset import TransitionDataset


def collect_demonstrations(
    expert: Any,
    env: gym.Env,
    episodes: int,
    *,
    seed: int = 0,
    progress: bool = True,
    vec_normalize: Any | None = None,
) -> TransitionDataset:
    """Run ``episodes`` whole episodes of the expert, sampling its actions from its own distribution.

    Episode ``i`` is reset with seed ``seed + i``; the expert's sampling is seeded with ``seed``.

    Args:
        expert: An SB3 model (``predict(obs, deterministic=False)`` samples it), or an object with SB3's
            ``predict`` that reads the env's observations itself (a loaded prior with its statistics).
        env: The env it acts in (Box spaces; its time limit ends the episodes).
        episodes: Episodes to run.
        seed: Seed of the resets and of the expert's sampling.
        progress: Show a tqdm progress bar.
        vec_normalize: The SB3 ``VecNormalize`` an SB3 ``expert`` was trained under: it acts on
            ``(n,)`` observations normalized by its statistics. ``None``: those of the ``VecNormalize`` its
            ``get_env()`` is or wraps, if any.

    Returns:
        The transitions, ``obs`` ``(N, n)`` as the env gave them (raw), ``action`` ``(N, m)`` in the env's
        units, with episode ids ``0 … episodes−1`` and the env's rewards.

    Raises:
        TypeError: ``vec_normalize`` is not a ``VecNormalize``, or comes with an expert that is no SB3 model.
        SpaceMismatchError: ``vec_normalize`` normalizes other observations than the expert's.
    """
    from residual_mppi_gym.dynamics.dataset import TransitionDataset

    if isinstance(episodes, bool) or not isinstance(episodes, int) or episodes < 1:
        raise ValueError(f"episodes must be an integer >= 1, got {episodes!r}")
    statistics = expert_statistics(expert, vec_normalize)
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
            seen = obs if statistics is None else statistics.normalize_obs(obs)
            action, _ = expert.predict(seen, deterministic=False)
            action = require_finite_action(action, "the expert's sampled action (collect_demonstrations)")
            action = np.clip(action, box.low, box.high).astype(box.dtype)
            next_obs, reward, terminated, truncated, _ = env.step(action)
            data.add(obs, action, next_obs, float(reward), bool(terminated), bool(truncated))
            obs, done = next_obs, terminated or truncated
        data.end_episode()
    bar.close()
    return data


def expert_statistics(expert: Any, vec_normalize: Any | None) -> Any | None:
    """The frozen ``VecNormalize`` an SB3 ``expert`` reads its observations through, or ``None``.

    ``vec_normalize`` if given, else the one its ``get_env()`` is or wraps
    (:func:`~residual_mppi_gym.priors.statistics.resolve_statistics`); an expert that is no SB3 model reads
    observations its own way.

    Raises:
        TypeError: ``vec_normalize`` is not a ``VecNormalize``, or comes with an expert that is no SB3 model.
        SpaceMismatchError: ``vec_normalize`` normalizes other observations than the expert's.
    """
    from stable_baselines3.common.base_class import BaseAlgorithm

    from residual_mppi_gym.priors.statistics import resolve_statistics

    if not isinstance(expert, BaseAlgorithm):
        if vec_normalize is not None:
            raise TypeError(
                f"vec_normalize= applies to an SB3 expert, but the expert is a {type(expert).__name__}, which reads "
                "observations its own way: pass the SB3 model itself with vec_normalize="
            )
        return None
    return resolve_statistics(expert, vec_normalize)[0]


def episode_returns(data: TransitionDataset) -> np.ndarray:
    """``(E,)`` undiscounted return of each episode in ``data`` (in episode-id order)."""
    arrays = data.arrays()
    ids, inverse = np.unique(arrays["episode"], return_inverse=True)
    return np.bincount(inverse, weights=arrays["reward"].astype(np.float64), minlength=len(ids))
