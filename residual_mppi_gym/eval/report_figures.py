"""The generic figures of a run's report.

``trace.png`` (the paper's visualisation figure for a task, first common seed, one line per method) and
``rewards.png`` (mean ± std bars); a task's own figures are its report hooks'.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from residual_mppi_gym.eval.methods import label
from residual_mppi_gym.eval.tables import COLUMNS
from residual_mppi_gym.utils.figures import pyplot, write_figure


def plot_trace(
    episodes: Mapping[str, Sequence[Mapping[str, Any]]],
    trace: Any,
    path: str | Path,
    title: str = "",
    first_steps: int | None = 100,
) -> Path | None:
    """The task's visualisation figure: ``trace.x`` vs ``trace.y`` of one seed, one line per method.

    The seed is the first one every method ran (else each method's first). Returns ``None``
    when no episode has a trace.

    Args:
        episodes: From :func:`~residual_mppi_gym.eval.report.load_episodes`.
        trace: The task's :class:`~residual_mppi_gym.eval.hooks.Trace`.
        path: Output file (PNG).
        title: Figure title.
        first_steps: Against ``"step"``, plot only the first steps (1000 steps of a joint
            angle are a blur); ``None``: all. Trajectories (``x`` vs ``z``) are always whole.
    """
    common = set.intersection(*(set(r["seed"] for r in recs) for recs in episodes.values())) if episodes else set()
    lines = {}
    for method, records in episodes.items():
        record = next((r for r in records if r["seed"] == min(common)), records[0]) if common else records[0]
        values = record.get("trace") or {}
        if trace.y not in values:
            continue
        y = values[trace.y]
        x = values.get(trace.x, list(range(1, len(y) + 1)) if trace.x == "step" else None)
        if x is not None:
            cut = first_steps if trace.x == "step" and first_steps is not None else len(y)
            lines[method] = (x[:cut], y[:cut], record["seed"])
    if not lines:
        return None
    plt = pyplot()
    seeds = {seed for _, _, seed in lines.values()}
    longest = max(len(y) for _, y, _ in lines.values())
    window = f", first {longest} steps" if trace.x == "step" and first_steps is not None and longest == first_steps else ""
    heading = title + (f", seed {seeds.pop()}" if len(seeds) == 1 else "") + window
    reference = lines.get("prior")
    if trace.x == "step" and reference is not None and len(lines) > 2:
        # A signal against time: one small panel per method over the prior in grey (8 lines in one are a blur).
        others = [m for m in lines if m != "prior"]
        fig, axes = plt.subplots(len(others), 1, figsize=(8.0, 1.35 * len(others) + 0.8), dpi=120, sharex=True, sharey=True)
        for ax, method in zip(np.atleast_1d(axes), others):
            ax.plot(reference[0], reference[1], color="0.6", linewidth=1.0, label=label("prior"))
            ax.plot(lines[method][0], lines[method][1], color="C3", linewidth=1.2, label=label(method))
            ax.legend(fontsize=7, loc="upper right", ncol=2, frameon=False)
            ax.grid(alpha=0.3)
        np.atleast_1d(axes)[-1].set_xlabel(trace.xlabel)
        fig.supylabel(trace.ylabel, fontsize=9)
        fig.suptitle(heading, fontsize=10)
    else:
        fig, ax = plt.subplots(figsize=(8.0, 3.8), dpi=120)
        for method, (x, y, seed) in lines.items():
            ax.plot(x, y, label=f"{label(method)} (seed {seed})" if not common else label(method), linewidth=1.2)
        ax.set_xlabel(trace.xlabel)
        ax.set_ylabel(trace.ylabel)
        ax.set_title(heading)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0), frameon=False)
    return write_figure(fig, path)


def plot_rewards(summary: Mapping[str, Mapping[str, Any]], path: str | Path, title: str = "") -> Path:
    """Grouped bars of mean ± std total, basic and add-on reward per method."""
    plt = pyplot()
    fields = ("total", "basic", "addon")
    methods = list(summary)
    width = 0.8 / len(fields)
    fig, ax = plt.subplots(figsize=(max(5.0, 1.1 * len(methods) + 2), 3.8), dpi=120)
    for i, name in enumerate(fields):
        means = [summary[m][name]["mean"] for m in methods]
        stds = [summary[m][name]["std"] for m in methods]
        x = np.arange(len(methods)) + (i - (len(fields) - 1) / 2) * width
        ax.bar(x, means, width, yerr=stds, capsize=3, label=COLUMNS[name][0])
    ax.set_xticks(np.arange(len(methods)), [summary[m].get("label", label(m)) for m in methods], rotation=20, ha="right")
    ax.axhline(0.0, color="black", linewidth=0.6)
    ax.set_ylabel("episode reward (mean ± std)")
    ax.set_title(title)
    ax.grid(axis="y", alpha=0.3)
    ax.legend(fontsize=8)
    return write_figure(fig, path)
