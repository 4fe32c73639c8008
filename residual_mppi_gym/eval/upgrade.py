"""``residual-mppi upgrade PATH...``: rewrite files of versions before checksums, sealed, on the user's word.

Every file the package writes carries the SHA-256 of its content, and a file without one is
refused (:func:`~residual_mppi_gym.utils.integrity.verify`): an old file and a file whose
checksum entry was damaged look the same, so the data can never switch verification off. This
command is the explicit opt-in for files *you* made before checksums: it reads each one without
verification, as the loaders would have, and writes it back sealed. Files that already carry a
checksum are verified and left as they are (a mismatch is reported, never "repaired").

Handled: JSON objects the package writes (``run.json``, episode files, ``results.json``,
manifests, training and settings records; a checkpoint folder's old list-shaped
``buffer_refills.json``), payload files written by ``torch.save`` (model files), and
:class:`~residual_mppi_gym.dynamics.TransitionDataset` ``.npz`` files. A folder is walked.

Example:
    >>> import json, pathlib, tempfile
    >>> folder = pathlib.Path(tempfile.mkdtemp())
    >>> _ = (folder / "run.json").write_text(json.dumps({"format": "demo/1", "identity": {}}))
    >>> upgrade_file(folder / "run.json")
    'sealed'
    >>> upgrade_file(folder / "run.json")
    'verified'
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterable, Iterator
from pathlib import Path

from residual_mppi_gym.errors import CorruptFileError
from residual_mppi_gym.utils.integrity import CHECKSUM_KEY, allow_unverified, verify
from residual_mppi_gym.utils.io import atomic_write_json

#: What :func:`upgrade_file` did with a file.
SEALED, VERIFIED, SKIPPED = "sealed", "verified", "skipped"
_SUFFIXES = (".json", ".pt", ".npz")


def _json(path: Path) -> str:
    try:
        payload = json.loads(path.read_text())
    except (ValueError, UnicodeDecodeError):
        return SKIPPED  # not JSON: not a file of ours
    if isinstance(payload, list) and path.name == "buffer_refills.json":  # the one list-shaped record, before checksums
        from residual_mppi_gym.pipelines.replay_refill import REFILL_FORMAT

        payload = {"format": REFILL_FORMAT, "refills": payload}
    if not isinstance(payload, dict):
        return SKIPPED
    if CHECKSUM_KEY in payload:
        verify(payload, path, "JSON")
        return VERIFIED
    atomic_write_json(path, payload, sealed=True)
    return SEALED


def _torch(path: Path) -> str:
    import torch

    from residual_mppi_gym.utils.torch_files import save_payload

    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception:  # not a weights-only torch file: not one of ours
        return SKIPPED
    if not isinstance(payload, dict):
        return SKIPPED
    if CHECKSUM_KEY in payload:
        verify(payload, path, "model")
        return VERIFIED
    save_payload(path, payload)
    return SEALED


def _dataset(path: Path) -> str:
    import numpy as np

    from residual_mppi_gym.dynamics.dataset import TransitionDataset

    try:
        with np.load(path, allow_pickle=False) as f:
            if "meta" not in f.files or "obs" not in f.files:
                return SKIPPED  # e.g. VecNormalize statistics, sealed in their own way since they exist
            meta = json.loads(str(f["meta"]))
    except Exception:
        return SKIPPED
    if not isinstance(meta, dict):
        return SKIPPED
    had = CHECKSUM_KEY in meta
    data = TransitionDataset.load(path)  # verifies one that carries a checksum
    if had:
        return VERIFIED
    data.save(path)
    return SEALED


def upgrade_file(path: str | os.PathLike[str]) -> str:
    """Seal one file written before checksums (the caller vouches for it); verify one that has its checksum.

    Returns:
        ``"sealed"`` (rewritten with its checksum), ``"verified"`` (it had one, and it matches) or
        ``"skipped"`` (not a file this package writes).

    Raises:
        CorruptFileError: it carries a checksum that does not match (it is left as it is).
    """
    path = Path(path)
    with allow_unverified():
        if path.suffix == ".json":
            return _json(path)
        if path.suffix == ".pt":
            return _torch(path)
        if path.suffix == ".npz":
            return _dataset(path)
    return SKIPPED


def files_under(paths: Iterable[str | os.PathLike[str]]) -> Iterator[Path]:
    """Every file of :data:`_SUFFIXES` at or under ``paths`` (folders walked, in sorted order)."""
    for given in paths:
        path = Path(given)
        if path.is_dir():
            yield from sorted(p for p in path.rglob("*") if p.is_file() and p.suffix in _SUFFIXES)
        elif path.is_file():
            yield path
        else:
            raise FileNotFoundError(f"expected a file or a folder to upgrade, got {path} (no such path)")


def upgrade(paths: Iterable[str | os.PathLike[str]]) -> dict[str, list[str]]:
    """:func:`upgrade_file` over every file at or under ``paths``.

    Returns:
        ``{"sealed": [...], "verified": [...], "skipped": [...], "corrupt": [...]}`` (paths; a
        corrupt entry is ``"path: message"``).
    """
    done: dict[str, list[str]] = {SEALED: [], VERIFIED: [], SKIPPED: [], "corrupt": []}
    for path in files_under(paths):
        try:
            done[upgrade_file(path)].append(str(path))
        except CorruptFileError as exc:
            done["corrupt"].append(f"{path}: {exc}")
    return done
