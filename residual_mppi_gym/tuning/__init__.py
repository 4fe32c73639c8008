"""Tuning a planner configuration: ``tune_config`` (and ``residual-mppi tune``), ``compare_configs``.

See ``docs/tuning.md``. Needs Optuna (``pip install 'residual-mppi-gym[tune]'``).
"""

from residual_mppi_gym.tuning.budget import BudgetError, PlanTimer
from residual_mppi_gym.tuning.compare import Comparison, compare_configs
from residual_mppi_gym.tuning.objective import EpisodeScore, TuneObjective, TuningProblem
from residual_mppi_gym.tuning.result import TrialRow, TuneResult
from residual_mppi_gym.tuning.search import tune_config
from residual_mppi_gym.tuning.space import SearchSpace, config_line, parse_config_line

__all__ = [
    "BudgetError",
    "Comparison",
    "EpisodeScore",
    "PlanTimer",
    "SearchSpace",
    "TrialRow",
    "TuneObjective",
    "TuneResult",
    "TuningProblem",
    "compare_configs",
    "config_line",
    "parse_config_line",
    "tune_config",
]
