"""What a task's report adds to the generic tables: a per-step trace, the paper's numbers, episode metrics, figures.

These are evaluation concerns, so they live here and not in :class:`~residual_mppi_gym.tasks.Task`
(a task is only the problem). :mod:`residual_mppi_gym.eval.task_reports` holds each task's
:class:`TaskReport` by task name.

Example:
    >>> report = TaskReport(trace=Trace("step", "angle", "step", "angle (rad)", lambda next_obs, info: {"angle": 0.0}))
    >>> report.trace.ylabel, report.paper, report.episode_metrics
    ('angle (rad)', None, None)
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any


@dataclass(frozen=True)
class Trace:
    """What the paper's visualisation figure plots for a task, one line per method.

    Attributes:
        x: Key of the horizontal axis (``"step"`` for the step index) in :attr:`values`' output.
        y: Key of the vertical axis.
        xlabel: Axis label.
        ylabel: Axis label.
        values: ``(next_obs, info) -> {key: float}`` recorded after every step.
    """

    x: str
    y: str
    xlabel: str
    ylabel: str
    values: Callable[[Any, dict[str, Any]], dict[str, float]]


@dataclass(frozen=True)
class EpisodeMetrics:
    """Metrics of a whole episode from its step infos (lap times), pooled over episodes in reports.

    Attributes:
        compute: ``infos -> {key: [values]}`` from the infos of one episode's steps, in order;
            a report pools each key's values over every episode of a method (mean ± std).
        labels: Column header of each key, in table order.
        digits: Decimals of each key in tables (default 2).
        count_label: Header of the column counting the first key's pooled values.
        note: One line for the report: what is pooled, and how the paper measured it.
        heading: The report's section heading of the table.
    """

    compute: Callable[[Sequence[dict[str, Any]]], dict[str, list[float]]]
    labels: dict[str, str]
    digits: dict[str, int] = field(default_factory=dict)
    count_label: str = "n"
    note: str = ""
    heading: str = "Per lap"


@dataclass(frozen=True)
class TaskReport:
    """What the harness records and the report shows for one task beyond the generic tables.

    Attributes:
        trace: What to record per step and plot in the visualisation figure (``trace.png``).
        paper: The paper's numbers for this task: Table 1 rows
            (``{paper_key: {"total", "basic", "metric", "addon": (mean, std)}}``), or rows of
            :attr:`episode_metrics` keys by method name (the racetrack's Table 2; ``nan``: failed).
        episode_metrics: Whole-episode metrics (e.g. lap time and off-course steps per lap),
            computed from each episode's step infos and reported pooled over episodes.
        figures: Task-specific figures of a run directory, ``(episodes, out_dir) -> [paths]``
            (``episodes``: :func:`residual_mppi_gym.eval.report.load_episodes`), drawn by the
            report after the generic ones (the racetrack's racing lines and additive actions).
    """

    trace: Trace | None = None
    paper: dict[str, dict[str, tuple[float, float]]] | None = None
    episode_metrics: EpisodeMetrics | None = None
    figures: Callable[[Any, Any], list[Any]] | None = None
