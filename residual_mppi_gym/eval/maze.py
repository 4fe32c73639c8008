"""The maze task's figure: every method's trajectories over the maze, the hazard and the goals.

* ``maze.png`` — the walls as grey cells, the start and goal columns shaded, the hazard disc in
  red, and each method's ball trajectories (every episode of the run) in one colour, one panel
  per method, each episode's goal as a dashed circle of the success radius (0.45 m) and its
  end marked (a dot where it reached the goal, a cross where it ran out of time).

It reads the per-step traces the pointmaze task records (``x``, ``y``, ``goal_x``, ``goal_y``,
``in_hazard``) from a run directory's episodes, and is written atomically.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from residual_mppi_gym.eval.report import _pyplot, _save, label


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
    plt = _pyplot()
    cols = min(3, len(lines))
    rows = -(-len(lines) // cols)
    width = len(maze_map[0]) / len(maze_map)
    fig, axes = plt.subplots(rows, cols, figsize=(3.4 * width * cols, 3.4 * rows + 0.5), dpi=120, squeeze=False)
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
    for ax in list(axes.flat)[len(lines) :]:
        ax.axis("off")
    fig.suptitle("ball trajectories (hazard red, goals dashed green)", fontsize=10)
    fig.tight_layout()
    try:
        return _save(fig, Path(path))
    finally:
        plt.close(fig)


def maze_figures(episodes: Mapping[str, Sequence[Mapping[str, Any]]], out: str | Path) -> list[Path]:
    """The pointmaze task's figures of a run directory (its ``figures`` hook): ``maze.png``."""
    from residual_mppi_gym.tasks.pointmaze import GOAL_DISTANCE, HAZARD, MAZE_MAP

    drawn = plot_maze_trajectories(episodes, Path(out) / "maze.png", MAZE_MAP, HAZARD, GOAL_DISTANCE)
    return [drawn] if drawn is not None else []
