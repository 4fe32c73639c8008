r"""The report of a run directory, rebuilt from its episode files alone: tables and figures.

``write_report(out)`` writes ``results.json`` (per method: ``n``, mean and std of total,
basic, metric, add-on and planning time, and a task's episode metrics pooled over episodes),
``results.md`` (the paper's Table 1 shape, and its numbers beside when the task has them; a
task's episode metrics such as lap time and off-course steps per lap, the paper's Table 2
beside; the episodes the env ended before the time limit, e.g. Hopper's falls; the run time the
episode files record, :mod:`~residual_mppi_gym.eval.run_time`), ``trace.png``
(the paper's visualisation figure for the task, first common seed, one line per method) and
``rewards.png`` (mean ± std bars). Standard deviations are over episodes, with ``ddof=0`` (``numpy.std``).
``results.json`` carries the SHA-256 of its content (``"sha256"``), checked by :func:`read_results`;
the run's ``run.json`` is checked against its own as it is read.

Example:
    >>> summary = summarize({"prior": [{"seed": 0, "result": {"total": 1.0, "basic": 2.0, "metric": 0.5,
    ...     "addon": -1.0, "planning_ms": 0.0}}, {"seed": 1, "result": {"total": 3.0, "basic": 2.0,
    ...     "metric": 0.5, "addon": 1.0, "planning_ms": 0.0}}]})
    >>> summary["prior"]["n"], summary["prior"]["total"]
    (2, {'mean': 2.0, 'std': 1.0})
    >>> print(markdown_table(summary, "|θ|"))
    | Policy | n | Total | Basic | \|θ\| | Add-on | ms/step |
    |---|---|---|---|---|---|---|
    | Prior Policy | 2 | 2.0 ± 1.0 | 2.0 ± 0.0 | 0.500 ± 0.000 | 0.0 ± 1.0 | 0.0 |
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from residual_mppi_gym.eval.hooks import TaskReport
from residual_mppi_gym.eval.methods import METHODS, label
from residual_mppi_gym.eval.run_time import run_time, run_time_table
from residual_mppi_gym.eval.rundir import read_episode, read_run
from residual_mppi_gym.eval.task_reports import task_report
from residual_mppi_gym.utils.figures import pyplot, save_figure
from residual_mppi_gym.utils.integrity import read_sealed_json
from residual_mppi_gym.utils.io import atomic_write_bytes, atomic_write_json

#: The ``format`` of ``results.json``.
RESULTS_FORMAT = "residual_mppi_gym.eval.results/1"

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


def _order(names: Sequence[str]) -> list[str]:
    known = [m for m in METHODS if m in names]
    return known + sorted(n for n in names if n not in METHODS)


def load_episodes(out: str | Path) -> dict[str, list[dict[str, Any]]]:
    """Every valid episode record under ``out/episodes``, per method (registry order), by seed.

    Unreadable files are left out with a warning (a rerun of the run replaces them).
    """
    root = Path(out) / "episodes"
    found: dict[str, list[dict[str, Any]]] = {}
    if not root.is_dir():
        return found
    for folder in sorted(p for p in root.iterdir() if p.is_dir()):
        records = []
        for path in sorted(folder.glob("*.json")):
            seed = int(path.stem) if path.stem.lstrip("-").isdigit() else None
            record = read_episode(path, folder.name, seed) if seed is not None else None
            if record is None:
                warnings.warn(f"skipping {path}: not a finished episode of {folder.name!r}", stacklevel=2)
                continue
            records.append(record)
        if records:
            found[folder.name] = sorted(records, key=lambda r: r["seed"])
    return {name: found[name] for name in _order(list(found))}


def summarize(episodes: Mapping[str, Sequence[Mapping[str, Any]]]) -> dict[str, dict[str, Any]]:
    """Per method: label, ``n``, seeds and ``{"mean", "std"}`` of each of :data:`STAT_FIELDS`.

    Episodes that carry ``episode_metrics`` (a task's :class:`~residual_mppi_gym.eval.hooks.EpisodeMetrics`,
    e.g. per-lap times) add ``"episode_metrics": {key: {"mean", "std", "n"}}``, each key's
    values pooled over the episodes (``n`` values; mean and std ``nan`` when there are none).
    """
    summary: dict[str, dict[str, Any]] = {}
    for method, records in episodes.items():
        row: dict[str, Any] = {"label": label(method), "n": len(records), "seeds": [r["seed"] for r in records]}
        for name in STAT_FIELDS:
            values = np.array([float(r["result"][name]) for r in records])
            row[name] = {"mean": float(np.mean(values)), "std": float(np.std(values))}
        pooled: dict[str, list[float]] = {}
        for record in records:
            for key, values in (record.get("episode_metrics") or {}).items():
                pooled.setdefault(key, []).extend(float(v) for v in values)
        if pooled:
            row["episode_metrics"] = {key: _pooled(values) for key, values in pooled.items()}
        summary[method] = row
    return summary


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
        summary: From :func:`summarize`.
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
        summary: From :func:`summarize`.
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
        summary: :func:`summarize` of the run's episodes.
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


def task_named(name: str | None) -> Any:
    """The task preset called ``name``, or ``None`` (no name, or no such preset: a run of a user's own task)."""
    from residual_mppi_gym.tasks import get_task

    try:
        return get_task(name) if name else None
    except KeyError:
        return None


def results_markdown(
    summary: Mapping[str, Mapping[str, Any]],
    identity: Mapping[str, Any],
    paired: Mapping[str, Mapping[str, float]] | None = None,
    paired_greedy: Mapping[str, Mapping[str, float]] | None = None,
    times: Mapping[str, Any] | None = None,
    early: Mapping[str, Sequence[Sequence[int]]] | None = None,
) -> str:
    """``results.md``: the run's settings, its table, the paired differences, the paper's numbers, the run time.

    Args:
        summary: :func:`summarize` of the run's episodes.
        identity: The run's identity (``run.json``).
        paired: :func:`paired_differences` against the prior.
        paired_greedy: :func:`paired_differences` against Greedy-MPPI (the strongest baseline in
            the paper's Table 1, so the comparison that says whether the residual term helps).
        times: :func:`~residual_mppi_gym.eval.run_time.run_time` of the run's episodes (its own section).
        early: :func:`ended_early` of the run's episodes: a section of its own when any episode
            ended early (not for a task whose report counts laps: its episodes end with them).
    """
    task = task_named(identity.get("task"))
    hooks = task_report(task.name) if task is not None else TaskReport()
    metric_name = task.metric[0] if task is not None and task.metric is not None else "metric"
    steps = identity.get("max_steps")
    length = f"Episodes of at most {steps} steps" if steps else "Full-length episodes (the env's time limit)"
    if task is not None and hooks.paper:  # the paper's table this task reruns; else a table of its own
        table = "Table 2" if hooks.episode_metrics is not None else "Table 1"
    else:
        table = "Results"
    title = f"# {table}: {identity.get('task')} ({identity.get('env_id')})"
    lines = [title, ""]
    if task is not None and task.description:
        lines += [f"Task: {task.description}.", ""]
    lines += [
        f"Planning: K={identity.get('samples')}, T={identity.get('horizon')}, dynamics: {identity.get('dynamics')} "
        f"(residual-fewshot: fine-tuned online; residual-sim: the true simulator). {length}. "
        f"Mean ± std over episodes (ddof=0); the same seeds for every method.",
        "",
        markdown_table(summary, metric_name),
    ]
    if early and any(early.values()) and hooks.episode_metrics is None:  # Table 2's episodes end with their laps
        full = episode_length(identity)
        lines += [
            "",
            "## Episodes that ended early",
            "",
            f"Episodes the env ended before {f'the {full} steps of a full one' if full else 'their time limit'} "
            "(Hopper and Ant: the robot fell into its unhealthy state): how many per method, and each one's seed "
            "and steps.",
            "",
            ended_early_table(summary, early),
        ]
    if paired:
        lines += [
            "",
            "## Paired differences against the prior",
            "",
            "Total minus the prior's on the same seeds: mean and standard error (std with ddof=1 over √n).",
            "",
            paired_table(paired),
        ]
    if paired_greedy:
        lines += [
            "",
            "## Paired differences against Greedy-MPPI",
            "",
            "Total minus Greedy-MPPI's on the same seeds: mean and standard error (std with ddof=1 over √n).",
            "",
            paired_table(paired_greedy, baseline="greedy"),
        ]
    if task is not None and hooks.episode_metrics is not None:
        table = episode_metrics_table(summary, hooks.episode_metrics, hooks.paper)
        if table:
            lines += ["", f"## {hooks.episode_metrics.heading}", "", hooks.episode_metrics.note + ".", "", table]
    if task is not None and hooks.paper:
        table = paper_table(hooks.paper, list(summary), metric_name)
        if table:
            lines += [
                "",
                f"## The paper's Table 1 ({task.name})",
                "",
                f"The authors' prior and model, K={task.config.samples}, T={task.config.horizon}, 500 episodes.",
                "",
                table,
            ]
    if summary and task is not None and hooks.paper and hooks.episode_metrics is None:  # Table 1's shape (Table 2's is laps)
        lines += [
            "",
            "## Side by side",
            "",
            "The paper's total (its prior and model, 500 episodes) beside this run's (mean ± std over episodes), "
            "with this run's paired differences (mean and SE over the seeds both methods ran). The paper's "
            "Residual-SAC is its 200K-step row and its Residual-SAC (long) its 4M-step row (this run's long row "
            "has the budget its folder's manifest records); its Fulltask-SAC row is trained with 4M steps.",
            "",
            side_by_side_table(summary, hooks.paper, paired or {}, paired_greedy or {}),
        ]
    if times and times["methods"]:
        hosts = ", ".join(f"`{h}`" for h in times["hosts"]) or "not recorded"
        lines += [
            "",
            "## Run time",
            "",
            "The episode files' wall time (`wall_s`: env steps, planning and the prior, per episode, one worker each) "
            f"and the few-shot rounds', summed: core-time on the machine that ran them (hosts: {hosts}), "
            "whatever else shared it.",
            "",
            run_time_table(times),
        ]
    return "\n".join(lines) + "\n"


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
        episodes: From :func:`load_episodes`.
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
    fig.tight_layout()
    try:
        return save_figure(fig, Path(path))
    finally:
        plt.close(fig)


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
    fig.tight_layout()
    try:
        return save_figure(fig, Path(path))
    finally:
        plt.close(fig)


def read_results(path: str | Path) -> dict[str, Any]:
    """The content of a ``results.json`` written by :func:`write_report`, its checksum checked and removed.

    One without a checksum (an older version's, or a damaged checksum key) is refused, except
    inside :func:`~residual_mppi_gym.utils.integrity.allow_unverified` (``residual-mppi upgrade``
    rewrites it sealed).

    Args:
        path: The ``results.json`` file (or the run directory holding it).

    Raises:
        FileNotFoundError: there is no such file.
        CorruptFileError: it is not a JSON object, or does not match its checksum or carries none
            (it was edited or damaged after it was written; ``residual-mppi report DIR`` rebuilds
            it from the episode files).
    """
    path = Path(path)
    if path.is_dir():
        path = path / "results.json"
    return read_sealed_json(path, "results file", f"rebuild it with `residual-mppi report {path.parent}`")


def _finite(obj: Any) -> Any:
    """NaN and infinities as ``None``, so ``results.json`` is strict JSON."""
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_finite(v) for v in obj]
    return obj


