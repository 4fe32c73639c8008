"""residual-mppi-gym: customize a trained policy at execution time with Residual-MPPI.

The method is *Residual-MPPI: Online Policy Customization for Continuous Control*
(ICLR 2025). Wrap an env and an SB3 policy; every ``step`` then plans a few steps ahead
and executes an action serving both a new add-on reward and the prior's own goals.
"""

from residual_mppi_gym._version import __version__
from residual_mppi_gym.planner import MPPIConfig, PlanInfo, ResidualMPPI
from residual_mppi_gym.policy import ResidualMPPIPolicy
from residual_mppi_gym.wrappers import AddonRewardWrapper, ResidualMPPIWrapper

__all__ = [
    "AddonRewardWrapper",
    "MPPIConfig",
    "PlanInfo",
    "ResidualMPPI",
    "ResidualMPPIPolicy",
    "ResidualMPPIWrapper",
    "__version__",
]
