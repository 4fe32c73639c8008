"""What a run directory cost: the wall time its episode files and few-shot rounds record.

Every episode file carries ``wall_s`` (the worker's wall time for the whole episode: env steps,
planning, the prior's forward) and ``host``; every few-shot round's ``done.json`` carries its own
``wall_s`` (its planner episode and the fine-tuning). Summing them gives a table's cost in
core-seconds on the machine that ran it, whatever the order or number of sessions it took;
``residual-mppi report`` prints it under "Run time".
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from residual_mppi_gym.errors import CorruptFileError
from residual_mppi_gym.eval.methods import label

__all__ = ["fewshot_wall_s", "run_time", "run_time_table"]


def fewshot_wall_s(out: str | Path) -> dict[str, Any] | None:
    """The few-shot preparation's rounds in run directory ``out``: ``{"rounds", "wall_s"}``, or ``None``.

    Reads ``out/fewshot/round_*/done.json`` with :func:`~residual_mppi_gym.eval.fewshot.read_round_record` (checksum checked).
    An unfinished round (no ``done.json``) is not counted, nor is one whose record cannot be read (with a
    warning; the next ``evaluate`` of the directory reports it). ``None`` when no round finished.
    """
    from residual_mppi_gym.eval.fewshot import read_round_record  # the harness's reader (loads eval.jobs)

    rounds, total = 0, 0.0
    for done in sorted((Path(out) / "fewshot").glob("round_*/done.json")):
        try:
            seconds = float(read_round_record(done)["wall_s"])
        except (CorruptFileError, OSError, KeyError, TypeError, ValueError) as exc:
            warnings.warn(f"skipping {done}: not a finished few-shot round with a wall_s ({exc})", stacklevel=2)
            continue
        rounds, total = rounds + 1, total + seconds
    return {"rounds": rounds, "wall_s": total} if rounds else None


def run_time(episodes: Mapping[str, Sequence[Mapping[str, Any]]], out: str | Path | None = None) -> dict[str, Any]:
    """Per method the episodes' summed wall time, and the run's total.

    Args:
        episodes: Per method, its episode records (:func:`~residual_mppi_gym.eval.report.load_episodes`).
        out: The run directory, to add its few-shot preparation's rounds (:func:`fewshot_wall_s`).

    Returns:
        ``{"methods": {method: {"n", "timed", "wall_s", "per_episode_s"}}, "fewshot_preparation":
        {"rounds", "wall_s"} | None, "wall_s", "hosts"}``: ``timed`` counts the episodes that record a
        ``wall_s`` (files from before it was recorded do not), ``per_episode_s`` is ``wall_s / timed``
        (``None`` when none is timed); the top ``wall_s`` adds every method's and the preparation's;
        ``hosts`` the sorted host names the records give.
    """
    methods: dict[str, dict[str, Any]] = {}
    hosts: set[str] = set()
    for method, records in episodes.items():
        seconds = [float(r["wall_s"]) for r in records if isinstance(r.get("wall_s"), (int, float))]
        hosts.update(str(r["host"]) for r in records if r.get("host"))
        total = float(sum(seconds))
        methods[method] = {
            "n": len(records),
            "timed": len(seconds),
            "wall_s": total,
            "per_episode_s": total / len(seconds) if seconds else None,
        }
    preparation = fewshot_wall_s(out) if out is not None else None
    grand = sum(row["wall_s"] for row in methods.values()) + (preparation["wall_s"] if preparation else 0.0)
    return {"methods": methods, "fewshot_preparation": preparation, "wall_s": grand, "hosts": sorted(hosts)}


def run_time_table(times: Mapping[str, Any]) -> str:
    """:func:`run_time` as a markdown table in minutes (one row per method, the preparation, the total)."""
    lines = ["| Policy | episodes (timed) | wall time, min | per episode, min |", "|---|---|---|---|"]
    for method, row in times["methods"].items():
        per = f"{row['per_episode_s'] / 60:.1f}" if row["per_episode_s"] is not None else "—"
        lines.append(f"| {label(method)} | {row['n']} ({row['timed']}) | {row['wall_s'] / 60:.1f} | {per} |")
    preparation = times.get("fewshot_preparation")
    if preparation:
        lines.append(f"| few-shot preparation | {preparation['rounds']} rounds | {preparation['wall_s'] / 60:.1f} | — |")
    lines.append(f"| **all** | | **{times['wall_s'] / 60:.1f}** ({times['wall_s'] / 3600:.2f} h) | |")
    return "\n".join(lines)
