"""Dynamics models the planner rolls samples through, and how to learn them."""

from typing import Any

from residual_mppi_gym.dynamics.analytic import PendulumDynamics, PendulumStateDynamics
from residual_mppi_gym.dynamics.base import ObservationDynamics, as_stateful, is_stateful
from residual_mppi_gym.dynamics.dataset import TransitionDataset, WindowBatch
from residual_mppi_gym.dynamics.mlp import MLPDynamics
from residual_mppi_gym.dynamics.oracle import MuJoCoSimulatorDynamics
from residual_mppi_gym.dynamics.training import (
    DynamicsTrainingConfig,
    TrainingHistory,
    multi_step_loss,
    open_loop_error,
    train_dynamics,
)
from residual_mppi_gym.utils.deprecation import moved

__all__ = [
    "DynamicsTrainingConfig",
    "MLPDynamics",
    "MuJoCoSimulatorDynamics",
    "ObservationDynamics",
    "PendulumDynamics",
    "PendulumStateDynamics",
    "SplitStateDynamics",
    "TrainingHistory",
    "TransitionDataset",
    "WindowBatch",
    "as_stateful",
    "is_stateful",
    "multi_step_loss",
    "open_loop_error",
    "train_dynamics",
]
# The builder's names were re-exported here; a core package does not import a pipeline.
_moved = moved(__name__, "residual_mppi_gym.dynamics.build", {"DynamicsBuildConfig", "build_dynamics"})


def __getattr__(name: str) -> Any:
    if name == "SplitStateDynamics":  # the racetrack's model lives with the racing case; loaded on first use
        from residual_mppi_gym.racing.split import SplitStateDynamics

        return SplitStateDynamics
    return _moved(name)