def read_run_dir(out: str | Path) -> tuple[dict[str, Any], dict[str, list[dict[str, Any]]]]:
    """A run directory's identity (from ``run.json``) and its episodes (:func:`load_episodes`).

    Raises:
        FileNotFoundError: if ``out`` has no ``run.json`` (it is not a run directory).
        RunDirMismatchError: ``run.json`` is not a run description.
        CorruptFileError: ``run.json`` or an episode file does not match its checksum (naming it).
    """
    out = Path(out)
    run_file = out / "run.json"
    if not run_file.exists():
        raise FileNotFoundError(f"{out} is not a run directory: it has no run.json (made by `residual-mppi evaluate`)")
    return read_run(run_file)["identity"], load_episodes(out)


def write_report(out: str | Path, figures: bool = True) -> dict[str, dict[str, Any]]:
    """Write ``results.json``, ``results.md`` and the figures of run directory ``out``; returns the summary.

    ``results.json`` carries the SHA-256 of its content (read it back with :func:`read_results`).

    Raises:
        FileNotFoundError: if ``out`` has no ``run.json`` (it is not a run directory).
        RunDirMismatchError: ``run.json`` is not a run description.
        CorruptFileError: ``run.json`` or an episode file does not match its checksum (naming it).
    """
    out = Path(out)
    identity, episodes = read_run_dir(out)
    summary = summarize(episodes)
    paired = paired_differences(episodes)
    paired_greedy = {m: row for m, row in paired_differences(episodes, baseline="greedy").items() if m != "prior"}
    times = run_time(episodes, out)
    length = episode_length(identity)
    early = ended_early(episodes, length) if length is not None else None
    record = {
        "format": RESULTS_FORMAT,
        "identity": identity,
        "methods": summary,
        "paired_vs_prior": paired,
        "paired_vs_greedy": paired_greedy,
        "run_time": times,
        "episode_length": length,
        "ended_early": early,
    }
    atomic_write_json(out / "results.json", _finite(record), default=None, sealed=True)
    text = results_markdown(summary, identity, paired, paired_greedy, times, early)
    atomic_write_bytes(out / "results.md", text.encode())
    if figures and summary:
        try:
            pyplot()
        except ImportError:
            warnings.warn("matplotlib is not installed: no figures (pip install 'residual-mppi-gym[eval]')", stacklevel=2)
            return summary
        task = task_named(identity.get("task"))
        hooks = task_report(task.name) if task is not None else TaskReport()
        name = identity.get("task", "")
        if hooks.trace is not None:
            plot_trace(episodes, hooks.trace, out / "trace.png", title=f"{name}: {hooks.trace.ylabel}")
        plot_rewards(summary, out / "rewards.png", title=f"{name}: K={identity.get('samples')}, T={identity.get('horizon')}")
        if hooks.figures is not None:
            hooks.figures(episodes, out)
    return summary
