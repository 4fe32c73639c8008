"""Prior policies: the interface and adapters for SB3 models and torch distributions."""

from residual_mppi_gym.priors.adapt import as_prior
from residual_mppi_gym.priors.base import PriorPolicy
from residual_mppi_gym.priors.sb3 import SB3Prior
from residual_mppi_gym.priors.torch import TorchPrior
from residual_mppi_gym.utils.deprecation import moved

__all__ = ["PriorPolicy", "SB3Prior", "TorchPrior", "as_prior"]

# The imitation pipeline's names were re-exported here; a core package does not import a pipeline.
__getattr__ = moved(
    __name__,
    "residual_mppi_gym.priors.imitation",
    {"BehaviourCloningConfig", "ImitationConfig", "behaviour_cloning", "clone_expert", "collect_demonstrations"},
)
