"""residual-mppi-gym: customize a trained policy at execution time with Residual-MPPI.

The method is *Residual-MPPI: Online Policy Customization for Continuous Control*
(ICLR 2025). Wrap an env and an SB3 policy; every ``step`` then plans a few steps ahead
and executes an action serving both a new add-on reward and the prior's own goals.

The public names are imported on first use (PEP 562, :mod:`residual_mppi_gym.utils.lazy`): importing
a part of the package (``residual_mppi_gym.planner``) costs only that part.
"""

from typing import TYPE_CHECKING

from residual_mppi_gym._version import __version__
from residual_mppi_gym.utils.lazy import lazy_exports

if TYPE_CHECKING:
    from residual_mppi_gym.planner.box import ResidualMPPI
    from residual_mppi_gym.planner.config import MPPIConfig
    from residual_mppi_gym.planner.diagnostics import PlanInfo
    from residual_mppi_gym.policy import ResidualMPPIPolicy
    from residual_mppi_gym.wrappers.addon import AddonRewardWrapper
    from residual_mppi_gym.wrappers.residual_mppi import ResidualMPPIWrapper

__getattr__, __dir__ = lazy_exports(
    __name__,
    [
        "residual_mppi_gym.planner.box:ResidualMPPI",
        "residual_mppi_gym.planner.config:MPPIConfig",
        "residual_mppi_gym.planner.diagnostics:PlanInfo",
        "residual_mppi_gym.policy:ResidualMPPIPolicy",
        "residual_mppi_gym.wrappers.addon:AddonRewardWrapper",
        "residual_mppi_gym.wrappers.residual_mppi:ResidualMPPIWrapper",
    ],
)

__all__ = [
    "AddonRewardWrapper",
    "MPPIConfig",
    "PlanInfo",
    "ResidualMPPI",
    "ResidualMPPIPolicy",
    "ResidualMPPIWrapper",
    "__version__",
]
