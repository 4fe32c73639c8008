"""Prior policies: the interface and adapters for SB3 models and torch distributions.

The names are imported on first use, so the interface (:mod:`residual_mppi_gym.priors.base`,
which the planner uses) loads without SB3.
"""

from typing import TYPE_CHECKING

from residual_mppi_gym.utils.lazy import lazy_exports

if TYPE_CHECKING:
    from residual_mppi_gym.priors.adapt import as_prior
    from residual_mppi_gym.priors.base import PriorPolicy
    from residual_mppi_gym.priors.sb3 import SB3Prior
    from residual_mppi_gym.priors.torch import TorchPrior

__getattr__, __dir__ = lazy_exports(
    __name__,
    [
        "residual_mppi_gym.priors.adapt:as_prior",
        "residual_mppi_gym.priors.base:PriorPolicy",
        "residual_mppi_gym.priors.sb3:SB3Prior",
        "residual_mppi_gym.priors.torch:TorchPrior",
    ],
)

__all__ = [
    "PriorPolicy",
    "SB3Prior",
    "TorchPrior",
    "as_prior",
]
