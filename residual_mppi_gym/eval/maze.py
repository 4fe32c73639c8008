"""The maze task's figure: every method's trajectories over the maze, the hazard and the goals.

* ``maze.png`` — the walls as grey cells, the start and goal columns shaded, the hazard disc in
  red, and each method's ball trajectories (every episode of the run) in one colour, one panel
  per method, each episode's goal as a dashed circle of the success radius (0.45 m) and its
  end marked (a dot where it reached the goal, a cross where it ran out of time).

It reads the per-step traces the pointmaze task records (``x``, ``y``, ``goal_x``, ``goal_y``,
``in_hazard``: :data:`REPORT`'s trace) from a run directory's episodes, and is written atomically.
:data:`REPORT` is the task's report hooks: that trace, its episode metrics (success, steps to
the goal, hazard steps) and this figure.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from residual_mppi_gym.eval.hooks import EpisodeMetrics, TaskReport, Trace
from residual_mppi_gym.eval.methods import label
from residual_mppi_gym.rewards.maze import GOAL_DISTANCE
from residual_mppi_gym.tasks.pointmaze import HAZARD, MAZE_MAP
from residual_mppi_gym.utils.figures import panel_grid, write_figure


def _draw_maze(ax: Any, maze_map: Sequence[Sequence[Any]], hazard: Any) -> None:
    from matplotlib.patches import Circle, Rectangle

    rows, cols = len(maze_map), len(maze_map[0])
    for i, row in enumerate(maze_map):
        for j, cell in enumerate(row):
            x0, y0 = j - cols / 2, rows / 2 - (i + 1)  # lower-left corner of a 1 m cell
            colour = {1: "0.55", "r": "#dbe9f6", "g": "#dff2df", "c": "#efe8d8"}.get(cell)
            if colour is not None:
                ax.add_patch(Rectangle((x0, y0), 1.0, 1.0, facecolor=colour, edgecolor="none", zorder=0))
    for (cx, cy), r in zip(hazard.centres, hazard.radii):
        ax.add_patch(Circle((cx, cy), r, facecolor="red", alpha=0.35, edgecolor="red", zorder=1))
    ax.set_xlim(-cols / 2, cols / 2)
    ax.set_ylim(-rows / 2, rows / 2)
    ax.set_aspect("equal")
    ax.set_xticks([])
    ax.set_yticks([])


def plot_maze_trajectories(
    episodes: Mapping[str, Sequence[Mapping[str, Any]]],
    path: str | Path,
    maze_map: Sequence[Sequence[Any]],
    hazard: Any,
    goal_distance: float = 0.45,
) -> Path | None:
    """One panel per method: the ball's trajectory of every episode over the maze, in the method's colour.

    Args:
        episodes: ``{method: [episode records]}`` (:func:`~residual_mppi_gym.eval.report.load_episodes`).
        path: Output PNG (written atomically).
        maze_map: The maze (``1`` walls, ``'r'``/``'g'``/``'c'`` start/goal cells, ``0`` floor).
        hazard: The :class:`~residual_mppi_gym.rewards.maze.HazardPenalty` (its ``centres``, ``radii``).
        goal_distance: The success radius [m] drawn round each episode's goal.

    Returns:
        ``path``, or ``None`` if no episode has an ``x``–``y`` trace.
    """
    from matplotlib.patches import Circle

    lines: dict[str, list[dict[str, np.ndarray]]] = {}
    for method, records in episodes.items():
        for record in records:
            trace = record.get("trace") or {}
            if trace.get("x") and trace.get("y"):
                lines.setdefault(method, []).append({k: np.asarray(v, dtype=float) for k, v in trace.items()})
    if not lines:
        return None
    width = len(maze_map[0]) / len(maze_map)
    fig, axes = panel_grid(len(lines), (3.4 * width, 3.4))
    for index, (ax, (method, traces)) in enumerate(zip(axes.flat, lines.items())):
        colour = f"C{index % 10}"
        _draw_maze(ax, maze_map, hazard)
        inside = 0
        for trace in traces:
            x, y = trace["x"], trace["y"]
            ax.plot(x, y, color=colour, linewidth=1.0, alpha=0.8, zorder=2)
            if "goal_x" in trace and "goal_y" in trace and trace["goal_x"].size:
                goal = (trace["goal_x"][-1], trace["goal_y"][-1])
                ax.add_patch(Circle(goal, goal_distance, fill=False, edgecolor="green", linestyle="--", linewidth=0.8))
                reached = np.hypot(x[-1] - goal[0], y[-1] - goal[1]) <= goal_distance
                ax.plot(x[-1], y[-1], "o" if reached else "x", color=colour, markersize=4, zorder=3)
            inside += int(np.sum(trace.get("in_hazard", np.zeros(0)) > 0.5))
        episodes_word = "episode" if len(traces) == 1 else "episodes"
        ax.set_title(f"{label(method)}: {len(traces)} {episodes_word}, {inside} steps in the hazard", fontsize=9)
    fig.suptitle("ball trajectories (hazard red, goals dashed green)", fontsize=10)
    return write_figure(fig, path)


def maze_figures(episodes: Mapping[str, Sequence[Mapping[str, Any]]], out: str | Path) -> list[Path]:
    """The pointmaze task's figures of a run directory (its ``figures`` hook): ``maze.png``."""
    drawn = plot_maze_trajectories(episodes, Path(out) / "maze.png", MAZE_MAP, HAZARD, GOAL_DISTANCE)
    return [drawn] if drawn is not None else []


def _trace(next_obs: Any, info: dict[str, Any]) -> dict[str, float]:
    """Per step: the ball's position, whether it is in the hazard, and the episode's goal."""
    x, y = (float(v) for v in next_obs["achieved_goal"][:2])
    gx, gy = (float(v) for v in next_obs["desired_goal"][:2])
    return {"x": x, "y": y, "in_hazard": float(HAZARD.inside((x, y))), "goal_x": gx, "goal_y": gy}


def maze_episode_metrics(infos: Sequence[Mapping[str, Any]]) -> dict[str, list[float]]:
    """One episode's success (1/0), steps to the goal (if reached) and steps inside the hazard.

    Example:
        >>> infos = [{"success": False, "in_hazard": True}, {"success": False, "in_hazard": False}, {"success": True}]
        >>> maze_episode_metrics(infos)
        {'success': [1.0], 'time_to_goal': [3.0], 'hazard_steps': [1.0]}
    """
    reached = next((i + 1 for i, info in enumerate(infos) if info.get("success")), None)
    return {
        "success": [1.0 if reached is not None else 0.0],
        "time_to_goal": [] if reached is None else [float(reached)],
        "hazard_steps": [float(sum(bool(info.get("in_hazard", False)) for info in infos))],
    }


MAZE_METRICS = EpisodeMetrics(
    compute=maze_episode_metrics,
    labels={"time_to_goal": "Steps to goal", "success": "Success rate", "hazard_steps": "Hazard steps/episode"},
    digits={"success": 2, "time_to_goal": 1, "hazard_steps": 1},
    count_label="successes",
    note=(
        "Per episode, pooled over episodes (mean ± std, ddof=0): success (the goal reached within the time limit), "
        "steps to the goal (successful episodes only) and steps with the ball inside the hazard disc"
    ),
    heading="Per episode",
)

#: The pointmaze task's report hooks (:mod:`residual_mppi_gym.eval.task_reports`).
REPORT = TaskReport(trace=Trace("x", "y", "x (m)", "y (m)", _trace), episode_metrics=MAZE_METRICS, figures=maze_figures)
