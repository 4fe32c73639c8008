"""Content checksums: every file the package writes carries a SHA-256 of what it holds.

:func:`content_digest` hashes nested data (dicts, lists, strings, numbers, numpy arrays,
torch tensors) in a canonical order, so a payload can carry the digest of the rest of itself:
:func:`seal` adds it, :func:`verify` checks it on load and raises
:class:`~residual_mppi_gym.errors.CorruptFileError` naming the file on a mismatch;
:func:`read_sealed_json` reads a sealed JSON object back, checked.

Example:
    >>> import numpy as np
    >>> sealed = seal({"weights": np.arange(3.0), "format": "demo/1"})
    >>> verify(sealed, "demo.npz", "demo")  # passes: the file carries a checksum and it matches
    True
    >>> sealed["weights"][1] = 7.0
    >>> verify(sealed, "demo.npz", "demo")  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    residual_mppi_gym.errors.CorruptFileError: demo.npz: its content does not match its SHA-256 checksum (...); ...
"""

from __future__ import annotations

import contextlib
import contextvars
import hashlib
import json
import math
import os
import struct
from collections.abc import Callable, Iterator, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from residual_mppi_gym.errors import CorruptFileError

CHECKSUM_KEY = "sha256"

_UNVERIFIED_ALLOWED: contextvars.ContextVar[bool] = contextvars.ContextVar("unverified_allowed", default=False)


@contextlib.contextmanager
def allow_unverified() -> Iterator[None]:
    """Within this block, files that carry no checksum load (unverified) instead of raising.

    Every file the package writes carries its SHA-256, so a file without one was written before
    checksums existed, or its checksum entry was damaged (one flipped bit in the key's name is
    enough). Outside this block both raise :class:`~residual_mppi_gym.errors.CorruptFileError`:
    the data never switches verification off. Use it only for old files you made, and rewrite
    them sealed (``residual-mppi upgrade PATH``). A file that carries a checksum is always
    checked, inside the block too.

    Example:
        >>> payload = {"format": "demo/1", "weights": [1.0, 2.0]}  # no checksum: an old file
        >>> verify(payload, "old.pt", "demo")  # doctest: +ELLIPSIS
        Traceback (most recent call last):
        ...
        residual_mppi_gym.errors.CorruptFileError: old.pt: this demo file carries no SHA-256 checksum...
        >>> with allow_unverified():
        ...     verify(payload, "old.pt", "demo")
        False
    """
    token = _UNVERIFIED_ALLOWED.set(True)
    try:
        yield
    finally:
        _UNVERIFIED_ALLOWED.reset(token)


def unverified_allowed() -> bool:
    """Whether the caller is inside :func:`allow_unverified`."""
    return _UNVERIFIED_ALLOWED.get()


def missing_checksum_error(path: str | os.PathLike[str], what: str) -> CorruptFileError:
    """The error for a file that carries no checksum, outside :func:`allow_unverified`."""
    return CorruptFileError(
        f"{path}: this {what} file carries no SHA-256 checksum, so it cannot be verified: it was written before "
        "checksums (an old version) or its checksum entry was damaged. If you made it, rewrite it sealed with "
        "`residual-mppi upgrade PATH` (or load it inside `with residual_mppi_gym.utils.integrity.allow_unverified():`); "
        "otherwise remake it"
    )


