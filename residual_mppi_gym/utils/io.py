"""Atomic file writes: a crash mid-write never leaves a half-written file behind.

A write goes to a temporary file ``.<name>.<pid>.<random><suffix>.tmp`` beside the target,
renamed onto it once complete. A writer killed mid-write leaves that temporary file behind;
the next write to the same target removes it once its writer process ``<pid>`` is gone
(temporary files of live writers, other processes saving the same target concurrently, are
left alone), and removes the pid-less ``.<name>.<random><suffix>.tmp`` of older versions
once they are an hour old.

A name too long for that to fit the 255-byte filename limit (one over 230 bytes, less a suffix)
is shortened in the temporary name to its start and a hash of the whole (:func:`temporary_stem`),
the same for every writer of the target, so orphans are still found.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import tempfile
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

#: Pid-less temporary files (of older versions) older than this many seconds are removed.
STALE_SECONDS = 3600.0
_RANDOM = r"[a-z0-9_]{8}"  # tempfile.mkstemp's random part
#: The longest filename most file systems take (bytes).
NAME_MAX = 255
_PID_DIGITS = 10  # room for any pid (2**32 has 10 digits)


def temporary_stem(name: str, suffix: str = "") -> str:
    """The target name as :func:`atomic_path`'s temporary files carry it: ``name``, or if too long its start and a hash.

    ``.<stem>.<pid>.<random><suffix>.tmp`` must fit :data:`NAME_MAX` bytes for any pid; a
    longer ``name`` becomes its first bytes (whole characters), ``~`` and 16 hex digits of its
    SHA-256, the same for every writer.

    Example:
        >>> temporary_stem("model.pt")
        'model.pt'
        >>> len(temporary_stem("x" * 250).encode())
        230
    """
    budget = NAME_MAX - len(f"...{'0' * _PID_DIGITS}{'a' * 8}{suffix}.tmp".encode())
    encoded = name.encode()
    if len(encoded) <= budget:
        return name
    digest = hashlib.sha256(encoded).hexdigest()[:16]
    head = encoded[: max(budget - len(digest) - 1, 0)].decode(errors="ignore")
    return f"{head}~{digest}"


@contextmanager
def atomic_path(path: str | os.PathLike[str], suffix: str = "") -> Iterator[Path]:
    """Yield a temporary path next to ``path``; rename it onto ``path`` on success.

    The temporary file lives in the same directory, so the final ``os.replace`` is atomic
    on POSIX and Windows. On any exception the temporary file is removed and ``path`` is
    left untouched. Temporary files that killed writers left for ``path`` are removed first
    (:func:`remove_orphaned_temporaries`).

    Args:
        path: Destination file.
        suffix: Suffix for the temporary file (some writers, e.g. SB3's ``save``, append
            ``.zip`` unless the name already ends with it).

    Yields:
        The temporary path to write to.
    """
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    remove_orphaned_temporaries(target, suffix)
    stem = temporary_stem(target.name, suffix)
    fd, tmp_name = tempfile.mkstemp(prefix=f".{stem}.{os.getpid()}.", suffix=suffix + ".tmp", dir=target.parent)
    os.close(fd)
    tmp = Path(tmp_name)
    try:
        yield tmp
        if tmp.exists():
            os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes 0600 files; give the usual permissions
        os.replace(tmp, target)
    finally:
        if tmp.exists():
            tmp.unlink()


def _pid_alive(pid: int) -> bool:
    """Whether process ``pid`` exists (a zombie counts; on Windows every pid counts as alive)."""
    if pid == os.getpid():
        return True
    if os.name != "posix" or pid <= 0:
        return True  # os.kill(pid, 0) would terminate the process on Windows
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except OSError:  # PermissionError: it exists, owned by another user
        return True
    return True


def orphaned_temporaries(path: str | os.PathLike[str], suffix: str = "", now: float | None = None) -> list[Path]:
    """Temporary files of :func:`atomic_path` for ``path`` whose writer is gone.

    A ``.<name>.<pid>.<random><suffix>.tmp`` whose process ``<pid>`` no longer exists (never
    this process's own, which may be another thread's write in progress), and a pid-less
    ``.<name>.<random><suffix>.tmp`` of an older version last modified over
    :data:`STALE_SECONDS` ago. A pid reused by an unrelated process keeps its file (it is
    left, never wrongly removed).

    Args:
        path: The target file.
        suffix: The ``suffix`` its writers give :func:`atomic_path`.
        now: The current time (``time.time()``), for tests.
    """
    target = Path(path)
    prefix, end = f".{temporary_stem(target.name, suffix)}.", f"{suffix}.tmp"
    with_pid = re.compile(rf"(\d+)\.{_RANDOM}{re.escape(end)}")
    without_pid = re.compile(rf"{_RANDOM}{re.escape(end)}")
    now = time.time() if now is None else now
    found = []
    try:
        entries = list(os.scandir(target.parent))
    except OSError:
        return []
    for entry in entries:
        if not entry.name.startswith(prefix):
            continue
        rest = entry.name[len(prefix) :]
        try:
            if not entry.is_file(follow_symlinks=False):
                continue
            if match := with_pid.fullmatch(rest):
                orphan = not _pid_alive(int(match.group(1)))
            elif without_pid.fullmatch(rest):
                orphan = now - entry.stat(follow_symlinks=False).st_mtime > STALE_SECONDS
            else:
                continue
        except OSError:  # removed meanwhile
            continue
        if orphan:
            found.append(Path(entry.path))
    return sorted(found)


def remove_orphaned_temporaries(path: str | os.PathLike[str], suffix: str = "") -> list[Path]:
    """Remove :func:`orphaned_temporaries` of ``path``; returns those removed."""
    removed = []
    for tmp in orphaned_temporaries(path, suffix):
        try:
            tmp.unlink()
        except FileNotFoundError:  # another writer removed it first
            continue
        except OSError:
            continue  # e.g. a read-only directory: the save itself will report the problem
        removed.append(tmp)
    return removed


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def atomic_write_bytes(path: str | os.PathLike[str], data: bytes) -> None:
    """Write ``data`` to ``path`` atomically."""
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())


def atomic_write_json(
    path: str | os.PathLike[str], obj: Any, *, default: Callable[[Any], Any] | None = str, sealed: bool = False
) -> None:
    """Write ``obj`` as indented JSON to ``path`` atomically.

    Args:
        path: Destination.
        obj: JSON-able data (``default`` converts the rest).
        default: ``json.dumps``'s ``default``.
        sealed: Add ``"sha256"``, the checksum of the rest of the dict ``obj`` as it reads
            back (:func:`~residual_mppi_gym.utils.integrity.seal_json`; check it with
            :func:`~residual_mppi_gym.utils.integrity.verify`).
    """
    if sealed:
        from residual_mppi_gym.utils.integrity import seal_json

        if not isinstance(obj, dict):
            raise TypeError(f"sealed=True needs a dict to add the checksum to, got {type(obj).__name__}")
        obj = seal_json(obj, default)
    atomic_write_bytes(path, (json.dumps(obj, indent=2, sort_keys=True, default=default) + "\n").encode())
