"""The paper's planning ablations (Appendix D.2): one hyperparameter varied, the rest the task's.

``run_ablation`` evaluates each value of one of :data:`AXES` (horizon, samples, temperature,
noise std, ω′) as its own resumable run directory ``<out>/<axis>=<value>`` through the Table 1
harness (:func:`residual_mppi_gym.eval.harness.evaluate`), then writes ``<out>/<axis>.json``
(per value and method: mean ± std of total, basic, metric, add-on; with the SHA-256 of its
content, ``"sha256"``, as :func:`~residual_mppi_gym.utils.integrity.verify` checks) and
``<out>/<axis>.png`` (total, basic and add-on reward against the value, one line per method, the
paper's figure).

    residual-mppi ablate --task halfcheetah --axis horizon --values 1,2,4,8 --methods guided,residual

Example:
    >>> parse_values("samples", "100,1000")
    (100, 1000)
    >>> parse_values("temperature", "1e-5, 5e-5")
    (1e-05, 5e-05)
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from residual_mppi_gym.eval.jobs import EvalSpec
from residual_mppi_gym.utils.io import atomic_write_json

#: Axis name -> (EvalSpec field, type, axis label, log scale).
AXES: dict[str, tuple[str, type, str, bool]] = {
    "horizon": ("horizon", int, "horizon T", False),
    "samples": ("samples", int, "samples K", True),
    "temperature": ("temperature", float, "temperature λ", True),
    "noise": ("noise_std", float, "noise std σ", True),
    "omega": ("prior_weight", float, "ω′", True),
}
FIELDS: tuple[str, ...] = ("total", "basic", "addon")


def parse_values(axis: str, values: str | Sequence[Any]) -> tuple[Any, ...]:
    """The values of ``axis`` from ``"a,b,c"`` or a sequence, converted to the axis' type.

    Raises:
        ValueError: for an unknown axis (listing the valid ones), no values, or a value of the wrong type.
    """
    if axis not in AXES:
        raise ValueError(f"unknown ablation axis {axis!r}; valid axes: {', '.join(AXES)}")
    kind = AXES[axis][1]
    items = [v.strip() for v in values.split(",")] if isinstance(values, str) else list(values)
    items = [v for v in items if v != ""]
    if not items:
        raise ValueError(f"no values given for {axis}")
    try:
        parsed = tuple(kind(float(v)) if kind is int and float(v).is_integer() else kind(v) for v in items)
    except (TypeError, ValueError):
        raise ValueError(f"{axis} values must be {kind.__name__}s, got {items!r}") from None
    return tuple(dict.fromkeys(parsed))


def value_dir(out: Path, axis: str, value: Any) -> Path:
    """The run directory of one value: ``<out>/<axis>=<value>``."""
    return Path(out) / f"{axis}={value:g}"


def run_ablation(
    base: EvalSpec,
    axis: str,
    values: Sequence[Any],
    out: str | Path,
    *,
    methods: Sequence[str] = ("guided", "residual"),
    episodes: int = 3,
    seed0: int = 0,
    workers: int = 0,
    address: str | None = None,
    threads: int = 1,
    progress: bool = True,
) -> dict[str, Any]:
    """Evaluate ``methods`` at each value of ``axis`` (the other settings from ``base``).

    Args:
        base: The run's shared settings (task, ``K``, episode length, ...); the axis' own field
            is replaced value by value.
        axis: One of :data:`AXES`.
        values: The values to try.
        out: The ablation's folder (one run directory per value inside; resumable).
        methods: Planner methods to compare (the paper: Guided- and Residual-MPPI).
        episodes: Episodes per method and value.
        seed0: First reset seed.
        workers: As :func:`~residual_mppi_gym.eval.harness.evaluate`.
        address: As :func:`~residual_mppi_gym.eval.harness.evaluate`.
        threads: As :func:`~residual_mppi_gym.eval.harness.evaluate`.
        progress: Show progress bars.

    Returns:
        ``{"axis", "label", "task", "values", "results": {method: {field: [{"mean", "std"}, ...]}}}``,
        also written to ``<out>/<axis>.json`` (with ``"sha256"``, the checksum of the rest); the
        figure goes to ``<out>/<axis>.png``.
    """
    from residual_mppi_gym.eval.harness import EvalConfig, evaluate

    values = parse_values(axis, values)
    field, _, axis_label, log = AXES[axis]
    out = Path(out)
    results: dict[str, dict[str, list[dict[str, float]]]] = {}
    for value in values:
        spec = dataclasses.replace(base, **{field: value})
        config = EvalConfig(spec, tuple(methods), episodes, seed0)
        where = value_dir(out, axis, value)
        outcome = evaluate(config, where, workers=workers, address=address, threads=threads, progress=progress)
        if outcome.failed:
            raise RuntimeError(f"{axis}={value:g}: {len(outcome.failed)} episode(s) failed; rerun to retry them")
        for method in config.methods:
            row = outcome.summary[method]
            for name in (*FIELDS, "metric"):
                results.setdefault(method, {}).setdefault(name, []).append(dict(row[name]))
    summary = {"axis": axis, "label": axis_label, "task": base.task, "values": list(values), "log": log, "results": results}
    atomic_write_json(out / f"{axis}.json", summary, sealed=True)
    plot_ablation(summary, out / f"{axis}.png")
    return summary


def plot_ablation(summary: dict[str, Any], path: str | Path) -> Path:
    """Total, basic and add-on reward (mean ± std) against the axis' values, one line per method."""
    from residual_mppi_gym.eval.methods import label
    from residual_mppi_gym.utils.figures import pyplot, write_figure

    plt = pyplot()
    fig, axes = plt.subplots(1, len(FIELDS), figsize=(4.0 * len(FIELDS), 3.4), dpi=120)
    names = {"total": "total reward", "basic": "basic reward", "addon": "add-on reward"}
    x = summary["values"]
    for ax, name in zip(axes, FIELDS):
        for method, fields in summary["results"].items():
            means = [s["mean"] for s in fields[name]]
            stds = [s["std"] for s in fields[name]]
            ax.errorbar(x, means, yerr=stds, marker="o", capsize=3, label=label(method))
        if summary.get("log"):
            ax.set_xscale("log")
        ax.set_xlabel(summary["label"])
        ax.set_title(names[name])
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.suptitle(f"{summary['task']}: ablation of {summary['label']}")
    return write_figure(fig, path)
