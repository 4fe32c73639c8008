"""Adapters that give every dynamics model the planner's stateful interface."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import torch

from residual_mppi_gym.types import StatefulDynamics

Tensor = torch.Tensor


class ObservationDynamics:
    """A plain ``f(obs, act) -> next_obs`` model seen as a :class:`StatefulDynamics`.

    Its state *is* the observation: ``initial_state`` returns the observation, ``observe``
    is the identity.

    Args:
        fn: ``(N, n), (N, m) -> (N, n)``.
    """

    def __init__(self, fn: Callable[[Tensor, Tensor], Tensor]) -> None:
        self.fn = fn

    def initial_state(self, obs: Tensor, env: Any | None = None) -> Tensor:  # noqa: D102
        return obs

    def step(self, state: Tensor, action: Tensor) -> Tensor:  # noqa: D102
        return self.fn(state, action)

    def observe(self, state: Tensor) -> Tensor:  # noqa: D102
        return state

    def __repr__(self) -> str:
        return f"ObservationDynamics({self.fn!r})"


def is_stateful(obj: Any) -> bool:
    """Whether ``obj`` implements ``initial_state``, ``step`` and ``observe``."""
    return all(callable(getattr(obj, name, None)) for name in ("initial_state", "step", "observe"))


def as_stateful(dynamics: Any) -> StatefulDynamics:
    """Return ``dynamics`` itself if stateful, else wrap a callable in :class:`ObservationDynamics`."""
    if is_stateful(dynamics):
        return dynamics
    if callable(dynamics):
        return ObservationDynamics(dynamics)
    raise TypeError(
        "dynamics must be a callable (obs, action) -> next_obs or an object with "
        f"initial_state/step/observe methods, got {type(dynamics).__name__}"
    )
