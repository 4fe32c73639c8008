"""Demonstrations: whole episodes of an expert acting with actions sampled from its own distribution.

The expert acts with ``predict(deterministic=False)``, so a clone fitted to them
(:mod:`~residual_mppi_gym.pipelines.cloning`) sees the spread of the expert's actions, not only its mode.
Observations, actions and episode ids go into a :class:`~residual_mppi_gym.dynamics.TransitionDataset`.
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
