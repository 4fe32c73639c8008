"""The racing metrics of the paper's GTS table: lap time and off-course steps per lap.

:class:`~residual_mppi_gym.racing.env.RacetrackEnv` reports a finished lap in the
``info`` of the step that completes it (``lap_time`` [s], interpolated within the step, and
``lap_off_course_steps``: the policy steps of that lap that ended with the car's centre off
the tarmac). :func:`lap_stats` collects them from any sequence of infos.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any


@dataclass(frozen=True)
class LapStats:
    """Completed laps of one or more episodes.

    Attributes:
        lap_times: Time of each lap [s].
        off_course_steps: Off-course policy steps of each lap.
    """

    lap_times: tuple[float, ...]
    off_course_steps: tuple[int, ...]

    def __post_init__(self) -> None:
        if len(self.lap_times) != len(self.off_course_steps):
            raise ValueError(
                f"expected one off-course count per lap, got {len(self.lap_times)} lap times "
                f"and {len(self.off_course_steps)} counts"
            )

    @property
    def laps(self) -> int:
        """Number of completed laps."""
        return len(self.lap_times)

    @property
    def mean_lap_time(self) -> float:
        """Mean lap time [s] (``nan`` without a completed lap)."""
        return sum(self.lap_times) / self.laps if self.laps else math.nan

    @property
    def mean_off_course_steps(self) -> float:
        """Mean off-course steps per lap (``nan`` without a completed lap)."""
        return sum(self.off_course_steps) / self.laps if self.laps else math.nan


def lap_stats(infos: Iterable[Mapping[str, Any]], skip_first: bool = False) -> LapStats:
    """Collect the laps reported in a sequence of step infos.

    Args:
        infos: Step infos of :class:`~residual_mppi_gym.racing.env.RacetrackEnv`, one or
            more episodes in order (a reset's info, with ``time == 0``, starts an episode).
        skip_first: Leave out each episode's first lap (from the start, not a flying lap).

    Returns:
        The laps.

    Example:
        >>> infos = [{"time": 0.0}, {"lap_time": 11.3, "lap_off_course_steps": 2}, {"lap_time": 9.0, "lap_off_course_steps": 0}]
        >>> lap_stats(infos, skip_first=True)
        LapStats(lap_times=(9.0,), off_course_steps=(0,))
    """
    times: list[float] = []
    offs: list[int] = []
    first = True
    for info in infos:
        if info.get("time") == 0.0:
            first = True
        if "lap_time" in info:
            if not (skip_first and first):
                times.append(float(info["lap_time"]))
                offs.append(int(info["lap_off_course_steps"]))
            first = False
    return LapStats(tuple(times), tuple(offs))
