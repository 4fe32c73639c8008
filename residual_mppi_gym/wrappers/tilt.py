"""Charge a reward for tilting a MuJoCo body's root (for training priors that must stay upright).

:class:`~residual_mppi_gym.wrappers.termination.FlipTermination` punishes a flip once it has
happened; the return says nothing about the tilt that led to it until the body is over. A
prior trained with :class:`TiltPenalty` pays on every step in proportion to how far its root
leans, ``weight · (1 − up_z)`` (0 upright, ``weight`` on its side, ``2·weight`` on its back),
a signal that grows before the flip (``--tilt-penalty`` of
:mod:`residual_mppi_gym.pipelines.train_prior`). Evaluation runs on the env as it is.
"""

from __future__ import annotations

import math
from typing import Any, SupportsFloat

import gymnasium as gym

from residual_mppi_gym.utils.finite import require_finite_action
from residual_mppi_gym.wrappers.termination import require_free_root, root_up_z


class TiltPenalty(gym.Wrapper):
    """Subtracts ``weight · (1 − up_z)`` from each step's reward, ``up_z`` the root's up-axis z.

    ``up_z`` is :func:`~residual_mppi_gym.wrappers.termination.root_up_z` after the step. The
    penalty is reported as ``info["tilt_penalty"]`` (a non-negative float) and the env's own
    reward as ``info["untilted_reward"]``.

    Args:
        env: A MuJoCo env whose first joint is free (Ant, Humanoid).
        weight: The reward a body lying on its side pays per step, finite and > 0.

    Raises:
        ValueError: ``env``'s first joint is not a free joint, or ``weight`` is not a finite
            positive number.
    """

    def __init__(self, env: gym.Env, weight: float) -> None:
        super().__init__(env)
        if not (math.isfinite(weight) and weight > 0.0):
            raise ValueError(f"weight must be a finite number > 0 (the reward paid on its side per step), got {weight}")
        require_free_root(env, "TiltPenalty")
        self.weight = float(weight)

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        """Step the env and charge the tilt after it (a non-finite action raises ``NonFiniteActionError``)."""
        if action is not None:  # None: the env below acts on its own
            require_finite_action(action, "the action given to TiltPenalty.step")
        obs, reward, terminated, truncated, info = self.env.step(action)
        up = root_up_z(self.env)
        assert up is not None  # the constructor checked the free root
        penalty = self.weight * (1.0 - up)
        info = {**info, "tilt_penalty": penalty, "untilted_reward": float(reward)}
        return obs, float(reward) - penalty, terminated, truncated, info
