"""The racing case's figures: racing lines over the track, and the additive action along a lap.

* ``racing_lines.png`` — the paper's trajectory figure: the track (tarmac edges solid, the end of
  the run-off strip dashed), one panel per method with its racing line over one flying lap and
  the off-course steps in red.
* ``additive_action.png`` — executed minus prior throttle and steering against lap progress over
  the same lap, one line per planner method: what the customization adds to the champion.

Both read the per-step traces the racetrack task records (``x``, ``y``, ``off_course``,
``lap``, ``lap_progress``, ``d_throttle``, ``d_steering``: :data:`REPORT`'s trace) from a run
directory's episodes. :data:`REPORT` is the task's report hooks: that trace, the paper's Table 2
(:data:`TABLE2`), the per-lap metrics (:data:`LAP_METRICS`) and these figures.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from residual_mppi_gym.eval.hooks import EpisodeMetrics, TaskReport, Trace
from residual_mppi_gym.eval.methods import label
from residual_mppi_gym.racing import layout
from residual_mppi_gym.utils.figures import panel_grid, pyplot, write_figure

#: The lap drawn: the first flying lap (lap index 1; lap 0 starts from the grid).
FLYING_LAP = 1


def _seed_record(records: Sequence[Mapping[str, Any]], seed: int | None) -> Mapping[str, Any]:
    return next((r for r in records if r["seed"] == seed), records[0])


def _common_seed(episodes: Mapping[str, Sequence[Mapping[str, Any]]]) -> int | None:
    seeds = [set(r["seed"] for r in recs) for recs in episodes.values() if recs]
    common = set.intersection(*seeds) if seeds else set()
    return min(common) if common else None


def lap_slice(trace: Mapping[str, Sequence[float]], lap: int = FLYING_LAP) -> np.ndarray:
    """Indices of the steps of lap ``lap`` in one episode's trace (all steps if it has no lap key).

    Example:
        >>> lap_slice({"lap": [0, 0, 1, 1, 1, 2]}).tolist()
        [2, 3, 4]
    """
    laps = np.asarray(trace.get("lap", []), dtype=float)
    if laps.size == 0:
        return np.arange(len(trace.get("x", [])))
    chosen = np.flatnonzero(laps == lap)
    return chosen if chosen.size else np.flatnonzero(laps == laps.max())


def _draw_track(ax: Any, track: Any, runoff: float) -> None:
    points, heading, half = track.points, track.heading, track.half_width
    normal = np.stack([-np.sin(heading), np.cos(heading)], axis=1)
    for side in (1.0, -1.0):
        for width, style in ((half, "-"), (half + runoff, "--")):
            edge = points + side * width[:, None] * normal
            edge = np.vstack([edge, edge[:1]])
            ax.plot(edge[:, 0], edge[:, 1], style, color="0.35" if style == "-" else "0.7", linewidth=0.8)


def plot_racing_lines(
    episodes: Mapping[str, Sequence[Mapping[str, Any]]], track: Any, path: str | Path, runoff: float = 3.0
) -> Path | None:
    """One panel per method: its racing line over the first flying lap, off-course steps in red.

    Args:
        episodes: ``{method: [episode records]}`` (:func:`~residual_mppi_gym.eval.report.load_episodes`).
        track: The known map (:class:`~residual_mppi_gym.racing.track.Track`).
        path: Output PNG.
        runoff: Width of the run-off strip [m], drawn dashed.

    Returns:
        ``path``, or ``None`` if no episode has an ``x``–``y`` trace.
    """
    seed = _common_seed(episodes)
    lines = {}
    for method, records in episodes.items():
        if not records:
            continue
        trace = _seed_record(records, seed).get("trace") or {}
        if "x" in trace and "y" in trace:
            idx = lap_slice(trace)
            xy = np.stack([np.asarray(trace["x"])[idx], np.asarray(trace["y"])[idx]], axis=1)
            off = np.asarray(trace.get("off_course", np.zeros(len(trace["x"]))))[idx] > 0.5
            flying = max(trace.get("lap", [FLYING_LAP]), default=FLYING_LAP) >= FLYING_LAP
            lines[method] = (xy, off, flying)
    if not lines:
        return None
    fig, axes = panel_grid(len(lines), (4.2, 2.6))
    for ax, (method, (xy, off, flying)) in zip(axes.flat, lines.items()):
        _draw_track(ax, track, runoff)
        ax.plot(xy[:, 0], xy[:, 1], color="C0", linewidth=1.2)
        ax.scatter(xy[off, 0], xy[off, 1], s=9, color="red", zorder=3, label=f"off course ({int(off.sum())} steps)")
        ax.set_title(label(method) + ("" if flying else " (no flying lap: its standing lap)"), fontsize=9)
        ax.set_aspect("equal")
        ax.set_xticks([])
        ax.set_yticks([])
        ax.legend(fontsize=7, loc="lower left", frameon=False)
    fig.suptitle(f"racing lines, first flying lap{'' if seed is None else f', seed {seed}'}", fontsize=10)
    return write_figure(fig, path)


def plot_additive_action(episodes: Mapping[str, Sequence[Mapping[str, Any]]], path: str | Path) -> Path | None:
    """Executed minus prior throttle and steering along the first flying lap, one line per planner method.

    Full-MPPI is left out: it plans without the prior, so its difference from the prior is no residual.

    Returns:
        ``path``, or ``None`` if no planner method recorded its additive action.
    """
    seed = _common_seed(episodes)
    lines = {}
    for method, records in episodes.items():
        if method in ("prior", "full") or not records:  # Full-MPPI plans without the prior: no residual to show
            continue
        trace = _seed_record(records, seed).get("trace") or {}
        if "d_throttle" in trace and "lap_progress" in trace:
            idx = lap_slice(trace)
            lines[method] = tuple(np.asarray(trace[k])[idx] for k in ("lap_progress", "d_throttle", "d_steering"))
    if not lines:
        return None
    plt = pyplot()
    fig, axes = plt.subplots(2, 1, figsize=(8.0, 4.6), dpi=120, sharex=True)
    for method, (progress, throttle, steering) in lines.items():
        axes[0].plot(progress, throttle, linewidth=1.1, label=label(method))
        axes[1].plot(progress, steering, linewidth=1.1, label=label(method))
    axes[0].set_ylabel("Δ throttle")
    axes[1].set_ylabel("Δ steering")
    axes[1].set_xlabel("lap progress (fraction of the lap)")
    for ax in axes:
        ax.axhline(0.0, color="black", linewidth=0.6)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0), frameon=False)
    fig.suptitle(f"additive action (executed − prior), first flying lap{'' if seed is None else f', seed {seed}'}", fontsize=10)
    return write_figure(fig, path)


def racing_figures(episodes: Mapping[str, Sequence[Mapping[str, Any]]], out: str | Path) -> list[Path]:
    """Both figures of a racetrack run directory (the task's ``figures`` hook)."""
    from residual_mppi_gym.racing.env import get_track

    out = Path(out)
    drawn = [
        plot_racing_lines(episodes, get_track("racetrack"), out / "racing_lines.png"),
        plot_additive_action(episodes, out / "additive_action.png"),
    ]
    return [p for p in drawn if p is not None]


def _xy(next_obs: Any, info: dict[str, Any]) -> dict[str, float]:
    """Per step: position, off course, lap and lap progress, and the additive action (executed − prior; 0 for the prior)."""
    values = {
        "x": float(next_obs[layout.X]),
        "y": float(next_obs[layout.Y]),
        "off_course": float(info["off_course"]),
        "lap": float(info.get("laps_completed", 0)),
        "lap_progress": float(info.get("lap_progress", 0.0)),
        "d_throttle": 0.0,
        "d_steering": 0.0,
    }
    if "executed_action" in info and "prior_action" in info:
        delta = np.asarray(info["executed_action"], dtype=float) - np.asarray(info["prior_action"], dtype=float)
        values["d_throttle"], values["d_steering"] = float(delta[0]), float(delta[1])
    return values


def lap_metrics(infos: Sequence[dict[str, Any]]) -> dict[str, list[float]]:
    """One episode's laps: flying laps' time and off-course steps, and the laps completed.

    The first lap starts from the grid at ~10 m/s (a standing start), so it is left out of
    ``lap_time`` and ``off_course_steps``; ``laps`` counts every completed lap (fewer than the
    env's ``laps`` means the episode ended early: beyond the run-off, or the time limit).

    Example:
        >>> infos = [{"lap_time": 9.0, "lap_off_course_steps": 3}, {}, {"lap_time": 7.4, "lap_off_course_steps": 20}]
        >>> lap_metrics(infos)
        {'lap_time': [7.4], 'off_course_steps': [20.0], 'laps': [2.0]}
    """
    from residual_mppi_gym.racing.metrics import lap_stats

    every = lap_stats(infos)
    return {
        "lap_time": [float(t) for t in every.lap_times[1:]],
        "off_course_steps": [float(c) for c in every.off_course_steps[1:]],
        "laps": [float(every.laps)],
    }


_FAILED = (math.nan, math.nan)

#: The paper's Table 2 (GTS, Lago Maggiore, 10 Hz), by method: GT Sophy 1.0, zero-/few-shot Residual-MPPI; ``nan``: failed.
TABLE2: dict[str, dict[str, tuple[float, float]]] = {
    "prior": {"lap_time": (117.77, 0.08), "off_course_steps": (93.13, 1.98)},
    "residual": {"lap_time": (123.34, 0.22), "off_course_steps": (9.03, 3.33)},
    "residual-fewshot": {"lap_time": (122.93, 0.14), "off_course_steps": (4.43, 2.39)},
    "greedy": {"lap_time": _FAILED, "off_course_steps": _FAILED},
    "guided": {"lap_time": _FAILED, "off_course_steps": _FAILED},
    "full": {"lap_time": _FAILED, "off_course_steps": _FAILED},
}

LAP_METRICS = EpisodeMetrics(
    compute=lap_metrics,
    labels={"lap_time": "Lap time (s)", "off_course_steps": "Off-course steps/lap", "laps": "Laps/episode"},
    digits={"lap_time": 2, "off_course_steps": 1, "laps": 1},
    count_label="flying laps",
    note=(
        "Flying laps (each episode's standing-start first lap left out), pooled over episodes: mean ± std over laps "
        "(ddof=0); laps/episode over episodes. The paper's Table 2 is GTS (~118 s laps at 10 Hz, GT Sophy 1.0 as "
        "the prior), so compare relative changes; its Greedy-, Guided- and Full-MPPI failed to finish a lap (—)"
    ),
)

#: The racetrack task's report hooks (:mod:`residual_mppi_gym.eval.task_reports`).
REPORT = TaskReport(
    trace=Trace("x", "y", "x (m)", "y (m)", _xy), paper=TABLE2, episode_metrics=LAP_METRICS, figures=racing_figures
)
