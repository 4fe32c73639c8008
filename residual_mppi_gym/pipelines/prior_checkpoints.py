"""A prior training run's checkpoints, the record of the files written, and the point a run resumes from.

Beside each checkpoint: the ``VecNormalize`` statistics (``vecnormalize_<steps>_steps.npz``); in
``checkpoints/record.json``: every checkpoint file written, with its SHA-256 (what a resume without
``trusted=True`` may load). :func:`~residual_mppi_gym.pipelines.train_prior.train_prior` writes and reads them;
its module docstring says why the record exists and what it does not defend against.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

from residual_mppi_gym.errors import CorruptFileError, UntrustedFileError
from residual_mppi_gym.utils.integrity import read_sealed_json
from residual_mppi_gym.utils.io import atomic_path, atomic_write_json


def _latest_checkpoint(ckpt_dir: Path) -> tuple[int, Path] | None:
    found = []
    for p in ckpt_dir.glob("model_*_steps.zip"):
        m = re.fullmatch(r"model_(\d+)_steps\.zip", p.name)
        if m:
            found.append((int(m.group(1)), p))
    return max(found) if found else None


VEC_NORMALIZE = "vecnormalize.npz"


#: The list of checkpoint files (and their SHA-256) the trainer wrote, in ``checkpoints/``.
CHECKPOINT_RECORD = "record.json"


_RECORD_FORMAT = "residual_mppi_gym.prior_checkpoints/1"


def _vec_normalize_checkpoint(ckpt_dir: Path, steps: int) -> Path:
    return ckpt_dir / f"vecnormalize_{steps}_steps.npz"


def save_vec_normalize(vec_normalize: Any, path: str | Path) -> None:
    """Write a ``VecNormalize``'s statistics and settings to ``path`` atomically.

    A ``.npz`` path gets arrays (no pickle, :func:`residual_mppi_gym.priors.statistics_files.save_vec_normalize_npz`);
    any other gets SB3's own pickle (``VecNormalize.save``), which needs ``trusted=True`` to load.
    """
    if Path(path).suffix == ".npz":
        from residual_mppi_gym.priors.statistics_files import save_vec_normalize_npz

        save_vec_normalize_npz(vec_normalize, path)
        return
    with atomic_path(path) as tmp:
        vec_normalize.save(str(tmp))


def _read_record(ckpt_dir: Path) -> dict[str, str] | None:
    """``{file name: sha256}`` of the checkpoint files this trainer wrote, ``None`` without a record."""
    path = ckpt_dir / CHECKPOINT_RECORD
    if not path.exists():
        return None
    record = read_sealed_json(path, "checkpoint record", "delete the checkpoints folder to train from scratch")
    try:
        files = record["files"] if record.get("format") == _RECORD_FORMAT else None
    except KeyError as exc:
        raise CorruptFileError(f"{path} is not a readable checkpoint record ({type(exc).__name__}: {exc})") from exc
    if not isinstance(files, dict) or not all(isinstance(v, str) for v in files.values()):
        raise CorruptFileError(f"{path} should be a checkpoint record of format {_RECORD_FORMAT!r} with a 'files' dict")
    return files


def _write_record(ckpt_dir: Path, files: dict[str, str]) -> None:
    note = ("the checkpoint files residual_mppi_gym.pipelines.train_prior wrote here, with their SHA-256: a resume "
            "without --trusted loads only these")  # fmt: skip
    atomic_write_json(
        ckpt_dir / CHECKPOINT_RECORD,
        {"format": _RECORD_FORMAT, "note": note, "files": dict(sorted(files.items()))},
        sealed=True,
    )


def _resume_point(ckpt_dir: Path, normalize: bool, trusted: bool) -> tuple[int, Path] | None:
    """The checkpoint to resume from: the latest one, or without ``trusted`` the latest one the record lists.

    Raises:
        UntrustedFileError: without ``trusted``, checkpoints but no record, none listed, or an
            unlisted statistics pickle or replay buffer beside the chosen one.
        CorruptFileError: a listed file's SHA-256 differs from the record's.
    """
    from residual_mppi_gym.utils.integrity import verify_file

    latest = _latest_checkpoint(ckpt_dir)
    if latest is None or trusted:
        return latest
    hint = (
        "resuming loads SB3 checkpoints and pickled replay buffers, which can execute code; pass trusted=True "
        "(--trusted) to resume from them if you made them"
    )
    record = _read_record(ckpt_dir)
    if record is None:
        raise UntrustedFileError(
            f"{ckpt_dir} holds checkpoints (latest {latest[1].name}) but no {CHECKPOINT_RECORD} of this trainer: {hint}"
        )
    found = []
    for p in ckpt_dir.glob("model_*_steps.zip"):
        m = re.fullmatch(r"model_(\d+)_steps\.zip", p.name)
        if m and p.name in record:
            found.append((int(m.group(1)), p))
    if not found:
        raise UntrustedFileError(f"{ckpt_dir}: none of its checkpoints is listed in {CHECKPOINT_RECORD}: {hint}")
    steps, path = max(found)
    if steps != latest[0]:
        print(
            f"{latest[1].name} is not in {CHECKPOINT_RECORD} (its save was interrupted?): resuming from {path.name}", flush=True
        )
    files = [path, ckpt_dir / f"replay_buffer_{steps}_steps.pkl"]
    if normalize:
        files.append(_vec_normalize_checkpoint(ckpt_dir, steps))
    for file in files:
        if not file.exists():
            continue
        if file.name not in record:
            raise UntrustedFileError(f"{file} is not listed in {ckpt_dir / CHECKPOINT_RECORD}: {hint}")
        verify_file(file, record[file.name], "prior checkpoint file")
    return steps, path
