r"""The report of a run directory, rebuilt from its episode files alone: tables and figures.

``write_report(out)`` writes ``results.json`` (per method: ``n``, mean and std of total,
basic, metric, add-on and planning time, and a task's episode metrics pooled over episodes),
``results.md`` (the paper's Table 1 shape, and its numbers beside when the task has them; a
task's episode metrics such as lap time and off-course steps per lap, the paper's Table 2
beside; the episodes the env ended before the time limit, e.g. Hopper's falls, and those that turned
over without ending (Ant on its back, from the trace's ``up_z``); the run time the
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
from residual_mppi_gym.eval.report_figures import plot_rewards, plot_trace
from residual_mppi_gym.eval.run_time import run_time, run_time_table
from residual_mppi_gym.eval.rundir import read_episode, read_run
from residual_mppi_gym.eval.tables import (
    STAT_FIELDS,
    _pooled,
    deadline_rows,
    deadline_table,
    ended_early,
    ended_early_table,
    episode_length,
    episode_metrics_table,
    flipped,
    flipped_table,
    markdown_table,
    paired_differences,
    paired_table,
    paper_table,
    side_by_side_table,
)
from residual_mppi_gym.eval.task_reports import task_report
from residual_mppi_gym.utils.figures import pyplot
from residual_mppi_gym.utils.integrity import read_sealed_json
from residual_mppi_gym.utils.io import atomic_write_bytes, atomic_write_json

#: The ``format`` of ``results.json``.
RESULTS_FORMAT = "residual_mppi_gym.eval.results/1"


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
    deadline: Mapping[str, Mapping[str, Any]] | None = None,
    flips: Mapping[str, Mapping[str, Any]] | None = None,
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
        deadline: :func:`~residual_mppi_gym.eval.tables.deadline_rows` of the run's episodes: a section of its
            own when a method planned under ``deadline_ms``.
        flips: :func:`~residual_mppi_gym.eval.tables.flipped` of the run's episodes: a section of its own
            when any episode file records the body's up axis (Ant's).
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
        f"Planning: K={identity.get('samples')}, T={identity.get('horizon')}, "
        f"{(identity.get('planner') or {}).get('precision', 'fp32')}, dynamics: {identity.get('dynamics')} "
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
    if flips:
        lines += [
            "",
            "## Episodes that flipped",
            "",
            "Episodes whose body turned onto its back (the trace's `up_z`, the root's up-axis z, below 0 at some step), "
            "which the env does not end (Ant's healthy range is its torso's height): how many per method, among the "
            "episodes whose files record the up axis, and each one's seed and the first step after which it lay on its back.",
            "",
            flipped_table(summary, flips),
        ]
    if deadline:
        lines += [
            "",
            "## Deadline",
            "",
            "Methods that planned under `deadline_ms`: the plans that overran it (p99 aims at the deadline plus one "
            "block), and how many of the K samples the plans scored (0: a step executed the prior's plan).",
            "",
            deadline_table(summary, deadline),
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
    deadline = deadline_rows(episodes)
    flips = flipped(episodes)
    record = {
        "format": RESULTS_FORMAT,
        "identity": identity,
        "methods": summary,
        "paired_vs_prior": paired,
        "paired_vs_greedy": paired_greedy,
        "run_time": times,
        "episode_length": length,
        "ended_early": early,
        **({"deadline": deadline} if deadline else {}),
        **({"flipped": flips} if flips else {}),
    }
    atomic_write_json(out / "results.json", _finite(record), default=None, sealed=True)
    text = results_markdown(summary, identity, paired, paired_greedy, times, early, deadline, flips)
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
