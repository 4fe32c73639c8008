"""Prior policies: the interface and adapters for SB3 models and torch distributions."""

from residual_mppi_gym.priors.base import PriorPolicy
from residual_mppi_gym.priors.sb3 import SB3Prior
from residual_mppi_gym.priors.torch import TorchPrior

__all__ = ["PriorPolicy", "SB3Prior", "TorchPrior"]
__all__ += ["BehaviourCloningConfig", "ImitationConfig", "behaviour_cloning", "clone_expert", "collect_demonstrations"]


def __getattr__(name: str):  # imitation is a runnable module: import it only when asked (python -m ... .imitation)
    if name in __all__[3:]:
        from residual_mppi_gym.priors import imitation

        return getattr(imitation, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
