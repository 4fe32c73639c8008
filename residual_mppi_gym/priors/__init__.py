"""Prior policies: the interface and adapters for SB3 models and torch distributions."""

from residual_mppi_gym.priors.base import PriorPolicy
from residual_mppi_gym.priors.imitation import (
    BehaviourCloningConfig,
    ImitationConfig,
    behaviour_cloning,
    clone_expert,
    collect_demonstrations,
)
from residual_mppi_gym.priors.sb3 import SB3Prior
from residual_mppi_gym.priors.torch import TorchPrior

__all__ = ["PriorPolicy", "SB3Prior", "TorchPrior"]
__all__ += ["BehaviourCloningConfig", "ImitationConfig", "behaviour_cloning", "clone_expert", "collect_demonstrations"]
