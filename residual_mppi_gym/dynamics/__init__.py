"""Dynamics models the planner rolls samples through."""

from residual_mppi_gym.dynamics.analytic import PendulumDynamics, PendulumStateDynamics
from residual_mppi_gym.dynamics.base import ObservationDynamics, as_stateful, is_stateful

__all__ = ["ObservationDynamics", "PendulumDynamics", "PendulumStateDynamics", "as_stateful", "is_stateful"]
