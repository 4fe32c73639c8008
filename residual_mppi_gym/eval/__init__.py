"""Evaluation: the paper's Table 1 harness (:mod:`~residual_mppi_gym.eval.harness`), its methods, report and figures.

Example:
    >>> from residual_mppi_gym.eval import EvalConfig, EvalSpec
    >>> config = EvalConfig(EvalSpec("halfcheetah", samples=1000), methods="prior,residual", episodes=10)
    >>> config.methods, list(config.seeds)[:3]
    (('prior', 'residual'), [0, 1, 2])
"""

from residual_mppi_gym.eval.harness import EvalConfig, RunDirMismatchError, evaluate
from residual_mppi_gym.eval.jobs import EvalSpec, FewShotConfig
from residual_mppi_gym.eval.methods import METHODS, Method, parse_methods
from residual_mppi_gym.eval.report import write_report

__all__ = [
    "METHODS",
    "EvalConfig",
    "EvalSpec",
    "FewShotConfig",
    "Method",
    "RunDirMismatchError",
    "evaluate",
    "parse_methods",
    "write_report",
]
