"""Dynamics models the planner rolls samples through, and how to learn them.

The names are imported on first use, so the model protocol (:mod:`residual_mppi_gym.dynamics.base`,
which the planner uses) loads without gymnasium. The racetrack's split-state model lives with the
racing case: :class:`residual_mppi_gym.racing.split.SplitStateDynamics`.
"""

from typing import TYPE_CHECKING

from residual_mppi_gym.utils.lazy import lazy_exports

if TYPE_CHECKING:
    from residual_mppi_gym.dynamics.analytic import PendulumDynamics, PendulumStateDynamics
    from residual_mppi_gym.dynamics.base import ObservationDynamics, as_stateful, is_stateful
    from residual_mppi_gym.dynamics.dataset import TransitionDataset, WindowBatch
    from residual_mppi_gym.dynamics.ensemble import EnsembleDynamics, train_ensemble
    from residual_mppi_gym.dynamics.mlp import MLPDynamics
    from residual_mppi_gym.dynamics.simulator import MuJoCoSimulatorDynamics
    from residual_mppi_gym.dynamics.training import (
        DynamicsTrainingConfig,
        TrainingHistory,
        multi_step_loss,
        open_loop_error,
        train_dynamics,
    )

__getattr__, __dir__ = lazy_exports(
    __name__,
    [
        "residual_mppi_gym.dynamics.analytic:PendulumDynamics",
        "residual_mppi_gym.dynamics.analytic:PendulumStateDynamics",
        "residual_mppi_gym.dynamics.base:ObservationDynamics",
        "residual_mppi_gym.dynamics.base:as_stateful",
        "residual_mppi_gym.dynamics.base:is_stateful",
        "residual_mppi_gym.dynamics.dataset:TransitionDataset",
        "residual_mppi_gym.dynamics.dataset:WindowBatch",
        "residual_mppi_gym.dynamics.ensemble:EnsembleDynamics",
        "residual_mppi_gym.dynamics.ensemble:train_ensemble",
        "residual_mppi_gym.dynamics.mlp:MLPDynamics",
        "residual_mppi_gym.dynamics.simulator:MuJoCoSimulatorDynamics",
        "residual_mppi_gym.dynamics.training:DynamicsTrainingConfig",
        "residual_mppi_gym.dynamics.training:TrainingHistory",
        "residual_mppi_gym.dynamics.training:multi_step_loss",
        "residual_mppi_gym.dynamics.training:open_loop_error",
        "residual_mppi_gym.dynamics.training:train_dynamics",
    ],
)

__all__ = [
    "DynamicsTrainingConfig",
    "EnsembleDynamics",
    "MLPDynamics",
    "MuJoCoSimulatorDynamics",
    "ObservationDynamics",
    "PendulumDynamics",
    "PendulumStateDynamics",
    "TrainingHistory",
    "TransitionDataset",
    "WindowBatch",
    "as_stateful",
    "is_stateful",
    "multi_step_loss",
    "open_loop_error",
    "train_dynamics",
    "train_ensemble",
]
