"""Rewards for ``Pendulum-v1``: its basic reward (exact) and add-ons for the demo."""

from __future__ import annotations

import math

import torch

from residual_mppi_gym.utils.registry import REWARD, registered

Tensor = torch.Tensor


@registered(REWARD)
def pendulum_reward(obs: Tensor, action: Tensor, next_obs: Tensor) -> Tensor:
    """``Pendulum-v1``'s own reward ``-(θ² + 0.1 θ̇² + 0.001 u²)`` with θ wrapped to [-π, π).

    Exact: θ is recovered from ``(cos θ, sin θ)`` and the torque is clipped as the env does.
    Shapes ``(N, 3), (N, 1), (N, 3) -> (N,)``.
    """
    th = torch.atan2(obs[:, 1], obs[:, 0])
    th = torch.remainder(th + math.pi, 2 * math.pi) - math.pi
    u = torch.clamp(action[:, 0], -2.0, 2.0)
    return -(th**2 + 0.1 * obs[:, 2] ** 2 + 0.001 * u**2)


@registered(REWARD)
def torque_penalty(weight: float = 1.0) -> "TorquePenalty":
    """An add-on ``-weight·u²``: "a weaker motor" the prior was never trained for."""
    return TorquePenalty(weight)


@registered(REWARD)
class TorquePenalty:
    """``r_R(x, u, x') = -weight·u²``, ``(N, 3), (N, 1), (N, 3) -> (N,)``.

    Args:
        weight: Penalty per squared newton-metre.
    """

    def __init__(self, weight: float = 1.0) -> None:
        self.weight = float(weight)

    def __call__(self, obs: Tensor, action: Tensor, next_obs: Tensor) -> Tensor:  # noqa: D102
        return -self.weight * (action**2).sum(-1)

    def __repr__(self) -> str:
        return f"TorquePenalty(weight={self.weight})"
