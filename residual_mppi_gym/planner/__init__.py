"""The Residual-MPPI planner: configuration, objectives, the tensor core and its ``Box`` adapter."""

from residual_mppi_gym.planner.box import ResidualMPPI
from residual_mppi_gym.planner.config import MPPIConfig
from residual_mppi_gym.planner.core import PlanDiagnostics, PlanInfo, ResidualMPPICore
from residual_mppi_gym.planner.objectives import Objective, build_objective

__all__ = [
    "MPPIConfig",
    "Objective",
    "PlanDiagnostics",
    "PlanInfo",
    "ResidualMPPI",
    "ResidualMPPICore",
    "build_objective",
]
