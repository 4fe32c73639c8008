"""Moved to :mod:`residual_mppi_gym.racing.task` (the racing case lives in one package, :mod:`residual_mppi_gym.racing`).

This old path still works: every name forwards, with a ``DeprecationWarning``, to the task
module, or to where it went: the report hooks (``lap_metrics``, ``TABLE2``, ``LAP_METRICS``)
to :mod:`residual_mppi_gym.racing.report`, ``ProgressReward`` to :mod:`residual_mppi_gym.racing.rewards`.
"""

from residual_mppi_gym.utils.deprecation import moved

__getattr__ = moved(
    __name__,
    {
        "residual_mppi_gym.racing.report": {"LAP_METRICS", "TABLE2", "lap_metrics"},
        "residual_mppi_gym.racing.rewards": {"ProgressReward"},
        "residual_mppi_gym.racing.task": None,
    },
)
