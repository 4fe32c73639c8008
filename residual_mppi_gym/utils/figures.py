"""Matplotlib without a display, and figures written atomically: what every figure of the package shares."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from residual_mppi_gym.utils.io import atomic_path


def pyplot() -> Any:
    """``matplotlib.pyplot`` on the ``Agg`` backend (no display needed).

    Raises:
        ImportError: matplotlib is not installed (``pip install 'residual-mppi-gym[plot]'``).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_figure(fig: Any, path: Path) -> Path:
    """Write ``fig`` to ``path`` atomically, in the format of its suffix; returns ``path``."""
    with atomic_path(path, suffix=path.suffix) as tmp:
        fig.savefig(tmp, format=path.suffix.lstrip("."))
    return path


def panel_grid(count: int, panel: tuple[float, float], *, columns: int = 3) -> tuple[Any, Any]:
    """A figure of ``count`` panels, ``columns`` to a row at most, the panels it does not need switched off.

    Args:
        count: Panels wanted (at least 1).
        panel: ``(width, height)`` of one panel in inches; the figure is half an inch taller, for its title.
        columns: The most panels in a row.

    Returns:
        The figure and its axes, ``(rows, cols)`` (the first ``count`` in row order are the panels).
    """
    cols = min(columns, count)
    rows = -(-count // cols)
    fig, axes = pyplot().subplots(rows, cols, figsize=(panel[0] * cols, panel[1] * rows + 0.5), dpi=120, squeeze=False)
    for ax in list(axes.flat)[count:]:
        ax.axis("off")
    return fig, axes


def write_figure(fig: Any, path: str | Path) -> Path:
    """Lay ``fig`` out (``tight_layout``), write it to ``path`` atomically (:func:`save_figure`) and close it.

    Returns:
        ``path``.
    """
    try:
        fig.tight_layout()
        return save_figure(fig, Path(path))
    finally:
        pyplot().close(fig)
