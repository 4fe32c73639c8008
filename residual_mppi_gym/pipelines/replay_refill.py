"""What a resumed or warm-started prior training run records beside its checkpoints.

:func:`refill_replay_buffer` collects steps into a replay buffer a resume could not restore (each refill in
``buffer_refills.json``, the manifest's ``"buffer_refills"``); ``init_from.json`` records what a warm-started run
began from, for its manifest after a resume.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from residual_mppi_gym.errors import CorruptFileError
from residual_mppi_gym.utils.integrity import read_sealed_json
from residual_mppi_gym.utils.io import atomic_write_json

REFILL_FORMAT = "residual_mppi_gym.buffer_refills/1"


_INIT_FROM_FORMAT = "residual_mppi_gym.init_from/1"


#: What a warm-started run began from (``checkpoints/init_from.json``), for its manifest after a resume.
INIT_FROM_RECORD = "init_from.json"


#: Env steps a resume without its replay buffer collects before updates go on (:func:`train_prior`).
DEFAULT_REFILL_STEPS = 10_000


#: The record of those refills (beside the checkpoints; the manifest's ``"buffer_refills"``).
REFILL_RECORD = "buffer_refills.json"


def refill_replay_buffer(model: Any, steps: int, callback: Any = None) -> None:
    """Collect ``steps`` env steps with ``model``'s own (stochastic) policy into its replay buffer, without updates.

    SB3 resumes an off-policy model with an empty buffer when its replay buffer file is gone:
    with ``num_timesteps`` past ``learning_starts`` it would update from the first step on a
    buffer of a handful of transitions, which undoes a trained actor within a few hundred
    updates (measured on Hopper, see the module docstring). This runs SB3's own ``learn`` with
    ``gradient_steps = 0`` (SB3's documented "no update" case) for ``steps`` steps; they count
    in ``num_timesteps`` (they are env interactions) and the callbacks see them (checkpoints).

    Args:
        model: An SB3 off-policy model, its env set.
        steps: Env steps to collect (``> 0``).
        callback: SB3 callback(s) for that ``learn`` call.
    """
    saved = model.gradient_steps
    model.gradient_steps = 0
    try:
        model.learn(total_timesteps=steps, callback=_with_progress(callback, "refill"), reset_num_timesteps=False)
    finally:
        model.gradient_steps = saved


def _with_progress(callback: Any, desc: str) -> list[Any]:
    """``callback`` (``None``, one or a list) with a :class:`~residual_mppi_gym.priors.progress.TrainingProgress` bar."""
    from residual_mppi_gym.priors.progress import TrainingProgress

    given = [] if callback is None else list(callback) if isinstance(callback, list) else [callback]
    return [*given, TrainingProgress(desc)]


def _append_refill(ckpt_dir: Path, at_steps: int, steps: int) -> None:
    refills = [*_read_refills(ckpt_dir), {"at_steps": at_steps, "steps": steps}]
    atomic_write_json(ckpt_dir / REFILL_RECORD, {"format": REFILL_FORMAT, "refills": refills}, sealed=True)


def _read_refills(ckpt_dir: Path) -> list[dict[str, int]]:
    path = ckpt_dir / REFILL_RECORD
    if not path.exists():
        return []
    stored = read_sealed_json(path, "record of buffer refills", "delete it to resume (the manifest then lists none)")
    if stored.get("format") != REFILL_FORMAT:
        raise CorruptFileError(f"{path}: expected a record of format {REFILL_FORMAT!r}, got {stored.get('format')!r}")
    record = stored.get("refills")
    if not isinstance(record, list) or not all(isinstance(r, dict) and set(r) == {"at_steps", "steps"} for r in record):
        raise CorruptFileError(f"{path}: expected a JSON list of {{'at_steps', 'steps'}} objects, got {record!r:.200}")
    return record


def _init_from_record(init_from: str, ckpt_dir: Path) -> dict[str, Any]:
    """The manifest's ``"init_from"``: the source's name, ``model.zip`` and SHA-256 when the run began."""
    path = ckpt_dir / INIT_FROM_RECORD
    if not path.exists():
        return {"from": init_from, "sha256": None, "note": f"resumed from checkpoints without {INIT_FROM_RECORD}"}
    stored = read_sealed_json(path, "warm-start record", "delete the output folder to train again")
    record = stored.get("record") if stored.get("format") == _INIT_FROM_FORMAT else None
    if not isinstance(record, dict) or record.get("from") != init_from:
        raise CorruptFileError(f"{path} should record a warm start from {init_from!r}, got {record!r}")
    return record
