"""A run directory's episodes as TensorBoard runs, one per method, through SB3's ``Logger``.

``residual-mppi evaluate --tensorboard DIR`` calls :func:`write_run_tensorboard` after the run:
``DIR/<method>/`` gets one event file whose scalars ``episode/total``, ``episode/basic``,
``episode/addon``, ``episode/metric`` and ``episode/planning_ms`` are each episode's, at TensorBoard
step = the episode's reset seed, so TensorBoard overlays the methods seed by seed. Per-step plan
diagnostics of a live run come from :class:`~residual_mppi_gym.wrappers.PlanLogger` instead.
"""

from __future__ import annotations

import math
import os
from pathlib import Path

from residual_mppi_gym.eval.report import load_episodes
from residual_mppi_gym.wrappers.plan_logger import make_logger

#: The episode result fields written, as ``episode/<field>``.
FIELDS = ("total", "basic", "addon", "metric", "planning_ms", "steps")


def write_run_tensorboard(out: str | os.PathLike[str], logdir: str | os.PathLike[str]) -> dict[str, int]:
    """Write every episode of the run directory ``out`` under ``logdir/<method>/``.

    Args:
        out: A run directory made by ``residual-mppi evaluate``.
        logdir: TensorBoard's log directory.

    Returns:
        ``{method: episodes written}``.

    Raises:
        ImportError: without the ``tensorboard`` package (the ``logging`` extra).
    """
    written = {}
    for method, records in load_episodes(Path(out)).items():
        logger, _ = make_logger(Path(logdir) / method, formats=("tensorboard",))
        try:
            for record in sorted(records, key=lambda r: int(r["seed"])):
                result = record["result"]
                for name in FIELDS:
                    value = result.get(name)
                    if isinstance(value, (int, float)) and math.isfinite(value):
                        logger.record(f"episode/{name}", float(value))
                logger.dump(int(record["seed"]))
        finally:
            logger.close()
        written[method] = len(records)
    return written