def sha256_file(path: str | os.PathLike[str], chunk: int = 1 << 20) -> str:
    """The SHA-256 hex digest of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while block := f.read(chunk):
            h.update(block)
    return h.hexdigest()


def _feed(h: Any, obj: Any) -> None:
    """Feed ``obj`` to hash ``h`` with a type tag and length, so distinct contents never collide by concatenation."""
    if obj is None or isinstance(obj, (bool, np.bool_)):
        h.update(b"N" if obj is None else (b"T" if obj else b"F"))
    elif isinstance(obj, (int, np.integer)):
        data = str(int(obj)).encode()
        h.update(b"i" + struct.pack("<Q", len(data)) + data)
    elif isinstance(obj, (float, np.floating)):
        value = float(obj)  # every NaN hashes alike: JSON keeps no NaN payload or sign
        h.update(b"f" + struct.pack("<d", math.nan if math.isnan(value) else value))
    elif isinstance(obj, str):
        data = obj.encode()
        h.update(b"s" + struct.pack("<Q", len(data)) + data)
    elif isinstance(obj, bytes):
        h.update(b"b" + struct.pack("<Q", len(obj)) + obj)
    elif isinstance(obj, Mapping):
        h.update(b"d" + struct.pack("<Q", len(obj)))
        for key in sorted(obj, key=str):
            _feed(h, str(key))
            _feed(h, obj[key])
    elif isinstance(obj, (list, tuple)):
        h.update(b"l" + struct.pack("<Q", len(obj)))
        for item in obj:
            _feed(h, item)
    elif isinstance(obj, np.ndarray) or _is_tensor(obj):
        arr = _as_numpy(obj)
        header = f"{arr.dtype.str}{arr.shape}".encode()
        h.update(b"a" + struct.pack("<Q", len(header)) + header)
        h.update(np.ascontiguousarray(arr).tobytes())
    else:
        raise TypeError(f"cannot checksum an object of type {type(obj).__name__}")


def _is_tensor(obj: Any) -> bool:
    return type(obj).__module__.startswith("torch") and hasattr(obj, "detach")


def _as_numpy(obj: Any) -> np.ndarray:
    if isinstance(obj, np.ndarray):
        return obj
    tensor = obj.detach().cpu()
    if str(tensor.dtype) == "torch.bfloat16":  # numpy has no bfloat16: hash its raw 16-bit patterns
        import torch

        tensor = tensor.contiguous().view(torch.int16)
    array: np.ndarray = tensor.numpy()
    return array


def content_digest(obj: Any) -> str:
    """The SHA-256 hex digest of nested data, independent of dict order.

    Args:
        obj: ``None``, bools, ints, floats, strings, bytes, dicts, lists/tuples, numpy arrays
            and torch tensors, nested.
    """
    h = hashlib.sha256()
    _feed(h, obj)
    return h.hexdigest()


def seal(payload: Mapping[str, Any], key: str = CHECKSUM_KEY) -> dict[str, Any]:
    """A copy of ``payload`` with ``payload[key]`` = the digest of everything else in it."""
    body = {k: v for k, v in payload.items() if k != key}
    return {**body, key: content_digest(body)}


def jsonable(obj: Any, default: Callable[[Any], Any] | None = str) -> Any:
    """``obj`` as it reads back from JSON (tuples as lists, keys as strings, ``default`` applied).

    Sealing this, not ``obj``, makes the digest match what a reader of the JSON file computes.
    """
    return json.loads(json.dumps(obj, default=default))


def seal_json(payload: Mapping[str, Any], default: Callable[[Any], Any] | None = str) -> dict[str, Any]:
    """:func:`seal` of ``payload`` as it will read back from JSON (see :func:`jsonable`)."""
    return seal(jsonable(dict(payload), default))


def verify(payload: Mapping[str, Any], path: str | os.PathLike[str], what: str, key: str = CHECKSUM_KEY) -> bool:
    """Check the digest a payload carries.

    Returns:
        ``True``: it matches. ``False``: the payload carries none and the caller is inside
        :func:`allow_unverified` (an old file, loaded unverified on purpose).

    Raises:
        CorruptFileError: the digest does not match, or the payload carries none outside
            :func:`allow_unverified` (naming ``path``).
    """
    if key not in payload:
        if unverified_allowed():
            return False
        raise missing_checksum_error(path, what)
    stored = payload[key]
    body = {k: v for k, v in payload.items() if k != key}
    try:
        actual = content_digest(body)
    except TypeError as exc:
        raise CorruptFileError(f"{path}: not a {what} file ({exc})") from exc
    if not isinstance(stored, str) or stored != actual:
        raise CorruptFileError(
            f"{path}: its content does not match its SHA-256 checksum (the file was altered or damaged after it "
            "was written); remake or re-download it"
        )
    return True


def read_sealed_json(path: str | os.PathLike[str], what: str, redo: str, mismatch: str | None = None) -> dict[str, Any]:
    """A JSON object the package wrote with :func:`seal_json`, its checksum checked and removed.

    A file without a checksum is refused, except inside :func:`allow_unverified`.

    Args:
        path: The JSON file.
        what: What the file is, for the messages (``"results file"``, ``"data plan"``).
        redo: What the user can do about a bad file, appended to every message.
        mismatch: The message for a checksum mismatch, after ``"{path}: "``; by default
            :func:`verify`'s, followed by ``redo``.

    Raises:
        FileNotFoundError: there is no such file.
        CorruptFileError: it is not JSON, not a JSON object, does not match its checksum or
            carries none (naming the file).
    """
    try:
        payload = json.loads(Path(path).read_text())
    except (ValueError, UnicodeDecodeError) as exc:
        raise CorruptFileError(f"{path}: not a readable {what} ({type(exc).__name__}: {exc}); {redo}") from exc
    if not isinstance(payload, dict):
        raise CorruptFileError(f"{path}: not a {what} (a JSON object), got {type(payload).__name__}; {redo}")
    try:
        verify(payload, path, what)
    except CorruptFileError as exc:
        if CHECKSUM_KEY not in payload:
            raise  # carries none: verify's own message says what to do
        raise CorruptFileError(f"{path}: {mismatch}" if mismatch else f"{exc}; {redo}") from exc
    payload.pop(CHECKSUM_KEY, None)
    return payload


def verify_file(path: str | os.PathLike[str], expected: str, what: str) -> None:
    """Check a file's bytes against a SHA-256 recorded elsewhere (e.g. in a manifest).

    Raises:
        CorruptFileError: the file's digest differs from ``expected``.
    """
    actual = sha256_file(path)
    if actual != expected:
        raise CorruptFileError(
            f"{path}: SHA-256 {actual[:16]}… does not match the {expected[:16]}… its manifest records for this {what}; "
            "the file was altered or damaged"
        )
