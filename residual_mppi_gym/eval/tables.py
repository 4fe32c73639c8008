"""The tables of a run's report, in Markdown.

Table 1's shape, the paper's numbers beside, paired differences, a task's episode metrics (Table 2's shape for
the racetrack), the episodes the env ended early, and those that turned over (a trace's ``up_z``).

:func:`~residual_mppi_gym.eval.report.results_markdown` puts them together; standard deviations are over
episodes, with ``ddof=0`` (``numpy.std``).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from residual_mppi_gym.eval.methods import METHODS, label

STAT_FIELDS: tuple[str, ...] = ("total", "basic", "metric", "addon", "planning_ms")


#: Column key -> (header, digits); ``metric``'s header is the task's metric name.
COLUMNS: dict[str, tuple[str, int]] = {
    "total": ("Total", 1),
    "basic": ("Basic", 1),
    "metric": ("metric", 3),
    "addon": ("Add-on", 1),
    "planning_ms": ("ms/step", 1),
}


TABLE1_COLUMNS: tuple[str, ...] = ("total", "basic", "metric", "addon", "planning_ms")


def paired_differences(
    episodes: Mapping[str, Sequence[Mapping[str, Any]]], baseline: str = "prior", field: str = "total"
) -> dict[str, dict[str, float]]:
    """Per method: ``field`` minus the baseline's on the seeds both ran, ``{"n", "mean", "se"}``.

    Episode noise that both methods share (a seed's hard start) cancels in a paired difference,
    so its standard error (``std(ddof=1)/√n``) is what says whether two rows differ.

    Example:
        >>> eps = {"prior": [{"seed": 0, "result": {"total": 1.0}}, {"seed": 1, "result": {"total": 3.0}}],
        ...        "residual": [{"seed": 0, "result": {"total": 2.0}}, {"seed": 1, "result": {"total": 6.0}},
        ...                     {"seed": 2, "result": {"total": 9.0}}]}
        >>> paired_differences(eps)["residual"]
        {'n': 2, 'mean': 2.0, 'se': 1.0}
    """
    if baseline not in episodes:
        return {}
    base = {r["seed"]: float(r["result"][field]) for r in episodes[baseline]}
    out: dict[str, dict[str, float]] = {}
    for method, records in episodes.items():
        if method == baseline:
            continue
        diffs = np.array([float(r["result"][field]) - base[r["seed"]] for r in records if r["seed"] in base])
        if len(diffs) == 0:
            continue
        se = float(np.std(diffs, ddof=1) / math.sqrt(len(diffs))) if len(diffs) > 1 else math.nan
        out[method] = {"n": len(diffs), "mean": float(np.mean(diffs)), "se": se}
    return out


def paired_table(paired: Mapping[str, Mapping[str, float]], baseline: str = "prior") -> str:
    """Markdown rows of :func:`paired_differences` (empty string when there are none)."""
    if not paired:
        return ""
    lines = [f"| Policy | n | Total − {_escape(label(baseline))} | SE |", "|---|---|---|---|"]
    for method, row in paired.items():
        lines.append(f"| {_escape(label(method))} | {row['n']} | {row['mean']:+.1f} | {row['se']:.1f} |")
    return "\n".join(lines)


def _pooled(values: Sequence[float]) -> dict[str, Any]:
    if not values:
        return {"mean": math.nan, "std": math.nan, "n": 0}
    return {"mean": float(np.mean(values)), "std": float(np.std(values)), "n": len(values)}


def episode_metrics_table(
    summary: Mapping[str, Mapping[str, Any]],
    metrics: Any,
    paper: Mapping[str, Mapping[str, tuple[float, float]]] | None = None,
) -> str:
    """The task's episode metrics per method (mean ± std, pooled), with the paper's beside when it has them.

    Args:
        summary: From :func:`~residual_mppi_gym.eval.report.summarize`.
        metrics: The task's :class:`~residual_mppi_gym.eval.hooks.EpisodeMetrics`.
        paper: The task's paper rows (:attr:`~residual_mppi_gym.eval.hooks.TaskReport.paper`),
            ``{method name: {key: (mean, std)}}``; the keys of ``metrics`` it has are shown
            beside (``nan``: the paper reports a failure, "—").

    Returns:
        A Markdown table, or ``""`` when no method has episode metrics.
    """
    rows = {m: row for m, row in summary.items() if row.get("episode_metrics")}
    if not rows:
        return ""
    keys, paper = list(metrics.labels), paper or {}
    paper_keys = [k for k in keys if any(k in numbers for numbers in paper.values())]
    first = keys[0]
    headers = ["Policy", "episodes", metrics.count_label, *(metrics.labels[k] for k in keys)]
    headers += [f"paper: {metrics.labels[k]}" for k in paper_keys]
    lines = ["| " + " | ".join(_escape(h) for h in headers) + " |", "|" + "---|" * len(headers)]
    for method, row in rows.items():
        stats = row["episode_metrics"]
        cells = [row.get("label", label(method)), str(row["n"]), str(stats.get(first, {}).get("n", 0))]
        cells += [_cell(stats.get(k, {"mean": None, "std": None}), metrics.digits.get(k, 2)) for k in keys]
        for k in paper_keys:
            mean, std = paper.get(method, {}).get(k, (None, None))
            given = method in paper and k in paper[method]
            cells.append(_cell({"mean": mean, "std": std}, metrics.digits.get(k, 2)) if given else "")
        lines.append("| " + " | ".join(_escape(c) for c in cells) + " |")
    return "\n".join(lines)


def _escape(text: str) -> str:
    return text.replace("|", "\\|")


def _cell(stat: Mapping[str, float | None], digits: int, with_std: bool = True) -> str:
    mean, std = stat["mean"], stat["std"]
    if mean is None or not math.isfinite(mean):
        return "—"
    return f"{mean:.{digits}f} ± {std:.{digits}f}" if with_std else f"{mean:.{digits}f}"


def markdown_table(
    summary: Mapping[str, Mapping[str, Any]],
    metric_name: str = "metric",
    columns: Sequence[str] = TABLE1_COLUMNS,
    labels: Mapping[str, str] | None = None,
    n: bool = True,
    digits: Mapping[str, int] | None = None,
) -> str:
    """A Markdown table, one row per method: mean ± std of ``columns`` (planning time: mean only).

    Args:
        summary: From :func:`~residual_mppi_gym.eval.report.summarize`.
        metric_name: Header of the ``metric`` column (the task's metric).
        columns: Keys of :data:`COLUMNS`, in order.
        labels: Row labels instead of the paper's method names.
        n: Add a column with the number of episodes.
        digits: Decimals per column instead of :data:`COLUMNS`' own.
    """
    places = {c: COLUMNS[c][1] for c in COLUMNS} | dict(digits or {})
    headers = ["Policy", *(["n"] if n else []), *(metric_name if c == "metric" else COLUMNS[c][0] for c in columns)]
    lines = ["| " + " | ".join(_escape(h) for h in headers) + " |", "|" + "---|" * len(headers)]
    for method, row in summary.items():
        cells = [(labels or {}).get(method, row.get("label", label(method)))]
        if n:
            cells.append(str(row["n"]))
        cells += [_cell(row[c], places[c], with_std=c != "planning_ms") for c in columns]
        lines.append("| " + " | ".join(_escape(c) for c in cells) + " |")
    return "\n".join(lines)


def paper_table(paper: Mapping[str, Mapping[str, tuple[float, float]]], methods: Sequence[str], metric_name: str) -> str:
    """The paper's Table 1 rows of the given methods (those it reports), same columns but time."""
    rows = {}
    for method in methods:
        key = METHODS[method].paper_key if method in METHODS else None
        if key is not None and key in paper and set(TABLE1_COLUMNS[:4]) <= set(paper[key]):  # not Table 2's lap rows
            numbers = paper[key]
            rows[method] = {"label": label(method), **{k: {"mean": v[0], "std": v[1]} for k, v in numbers.items()}}
    if not rows:
        return ""
    return markdown_table(rows, metric_name, columns=("total", "basic", "metric", "addon"), n=False, digits={"metric": 2})


def side_by_side_table(
    summary: Mapping[str, Mapping[str, Any]],
    paper: Mapping[str, Mapping[str, tuple[float, float]]],
    paired: Mapping[str, Mapping[str, float]],
    paired_greedy: Mapping[str, Mapping[str, float]],
) -> str:
    """One row per method: the paper's total beside this run's, with the paired differences and ms/step.

    Args:
        summary: :func:`~residual_mppi_gym.eval.report.summarize` of the run's episodes.
        paper: The paper's Table 1 rows for the task (``{paper_key: {"total": (mean, std), ...}}``).
        paired: :func:`paired_differences` against the prior.
        paired_greedy: :func:`paired_differences` against Greedy-MPPI.

    Returns:
        Markdown; a method the paper does not report, or a difference with no common seed, reads ``—``.
    """

    def difference(rows: Mapping[str, Mapping[str, float]], method: str) -> str:
        row = rows.get(method)
        return f"{row['mean']:+.1f} ({row['se']:.1f})" if row and row["n"] else "—"

    lines = [
        "| Policy | paper | here | n | − Prior Policy (SE) | − Greedy-MPPI (SE) | ms/step |",
        "|---|---|---|---|---|---|---|",
    ]
    for method, row in summary.items():
        key = METHODS[method].paper_key if method in METHODS else None
        numbers = paper.get(key, {}) if key is not None else {}
        theirs = f"{numbers['total'][0]:.1f} ± {numbers['total'][1]:.1f}" if "total" in numbers else "—"
        lines.append(
            f"| {_escape(row.get('label', label(method)))} | {theirs} | {_cell(row['total'], 1)} | {row['n']} | "
            f"{difference(paired, method)} | {difference(paired_greedy, method)} | {row['planning_ms']['mean']:.0f} |"
        )
    return "\n".join(lines)


def episode_length(identity: Mapping[str, Any]) -> int | None:
    """The steps a full episode of a run takes: its ``max_steps``, else its env's registered time limit.

    Returns:
        ``None`` when neither is known (an env id gymnasium has not registered, or no time limit).
    """
    if identity.get("max_steps"):
        return int(identity["max_steps"])
    import gymnasium

    try:
        spec = gymnasium.spec(str(identity.get("env_id")))
    except gymnasium.error.Error:
        return None
    return int(spec.max_episode_steps) if spec.max_episode_steps else None


def ended_early(episodes: Mapping[str, Sequence[Mapping[str, Any]]], length: int) -> dict[str, list[list[int]]]:
    """Per method, the episodes that took fewer than ``length`` steps: ``[[seed, steps], ...]`` by seed.

    An episode that stops before the time limit was ended by the env (Hopper's and Ant's fall, a
    finish or a crash where a task ends that way). Every method of ``episodes`` has an entry
    (empty when none of its episodes ended early); records without ``steps`` are left out.
    """
    return {
        method: [
            [int(r["seed"]), int(r["result"]["steps"])]
            for r in records
            if "steps" in r["result"] and int(r["result"]["steps"]) < length
        ]
        for method, records in episodes.items()
    }


def ended_early_table(summary: Mapping[str, Mapping[str, Any]], early: Mapping[str, Sequence[Sequence[int]]]) -> str:
    """Markdown: per method, its episodes, how many ended early and their ``seed (steps)``."""
    lines = ["| Policy | n | ended early | seed (steps) |", "|---|---|---|---|"]
    for method, row in summary.items():
        which = early.get(method, [])
        cells = ", ".join(f"{seed} ({steps})" for seed, steps in which) or "—"
        lines.append(f"| {_escape(row.get('label', label(method)))} | {row['n']} | {len(which)} | {cells} |")
    return "\n".join(lines)


def flipped(episodes: Mapping[str, Sequence[Mapping[str, Any]]]) -> dict[str, dict[str, Any]]:
    """Per method whose episode files record the body's up axis: ``{"recorded", "flips"}``, the flips by seed.

    A flip is an episode whose trace's ``up_z`` (the root body's up-axis z, which the Ant task
    records) falls below 0 at some step: the body on its back. Ant's healthy range does not end an
    episode there, so :func:`ended_early` does not count it. ``flips`` is ``[[seed, step], ...]`` by
    seed, ``step`` the first env step (counted from 1, as an episode's ``steps``) after which the body
    was on its back (the trace holds one entry per step); ``recorded`` counts the method's episodes
    whose trace has ``up_z`` (older files may lack it). Methods without any such episode have no entry.

    Example:
        >>> flipped({"prior": [{"seed": 0, "trace": {"up_z": [1.0, 0.5, -0.2]}}, {"seed": 1, "trace": {"up_z": [1.0]}}],
        ...          "residual": [{"seed": 0, "trace": {"x": [0.0]}}]})
        {'prior': {'recorded': 2, 'flips': [[0, 3]]}}
    """
    rows: dict[str, dict[str, Any]] = {}
    for method, records in episodes.items():
        traced = [r for r in records if "up_z" in (r.get("trace") or {})]
        if not traced:
            continue
        flips = []
        for r in sorted(traced, key=lambda r: int(r["seed"])):
            below = np.flatnonzero(np.asarray(r["trace"]["up_z"], dtype=float) < 0.0)
            if below.size:
                flips.append([int(r["seed"]), int(below[0]) + 1])
        rows[method] = {"recorded": len(traced), "flips": flips}
    return rows


def flipped_table(summary: Mapping[str, Mapping[str, Any]], rows: Mapping[str, Mapping[str, Any]]) -> str:
    """Markdown of :func:`flipped`: per method, its episodes with ``up_z`` recorded, how many flipped and where."""
    lines = ["| Policy | n | up axis recorded | flipped | seed (step on its back) |", "|---|---|---|---|---|"]
    for method, row in summary.items():
        name, record = _escape(row.get("label", label(method))), rows.get(method)
        if record is None:
            lines.append(f"| {name} | {row['n']} | 0 | — | not recorded |")
            continue
        cells = ", ".join(f"{seed} ({step})" for seed, step in record["flips"]) or "—"
        lines.append(f"| {name} | {row['n']} | {record['recorded']} | {len(record['flips'])} | {cells} |")
    return "\n".join(lines)


def deadline_rows(episodes: Mapping[str, Sequence[Mapping[str, Any]]]) -> dict[str, dict[str, Any]]:
    """Per method planned under ``deadline_ms``: its plans that overran it and the samples its plans scored.

    Only methods whose episodes recorded a deadline (``deadline_misses`` not ``None``) have a row:
    ``{"episodes", "steps", "misses", "miss_rate", "episode_miss_rate_max", "samples_used_median", "samples_used_min"}``
    (the median of the episodes' medians; the fewest any plan scored, 0 where a step fell back to the prior).
    """
    rows: dict[str, dict[str, Any]] = {}
    for method, records in episodes.items():
        timed = [r["result"] for r in records if r["result"].get("deadline_misses") is not None]
        if not timed:
            continue
        steps = sum(int(r["steps"]) for r in timed)
        misses = sum(int(r["deadline_misses"]) for r in timed)
        rows[method] = {
            "episodes": len(timed),
            "steps": steps,
            "misses": misses,
            "miss_rate": misses / max(steps, 1),
            "episode_miss_rate_max": max(int(r["deadline_misses"]) / max(int(r["steps"]), 1) for r in timed),
            "samples_used_median": float(np.median([float(r["samples_used_median"]) for r in timed])),
            "samples_used_min": min(int(r["samples_used_min"]) for r in timed),
        }
    return rows


def deadline_table(summary: Mapping[str, Mapping[str, Any]], rows: Mapping[str, Mapping[str, Any]]) -> str:
    """Markdown of :func:`deadline_rows`: per method, its miss rate and the samples its plans scored."""
    lines = [
        "| Policy | episodes | planned steps | missed | miss rate | worst episode | samples used (median) | fewest |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for method, row in rows.items():
        name = summary.get(method, {}).get("label", label(method))
        lines.append(
            f"| {_escape(name)} | {row['episodes']} | {row['steps']} | {row['misses']} | {100 * row['miss_rate']:.2f} % | "
            f"{100 * row['episode_miss_rate_max']:.2f} % | {row['samples_used_median']:.4g} | {row['samples_used_min']} |"
        )
    return "\n".join(lines)
