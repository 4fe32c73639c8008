"""The Residual-MPPI planner: configuration, objectives and the batched core."""

from residual_mppi_gym.planner.config import MPPIConfig
from residual_mppi_gym.planner.core import PlanDiagnostics, PlanInfo, ResidualMPPI
from residual_mppi_gym.planner.objectives import Objective, build_objective

__all__ = ["MPPIConfig", "Objective", "PlanDiagnostics", "PlanInfo", "ResidualMPPI", "build_objective"]
