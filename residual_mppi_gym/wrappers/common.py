"""Wrapper bases: one that remembers the observation a step starts from, one that also scores an add-on on it."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import gymnasium as gym
import numpy as np

from residual_mppi_gym.rewards.base import transition_reward
from residual_mppi_gym.spaces.codec import ObservationCodec, flat_reward
from residual_mppi_gym.types import DictRewardFn, RewardFn


def remember(obs: Any) -> np.ndarray | dict[str, np.ndarray]:
    """An observation to keep between steps: an array, or for Dict envs a dict of array copies."""
    if isinstance(obs, Mapping):
        return {key: np.array(value) for key, value in obs.items()}
    return np.asarray(obs)


def finite_transition(obs: Any, next_obs: Any, reward: Any) -> bool:
    """Whether a transition is fit to store: both observations (every key of a dict) and the reward finite."""

    def finite(value: Any) -> bool:
        if isinstance(value, Mapping):
            return all(finite(v) for v in value.values())
        try:
            return bool(np.all(np.isfinite(np.asarray(value, dtype=np.float64))))
        except (TypeError, ValueError):
            return False

    return finite(obs) and finite(next_obs) and finite(reward)


class TransitionWrapper(gym.Wrapper):
    """Keeps ``self.last_obs``, the observation the next ``step`` starts from.

    For a Dict observation space it is a dict of array copies (``{key: array}``).

    Subclasses read :meth:`step_start` at the top of ``step`` (it raises ``ResetNeeded``
    before the first reset) and call :meth:`step_end` with the new observation.
    """

    last_obs: np.ndarray | dict[str, np.ndarray] | None = None

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[Any, dict[str, Any]]:
        """Reset the env and remember its first observation (``on_reset`` runs first)."""
        obs, info = self.env.reset(seed=seed, options=options)
        self.on_reset(seed)
        self.last_obs = remember(obs)
        return obs, info

    def on_reset(self, seed: int | None) -> None:
        """Hook: called on every reset, before the first observation is stored."""

    def step_start(self) -> np.ndarray | dict[str, np.ndarray]:
        """The observation this step starts from; ``ResetNeeded`` before the first reset."""
        if self.last_obs is None:
            raise gym.error.ResetNeeded("call reset() before step()")
        return self.last_obs

    def step_end(self, next_obs: Any) -> None:
        """Remember the observation the next step starts from."""
        self.last_obs = remember(next_obs)


class AddonTransitionWrapper(TransitionWrapper):
    """A :class:`TransitionWrapper` that scores an add-on ``r_R`` on each transition it steps.

    The add-on reads flat ``(N, n)`` rows; for a Dict observation space it receives dicts
    ``{key: (N, *shape_k)}`` through the space's :attr:`observation_codec`.
    """

    observation_codec: ObservationCodec | None = None
    addon_reward: RewardFn

    def set_addon_reward(self, addon_reward: RewardFn | DictRewardFn) -> None:
        """Score ``addon_reward`` on this env's transitions (through a codec of its space if it is a Dict)."""
        space = self.env.observation_space
        codec = ObservationCodec(space, what="env observation space") if isinstance(space, gym.spaces.Dict) else None
        self.observation_codec = codec
        self.addon_reward = flat_reward(addon_reward, codec)

    def transition_addon(self, obs: Any, action: Any, next_obs: Any) -> float:
        """``r_R`` of one transition (observations as the env returns them)."""
        codec = self.observation_codec
        if codec is not None:
            obs, next_obs = codec.flatten(obs), codec.flatten(next_obs)
        return transition_reward(self.addon_reward, obs, action, next_obs)
