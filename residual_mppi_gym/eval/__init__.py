"""Evaluation: the paper's Table 1 harness (:mod:`~residual_mppi_gym.eval.harness`), its methods, report and figures.

The names below are imported on first use, so ``residual_mppi_gym.eval.episodes`` and the
dynamics study do not load the harness.

Example:
    >>> from residual_mppi_gym.eval import EvalConfig, EvalSpec
    >>> config = EvalConfig(EvalSpec("halfcheetah", samples=1000), methods="prior,residual", episodes=10)
    >>> config.methods, list(config.seeds)[:3]
    (('prior', 'residual'), [0, 1, 2])
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "EvalConfig": "harness",
    "RunDirMismatchError": "harness",
    "evaluate": "harness",
    "EvalSpec": "jobs",
    "FewShotConfig": "jobs",
    "METHODS": "methods",
    "Method": "methods",
    "parse_methods": "methods",
    "write_report": "report",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    if name not in _EXPORTS:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return getattr(importlib.import_module(f"{__name__}.{_EXPORTS[name]}"), name)
