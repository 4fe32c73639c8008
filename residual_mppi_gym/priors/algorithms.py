"""The SB3 algorithms a prior can come from, by name: what loaders and the trainer share.

Example:
    >>> algo_class("sac").__name__, ALGOS[:3]
    ('SAC', ('SAC', 'TQC', 'PPO'))
"""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from stable_baselines3.common.base_class import BaseAlgorithm

#: The algorithms :class:`~residual_mppi_gym.priors.SB3Prior` adapts and ``train-prior`` trains.
ALGOS: tuple[str, ...] = ("SAC", "TQC", "PPO", "A2C", "TD3", "DDPG")


def algo_class(name: str) -> type[BaseAlgorithm]:
    """Return the SB3 / sb3-contrib class called ``name`` (case-insensitive).

    Raises:
        ValueError: ``name`` is no SB3 algorithm.
    """
    name = name.upper()
    if name == "TQC":
        from sb3_contrib import TQC

        return TQC
    import stable_baselines3 as sb3

    if not hasattr(sb3, name):
        raise ValueError(f"unknown algorithm {name!r}; expected one of {ALGOS}")
    algo: type[BaseAlgorithm] = getattr(sb3, name)
    return algo
