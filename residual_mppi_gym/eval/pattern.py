"""The paper's pattern, one row per run directory: does Residual-MPPI beat each baseline, seed by seed?

docs/results.md opens with a table of the paper's claims ("Residual-MPPI improves on the prior's
total", "it beats Guided-MPPI", ...) measured on each task. This module computes those cells from
a run directory's episode files alone, so each cell's command reproduces it::

    residual-mppi pattern results/table1/halfcheetah-K10000 results/table1/hopper-K10000

A cell compares two methods on the seeds both ran (a paired difference, as in
:func:`~residual_mppi_gym.eval.tables.paired_differences`) and reads it with a two-standard-error
rule: **yes** when the difference is more than 2 SE above zero, **no** when more than 2 SE below,
**level** otherwise (the mean's sign is printed either way). A comparison whose baseline is not in
the run directory reads "— (not run)".

Example:
    >>> eps = {"prior": [{"seed": s, "result": {"total": 10.0 + s, "addon": -2.0, "metric": 0.3}} for s in range(4)],
    ...        "residual": [{"seed": s, "result": {"total": 12.0 + s + 0.1 * s, "addon": -1.0, "metric": 0.1}}
    ...                     for s in range(4)]}
    >>> cell = compare(eps, PatternComparison("Residual > prior", "residual", "prior"))
    >>> cell.verdict, cell.n, cell.higher, round(cell.mean, 2)
    ('yes', 4, 4, 2.15)
    >>> cell.text()
    'yes: +2.1 (SE 0.1), higher on 4 of 4'
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from residual_mppi_gym.eval.report import read_run_dir, task_named
from residual_mppi_gym.eval.tables import paired_differences

NOT_RUN = "— (not run)"


@dataclass(frozen=True)
class PatternComparison:
    """One column of the pattern table: ``method`` minus ``baseline`` in ``field``, paired by seed.

    Attributes:
        header: The column's header.
        method: The method compared (a method name of the run directory, e.g. ``"residual"``).
        baseline: The method it is compared against.
        field: The episode result compared: ``"total"`` or ``"addon"``.
    """

    header: str
    method: str
    baseline: str
    field: str = "total"


#: The columns of docs/results.md's pattern table, in its order.
COMPARISONS: tuple[PatternComparison, ...] = (
    PatternComparison("Residual total > prior's", "residual", "prior"),
    PatternComparison("add-on improves (Residual vs prior)", "residual", "prior", "addon"),
    PatternComparison("Residual > Full", "residual", "full"),
    PatternComparison("Residual > Guided", "residual", "guided"),
    PatternComparison("Residual > Valued", "residual", "valued"),
    PatternComparison("Residual > Greedy", "residual", "greedy"),
    PatternComparison("few-shot > Greedy", "residual-fewshot", "greedy"),
    PatternComparison("Residual > Residual-SAC (200K)", "residual", "residual-sac"),
    PatternComparison("Residual > Fulltask-SAC (200K)", "residual", "fulltask-sac"),
    PatternComparison("Residual > Residual-SAC (long)", "residual", "residual-sac-long"),
)


def verdict(mean: float, se: float) -> str:
    """``"yes"`` (mean > 2·SE), ``"no"`` (mean < −2·SE) or ``"level"``; ``"level"`` too when SE is unknown (n < 2)."""
    if not math.isfinite(se):
        return "level"
    if mean > 2.0 * se:
        return "yes"
    if mean < -2.0 * se:
        return "no"
    return "level"


@dataclass(frozen=True)
class Cell:
    """One cell: a paired difference and its reading.

    Attributes:
        n: Seeds both methods ran.
        mean: Mean of ``method − baseline`` over those seeds.
        se: Its standard error, ``std(ddof=1)/√n`` (``nan`` for one seed).
        higher: Seeds on which ``method`` is higher.
        verdict: :func:`verdict` of ``mean`` and ``se``.
        metric: The task metric's mean over the same seeds, ``(baseline, method)``; ``None`` if absent.
    """

    n: int
    mean: float
    se: float
    higher: int
    verdict: str
    metric: tuple[float, float] | None = None

    def text(self, metric_name: str | None = None) -> str:
        """The cell as docs/results.md writes it, e.g. ``"yes: +391.0 (SE 28.5), higher on 15 of 15"``."""
        head = f"{self.verdict}: "
        if metric_name and self.metric is not None:
            head += f"{metric_name} {self.metric[0]:.3f} → {self.metric[1]:.3f}, add-on "
        se = f"SE {self.se:.1f}" if math.isfinite(self.se) else "no SE: one seed"
        return f"{head}{self.mean:+.1f} ({se}), higher on {self.higher} of {self.n}"


def compare(episodes: Mapping[str, Sequence[Mapping[str, Any]]], comparison: PatternComparison) -> Cell | None:
    """The cell of ``comparison`` from a run directory's episodes (:func:`~residual_mppi_gym.eval.report.load_episodes`).

    Returns:
        ``None`` when either method has no episode, or they share no seed.
    """
    method, baseline = comparison.method, comparison.baseline
    if method not in episodes or baseline not in episodes:
        return None
    pair = {baseline: episodes[baseline], method: episodes[method]}
    paired = paired_differences(pair, baseline=baseline, field=comparison.field).get(method)
    if paired is None:
        return None
    base = {r["seed"]: r["result"] for r in episodes[baseline]}
    shared = [(base[r["seed"]], r["result"]) for r in episodes[method] if r["seed"] in base]
    higher = sum(float(m[comparison.field]) > float(b[comparison.field]) for b, m in shared)
    metric = None
    if comparison.field == "addon" and all("metric" in b and "metric" in m for b, m in shared):
        metric = (
            sum(float(b["metric"]) for b, _ in shared) / len(shared),
            sum(float(m["metric"]) for _, m in shared) / len(shared),
        )
    return Cell(
        n=int(paired["n"]),
        mean=paired["mean"],
        se=paired["se"],
        higher=higher,
        verdict=verdict(paired["mean"], paired["se"]),
        metric=metric,
    )


def pattern_row(out: str | Path, comparisons: Sequence[PatternComparison] = COMPARISONS) -> dict[str, Any]:
    """The pattern row of run directory ``out``: its task, K, T, and one cell per comparison.

    Returns:
        ``{"out", "task", "samples", "horizon", "metric_name", "seeds": {method: n}, "cells": {header: Cell | None}}``.

    Raises:
        FileNotFoundError: ``out`` has no ``run.json`` (it is not a run directory).
    """
    identity, episodes = read_run_dir(out)
    task = task_named(identity.get("task"))
    metric_name = task.metric[0] if task is not None and task.metric is not None else None
    return {
        "out": str(out),
        "task": identity.get("task"),
        "samples": identity.get("samples"),
        "horizon": identity.get("horizon"),
        "metric_name": metric_name,
        "seeds": {method: len(records) for method, records in episodes.items()},
        "cells": {c.header: compare(episodes, c) for c in comparisons},
    }


def _escape(text: str) -> str:
    return text.replace("|", "\\|")


def pattern_markdown(rows: Sequence[Mapping[str, Any]], comparisons: Sequence[PatternComparison] = COMPARISONS) -> str:
    """A Markdown table of :func:`pattern_row` results, one line per run directory."""
    lines = [
        "| run (task, K, T) | " + " | ".join(_escape(c.header) for c in comparisons) + " |",
        "|---" * (len(comparisons) + 1) + "|",
    ]
    for row in rows:
        head = f"`{row['out']}` ({row['task']}, K = {row['samples']}, T = {row['horizon']})"
        cells = []
        for c in comparisons:
            cell = row["cells"][c.header]
            metric_name = row["metric_name"] if c.field == "addon" else None
            cells.append(NOT_RUN if cell is None else _escape(cell.text(metric_name)))
        lines.append(f"| {_escape(head)} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    """``residual-mppi pattern DIR [DIR ...]``: print the pattern table of the run directories."""
    parser = argparse.ArgumentParser(
        prog="residual-mppi pattern",
        description="The paper's pattern (Residual-MPPI against each baseline, paired by seed, 2-SE rule) of run "
        "directories made by `residual-mppi evaluate`, as a Markdown table.",
    )
    parser.add_argument("runs", nargs="+", help="run directories")
    args = parser.parse_args(argv)
    print(pattern_markdown([pattern_row(out) for out in args.runs]))
    return 0


if __name__ == "__main__":
    from residual_mppi_gym.utils.cli_args import run_module

    run_module(main, "python -m residual_mppi_gym.eval.pattern")
