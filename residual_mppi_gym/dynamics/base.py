"""Adapters that give every dynamics model the planner's stateful interface."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import torch

from residual_mppi_gym.types import DynamicsFn, StatefulDynamics

if TYPE_CHECKING:
    from typing_extensions import TypeIs

Tensor = torch.Tensor


class ObservationDynamics:
    """A plain ``f(obs, act) -> next_obs`` model seen as a :class:`StatefulDynamics`.

    Its state *is* the observation: ``initial_state`` returns the observation, ``observe``
    is the identity, and :attr:`state_is_observation` says so to the planner (which then rolls
    the observation rows themselves).

    Args:
        fn: ``(N, n), (N, m) -> (N, n)``.
    """

    #: The planner's flag (:func:`state_is_observation`): states are observations, ``observe`` the identity.
    state_is_observation = True

    def __init__(self, fn: DynamicsFn) -> None:
        self.fn = fn

    def initial_state(self, obs: Tensor, env: Any | None = None) -> Tensor:  # noqa: D102
        return obs

    def step(self, state: Tensor, action: Tensor) -> Tensor:  # noqa: D102
        return self.fn(state, action)

    def observe(self, state: Tensor) -> Tensor:  # noqa: D102
        return state

    def __repr__(self) -> str:
        return f"ObservationDynamics({self.fn!r})"


def is_stateful(obj: object) -> TypeIs[StatefulDynamics]:
    """Whether ``obj`` implements ``initial_state``, ``step`` and ``observe``."""
    return all(callable(getattr(obj, name, None)) for name in ("initial_state", "step", "observe"))


def state_is_observation(dynamics: StatefulDynamics) -> bool:
    """Whether a model's states are its observations (its ``state_is_observation`` is ``True``).

    The flag is optional: a :class:`~residual_mppi_gym.types.StatefulDynamics` without it
    has states of its own. :class:`ObservationDynamics` sets it.
    """
    return getattr(dynamics, "state_is_observation", False) is True


def as_stateful(dynamics: DynamicsFn | StatefulDynamics) -> StatefulDynamics:
    """Return ``dynamics`` itself if stateful, else wrap a callable in :class:`ObservationDynamics`."""
    if is_stateful(dynamics):
        return dynamics
    if callable(dynamics):
        return ObservationDynamics(dynamics)
    raise TypeError(
        "dynamics must be a callable (obs, action) -> next_obs or an object with "
        f"initial_state/step/observe methods, got {type(dynamics).__name__}"
    )
