"""``Task``: everything that defines one customization problem, usable on its own."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym

from residual_mppi_gym.planner.config import MPPIConfig
from residual_mppi_gym.types import RewardFn


@dataclass(frozen=True)
class Task:
    """A customization task: env, add-on, basic reward, model and planning defaults.

    Attributes:
        name: Short name (``"pendulum"``).
        env_id: Gymnasium id.
        addon_reward: ``r_R(obs, action, next_obs) -> (N,)``, the new requirement.
        basic_reward: The env's own reward as a batched torch function (for the
            guided/full/valued baselines), or ``None`` if not available.
        basic_weight: ``ω`` of the full task ``ω·r + r_R``.
        config: Planning hyperparameters tuned for this task.
        prior: Name of the shipped prior (see :mod:`residual_mppi_gym.assets`).
        dynamics_factory: Builds the default dynamics model.
        metric: Name of the add-on metric and a per-step function of
            ``(obs, action, next_obs)`` numpy arrays, averaged over an episode.
        env_kwargs: Keyword arguments of ``gym.make``.
        description: One line for humans.
    """

    name: str
    env_id: str
    addon_reward: RewardFn
    basic_reward: RewardFn | None
    basic_weight: float
    config: MPPIConfig
    prior: str
    dynamics_factory: Callable[[], Any]
    metric: tuple[str, Callable[[Any, Any, Any], float]] | None = None
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    description: str = ""

    def make_env(self, **kwargs: Any) -> gym.Env:
        """``gym.make(env_id, **env_kwargs, **kwargs)``."""
        return gym.make(self.env_id, **{**self.env_kwargs, **kwargs})

    def dynamics(self) -> Any:
        """A fresh default dynamics model."""
        return self.dynamics_factory()

    def load_prior(self, device: str = "cpu") -> Any:
        """The shipped prior as an SB3 model."""
        from residual_mppi_gym.assets import load_prior

        return load_prior(self.prior, device=device)
