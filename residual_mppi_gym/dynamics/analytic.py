"""Known dynamics written in torch, for examples and tests."""

from __future__ import annotations

from typing import Any

import torch

from residual_mppi_gym.utils.registry import DYNAMICS_CLASS, registered

Tensor = torch.Tensor


@registered(DYNAMICS_CLASS)
class PendulumDynamics:
    """Gymnasium's ``Pendulum-v1`` transition, exactly, on batched observations.

    Observations are ``(cos θ, sin θ, θ̇)``; actions the torque ``u ∈ [-2, 2]``.

    Example:
        >>> import gymnasium as gym, numpy as np, torch
        >>> env = gym.make("Pendulum-v1")
        >>> obs, _ = env.reset(seed=0)
        >>> nxt, *_ = env.step(np.array([1.5], dtype=np.float32))
        >>> pred = PendulumDynamics()(torch.as_tensor(obs[None], dtype=torch.float64), torch.tensor([[1.5]], dtype=torch.float64))
        >>> bool(np.allclose(pred.numpy()[0], nxt, atol=1e-5))
        True

    Args:
        g: Gravity (``Pendulum-v1``'s ``g`` argument, default 10).
        m: Mass. l: Length. dt: Time step. max_speed, max_torque: As in the env.
    """

    def __init__(
        self,
        g: float = 10.0,
        m: float = 1.0,
        l: float = 1.0,  # noqa: E741 - the env's own name
        dt: float = 0.05,
        max_speed: float = 8.0,
        max_torque: float = 2.0,
    ) -> None:
        self.g, self.m, self.l, self.dt = g, m, l, dt
        self.max_speed, self.max_torque = max_speed, max_torque

    def __call__(self, obs: Tensor, action: Tensor) -> Tensor:
        """``(N, 3), (N, 1) -> (N, 3)``."""
        th = torch.atan2(obs[:, 1], obs[:, 0])
        thdot = obs[:, 2]
        u = torch.clamp(action[:, 0], -self.max_torque, self.max_torque)
        thdot = thdot + (3 * self.g / (2 * self.l) * torch.sin(th) + 3.0 / (self.m * self.l**2) * u) * self.dt
        thdot = torch.clamp(thdot, -self.max_speed, self.max_speed)
        th = th + thdot * self.dt
        return torch.stack([torch.cos(th), torch.sin(th), thdot], dim=-1)

    def __repr__(self) -> str:
        return f"PendulumDynamics(g={self.g}, m={self.m}, l={self.l}, dt={self.dt})"


@registered(DYNAMICS_CLASS)
class PendulumStateDynamics:
    """``Pendulum-v1`` as a :class:`~residual_mppi_gym.types.StatefulDynamics` on ``(θ, θ̇)``.

    An example of a model whose state is not the observation: it copies the env's true
    state in :meth:`initial_state` (when the wrapper hands it the env) and renders
    observations with :meth:`observe`. It plans exactly like :class:`PendulumDynamics`.

    Args:
        **kwargs: Physical constants, as :class:`PendulumDynamics`.
    """

    def __init__(self, **kwargs: float) -> None:
        self.physics = PendulumDynamics(**kwargs)

    def initial_state(self, obs: Tensor, env: Any | None = None) -> Tensor:
        """``(B, 3)`` observations (or the env's own ``state``) -> ``(B, 2)`` states."""
        if env is not None:
            state = torch.as_tensor(env.unwrapped.state, dtype=obs.dtype, device=obs.device)
            return state.reshape(1, 2).expand(obs.shape[0], 2)
        return torch.stack([torch.atan2(obs[:, 1], obs[:, 0]), obs[:, 2]], dim=-1)

    def step(self, state: Tensor, action: Tensor) -> Tensor:
        """``(N, 2), (N, 1) -> (N, 2)``."""
        p = self.physics
        u = torch.clamp(action[:, 0], -p.max_torque, p.max_torque)
        thdot = state[:, 1] + (3 * p.g / (2 * p.l) * torch.sin(state[:, 0]) + 3.0 / (p.m * p.l**2) * u) * p.dt
        thdot = torch.clamp(thdot, -p.max_speed, p.max_speed)
        return torch.stack([state[:, 0] + thdot * p.dt, thdot], dim=-1)

    def observe(self, state: Tensor) -> Tensor:
        """``(N, 2) -> (N, 3)`` observations ``(cos θ, sin θ, θ̇)``."""
        return torch.stack([torch.cos(state[:, 0]), torch.sin(state[:, 0]), state[:, 1]], dim=-1)
