"""``as_prior``: anything the wrappers accept as a prior, as a :class:`~residual_mppi_gym.priors.PriorPolicy`.

It knows both the interface (:mod:`~residual_mppi_gym.priors.base`) and the SB3 adapter
(:mod:`~residual_mppi_gym.priors.sb3`), so it lives above both, and neither imports the other back.
"""

from __future__ import annotations

from typing import Any

from residual_mppi_gym.priors.base import PriorPolicy
from residual_mppi_gym.priors.sb3 import SB3Prior


def as_prior(prior: object, *, vec_normalize: Any | None = None) -> PriorPolicy:
    """Return a :class:`PriorPolicy`: ``prior`` itself, or an SB3 model wrapped in ``SB3Prior``.

    An SB3 model reads its observations through the ``VecNormalize`` statistics of
    ``vec_normalize`` or, without it, of the ``VecNormalize`` its ``get_env()`` is or wraps
    (:mod:`residual_mppi_gym.priors.statistics`; ``repr`` of the result says which).

    Args:
        prior: A ``PriorPolicy`` or a Stable-Baselines3 model.
        vec_normalize: The SB3 ``VecNormalize`` the model was trained under (SB3 models only).

    Raises:
        TypeError: ``prior`` is neither, ``vec_normalize`` is no ``VecNormalize``, or
            ``vec_normalize`` comes with a ``PriorPolicy`` (which reads observations its own way).
    """
    if isinstance(prior, PriorPolicy):
        if vec_normalize is not None:
            raise TypeError(
                f"vec_normalize= applies to an SB3 model, but the prior is already a {type(prior).__name__}, which reads "
                "observations its own way: pass the SB3 model itself with vec_normalize=, or build "
                "SB3Prior(model, vec_normalize=...)"
            )
        return prior
    from stable_baselines3.common.base_class import BaseAlgorithm

    if isinstance(prior, BaseAlgorithm):
        return SB3Prior(prior, vec_normalize=vec_normalize)
    raise TypeError(
        f"prior must be a PriorPolicy (SB3Prior, TorchPrior, ...) or a Stable-Baselines3 model, got {type(prior).__name__}"
    )
