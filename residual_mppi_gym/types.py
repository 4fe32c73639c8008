"""Protocols for what the planner consumes: dynamics, rewards, priors.

Shapes use the paper's symbols: ``N`` rows in a batch (``B·K`` during planning), ``n`` the
observation size, ``m`` the action size, ``d`` a dynamics model's internal state size.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, Protocol, runtime_checkable

import torch

Tensor = torch.Tensor


@runtime_checkable
class RewardFn(Protocol):
    """A batched reward ``r(x_t, u_t, x_{t+1})``."""

    def __call__(self, obs: Tensor, action: Tensor, next_obs: Tensor) -> Tensor:
        """Evaluate the reward on a batch of transitions.

        Args:
            obs: ``(N, n)`` observations ``x_t``.
            action: ``(N, m)`` actions ``u_t`` in the env's units.
            next_obs: ``(N, n)`` observations ``x_{t+1}``.

        Returns:
            ``(N,)`` rewards.
        """
        ...


@runtime_checkable
class DictRewardFn(Protocol):
    """A batched reward on Dict observations (goal-conditioned envs), as the wrapper calls it."""

    def __call__(self, obs: Mapping[str, Tensor], action: Tensor, next_obs: Mapping[str, Tensor]) -> Tensor:
        """Evaluate the reward on a batch of transitions.

        Args:
            obs: ``{key: (N, *shape_k)}`` observations ``x_t``, e.g. ``obs["achieved_goal"]``.
            action: ``(N, m)`` actions ``u_t`` in the env's units.
            next_obs: ``{key: (N, *shape_k)}`` observations ``x_{t+1}``.

        Returns:
            ``(N,)`` rewards.
        """
        ...


@runtime_checkable
class TerminationFn(Protocol):
    """The env's termination as a batched predicate: ``(N, n), (N, m), (N, n) -> (N,)`` bool.

    ``True`` where the transition ``obs --action--> next_obs`` ends the episode (a Hopper that
    leaves its healthy range), as the env's ``terminated`` would say; truncation is not termination.
    """

    def __call__(self, obs: Tensor, action: Tensor, next_obs: Tensor) -> Tensor:
        """Whether each transition of a batch terminates."""
        ...


class DynamicsFn(Protocol):
    """A batched model ``x_{t+1} = F(x_t, u_t)`` on observations: ``(N, n), (N, m) -> (N, n)``."""

    def __call__(self, obs: Tensor, action: Tensor) -> Tensor:
        """Predict the next observations of a batch."""
        ...


@runtime_checkable
class StatefulDynamics(Protocol):
    """A model whose internal state differs from the observation (a simulator, the racing model).

    A wrapper calls ``initial_state(obs, env)`` once per plan with its live env (so a
    simulator can copy the env's full physics state) and hands the state to the planner
    (``plan(obs, state=...)``); the planner itself, given no state, calls
    ``initial_state(obs, None)``. It then alternates ``step`` and ``observe``. States are
    tensors so the planner can repeat them ``K`` times.

    Optionally, a model sets ``state_is_observation = True`` when its states are its
    observations and ``observe`` is the identity
    (:class:`~residual_mppi_gym.dynamics.ObservationDynamics` does); the planner then rolls
    the observation rows themselves. Without the attribute, states are the model's own.
    """

    def initial_state(self, obs: Tensor, env: Any | None = None) -> Tensor:
        """``(B, n)`` observations (and optionally the live env) -> ``(B, d)`` states."""
        ...

    def step(self, state: Tensor, action: Tensor) -> Tensor:
        """``(N, d)`` states, ``(N, m)`` actions -> ``(N, d)`` next states."""
        ...

    def observe(self, state: Tensor) -> Tensor:
        """``(N, d)`` states -> ``(N, n)`` observations."""
        ...
