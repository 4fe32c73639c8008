"""Each task's report hooks by task name: what the harness records and the report shows beyond the generic tables.

A :class:`~residual_mppi_gym.tasks.Task` is only the problem; its per-step trace, the paper's
numbers, whole-episode metrics and figures are a :class:`~residual_mppi_gym.eval.hooks.TaskReport`
here, found by the task's name: the MuJoCo tasks' in :mod:`residual_mppi_gym.eval.mujoco`,
pointmaze's in :mod:`residual_mppi_gym.eval.maze`, the racetrack's in
:mod:`residual_mppi_gym.eval.racetrack`. A task without one gets the generic report (tables and
``rewards.png``). Register one for a task of your own with :func:`register_task_report`.

Example:
    >>> task_report("racetrack").episode_metrics.count_label, task_report("hopper").trace.y
    ('flying laps', 'z')
    >>> task_report("pendulum") == TaskReport()
    True
"""

from __future__ import annotations

from residual_mppi_gym.eval import maze, mujoco, racetrack
from residual_mppi_gym.eval.hooks import TaskReport

#: Task name -> its report hooks.
TASK_REPORTS: dict[str, TaskReport] = {
    **mujoco.REPORTS,
    "pointmaze": maze.REPORT,
    "racetrack": racetrack.REPORT,
    "racetrack-grip": racetrack.REPORT,  # the same track and metrics on the grip-limited car
}

_NONE = TaskReport()


def task_report(name: str) -> TaskReport:
    """The report hooks of the task called ``name`` (an empty :class:`TaskReport` if it has none)."""
    return TASK_REPORTS.get(name, _NONE)


def register_task_report(name: str, report: TaskReport) -> None:
    """Use ``report`` for the task called ``name`` (replacing any it had).

    The harness's in-process episodes (``workers=0``) and the report see it; Ray workers look
    tasks and reports up in their own processes, so register there too (or in a module they import).

    Raises:
        TypeError: ``report`` is not a :class:`TaskReport`.
    """
    if not isinstance(report, TaskReport):
        raise TypeError(f"expected a TaskReport, got {type(report).__name__}")
    TASK_REPORTS[name] = report
