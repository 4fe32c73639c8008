"""``as_prior``: anything the wrappers accept as a prior, as a :class:`~residual_mppi_gym.priors.PriorPolicy`.

It knows both the interface (:mod:`~residual_mppi_gym.priors.base`) and the SB3 adapter
(:mod:`~residual_mppi_gym.priors.sb3`), so it lives above both, and neither imports the other back.
"""

from __future__ import annotations

from residual_mppi_gym.priors.base import PriorPolicy
from residual_mppi_gym.priors.sb3 import SB3Prior


def as_prior(prior: object) -> PriorPolicy:
    """Return a :class:`PriorPolicy`: ``prior`` itself, or an SB3 model wrapped in ``SB3Prior``."""
    if isinstance(prior, PriorPolicy):
        return prior
    from stable_baselines3.common.base_class import BaseAlgorithm

    if isinstance(prior, BaseAlgorithm):
        return SB3Prior(prior)
    raise TypeError(
        f"prior must be a PriorPolicy (SB3Prior, TorchPrior, ...) or a Stable-Baselines3 model, got {type(prior).__name__}"
    )
