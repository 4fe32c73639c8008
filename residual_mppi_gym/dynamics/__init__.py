"""Dynamics models the planner rolls samples through, and how to learn them."""

from residual_mppi_gym.dynamics.analytic import PendulumDynamics, PendulumStateDynamics
from residual_mppi_gym.dynamics.base import ObservationDynamics, as_stateful, is_stateful
from residual_mppi_gym.dynamics.dataset import TransitionDataset, WindowBatch
from residual_mppi_gym.dynamics.mlp import MLPDynamics
from residual_mppi_gym.dynamics.oracle import MuJoCoSimulatorDynamics
from residual_mppi_gym.dynamics.split import SplitStateDynamics
from residual_mppi_gym.dynamics.training import (
    DynamicsTrainingConfig,
    TrainingHistory,
    multi_step_loss,
    open_loop_error,
    train_dynamics,
)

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
__all__ += ["DynamicsBuildConfig", "build_dynamics"]

_LAZY = {"DynamicsBuildConfig": "build", "build_dynamics": "build"}


def __getattr__(name: str):  # the builder is a runnable module: import it only when asked (python -m ... .build)
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(f"{__name__}.{_LAZY[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
