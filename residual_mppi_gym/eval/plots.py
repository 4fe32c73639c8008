"""Moved: :func:`plot_open_loop_errors` is the dynamics study's figure (:mod:`residual_mppi_gym.eval.dynamics_study`).

The helpers every figure shares are :mod:`residual_mppi_gym.utils.figures`.
"""

from residual_mppi_gym.utils.deprecation import moved

__getattr__ = moved(__name__, "residual_mppi_gym.eval.dynamics_study", {"plot_open_loop_errors"})
