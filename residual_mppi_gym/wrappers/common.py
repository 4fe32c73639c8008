"""A wrapper base that remembers the observation a step starts from."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np


class TransitionWrapper(gym.Wrapper):
    """Keeps ``self.last_obs``, the observation the next ``step`` starts from.

    Subclasses read :meth:`step_start` at the top of ``step`` (it raises ``ResetNeeded``
    before the first reset) and call :meth:`step_end` with the new observation.
    """

    last_obs: np.ndarray | None = None

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[Any, dict[str, Any]]:
        """Reset the env and remember its first observation (``on_reset`` runs first)."""
        obs, info = self.env.reset(seed=seed, options=options)
        self.on_reset(seed)
        self.last_obs = np.asarray(obs)
        return obs, info

    def on_reset(self, seed: int | None) -> None:
        """Hook: called on every reset, before the first observation is stored."""

    def step_start(self) -> np.ndarray:
        """The observation this step starts from; ``ResetNeeded`` before the first reset."""
        if self.last_obs is None:
            raise gym.error.ResetNeeded("call reset() before step()")
        return self.last_obs

    def step_end(self, next_obs: Any) -> None:
        """Remember the observation the next step starts from."""
        self.last_obs = np.asarray(next_obs)
