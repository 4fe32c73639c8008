"""The Residual-MPPI planner: configuration, objectives, the tensor core and its ``Box`` adapter.

The names are imported on first use: ``config``, ``objectives`` and ``core`` are pure tensors
(no gymnasium, no SB3); only the ``Box`` adapter (:mod:`residual_mppi_gym.planner.box`) imports gymnasium.
"""

from typing import TYPE_CHECKING

from residual_mppi_gym.utils.lazy import lazy_exports

if TYPE_CHECKING:
    from residual_mppi_gym.planner.box import ResidualMPPI
    from residual_mppi_gym.planner.config import MPPIConfig
    from residual_mppi_gym.planner.core import ResidualMPPICore
    from residual_mppi_gym.planner.diagnostics import PlanDiagnostics, PlanInfo
    from residual_mppi_gym.planner.objectives import Objective, build_objective

__getattr__, __dir__ = lazy_exports(
    __name__,
    [
        "residual_mppi_gym.planner.box:ResidualMPPI",
        "residual_mppi_gym.planner.config:MPPIConfig",
        "residual_mppi_gym.planner.core:ResidualMPPICore",
        "residual_mppi_gym.planner.diagnostics:PlanDiagnostics",
        "residual_mppi_gym.planner.diagnostics:PlanInfo",
        "residual_mppi_gym.planner.objectives:Objective",
        "residual_mppi_gym.planner.objectives:build_objective",
    ],
)

__all__ = [
    "MPPIConfig",
    "Objective",
    "PlanDiagnostics",
    "PlanInfo",
    "ResidualMPPI",
    "ResidualMPPICore",
    "build_objective",
]
