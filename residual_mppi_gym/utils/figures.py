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
