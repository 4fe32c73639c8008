"""Figures people would rather look at than tables."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path


def plot_open_loop_errors(curves: Mapping[str, Sequence[float]], path: str | Path, title: str = "") -> Path:
    """Open-loop prediction error vs step, one line per model; saved to ``path`` (PNG).

    Args:
        curves: Model name -> error at steps 1..H.
        path: Output file.
        title: Figure title.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5.5, 3.6), dpi=120)
    for name, errors in curves.items():
        ax.plot(range(1, len(errors) + 1), errors, marker="o", label=name)
    ax.set_xlabel("open-loop step")
    ax.set_ylabel("normalised squared error per dimension")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path
