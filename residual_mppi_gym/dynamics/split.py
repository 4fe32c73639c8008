"""Moved to :mod:`residual_mppi_gym.racing.split` (the racing case lives in one package, :mod:`residual_mppi_gym.racing`).

This old path still works: every name forwards there, with a ``DeprecationWarning``.
"""

from residual_mppi_gym.utils.deprecation import moved

__getattr__ = moved(__name__, "residual_mppi_gym.racing.split")
