"""Model files as ``torch.save`` dicts: written atomically and sealed, read back with clear errors.

Every payload carries ``"sha256"``, the :func:`~residual_mppi_gym.utils.integrity.content_digest`
of the rest of it, checked on every load: a file damaged or altered after it was written
raises :class:`~residual_mppi_gym.errors.CorruptFileError` instead of loading other weights.
Files of older versions (no ``"sha256"``) still load. No file is written with a non-finite
(NaN or inf) floating-point tensor or array in it: a model with NaN weights is refused at save.
"""

from __future__ import annotations

import io
import os
from collections.abc import Sequence
from typing import Any

import torch

from residual_mppi_gym._version import __version__
from residual_mppi_gym.errors import CorruptFileError, NonFiniteModelError
from residual_mppi_gym.utils.finite import nonfinite_tensors
from residual_mppi_gym.utils.integrity import CHECKSUM_KEY, seal, verify
from residual_mppi_gym.utils.io import atomic_write_bytes


def save_model(
    path: str | os.PathLike[str], model: Any, fmt: str, kwargs: dict[str, Any], extra: dict[str, Any], **more: Any
) -> None:
    """Save a planning model's file atomically: what every model file holds, plus ``more``.

    Args:
        path: Destination (``.pt``).
        model: A ``torch.nn.Module`` with ``observation_space`` and ``action_space``.
        fmt: The file format tag.
        kwargs: Constructor parameters to rebuild it with.
        extra: JSON-able metadata kept with the model.
        **more: Class-specific entries (a layout, a track fingerprint, ...).
    """
    from residual_mppi_gym.utils.spaces import space_to_dict

    payload = {
        "format": fmt,
        "package_version": __version__,
        "kwargs": kwargs,
        "observation_space": space_to_dict(model.observation_space),
        "action_space": space_to_dict(model.action_space),
        "state_dict": {k: v.detach().cpu().clone() for k, v in model.state_dict().items()},
        "extra": extra,
        **more,
    }
    save_payload(path, payload)


def save_payload(path: str | os.PathLike[str], payload: dict[str, Any]) -> None:
    """``torch.save`` a dict to ``path`` atomically (a crash never leaves half a file), sealed.

    The file holds ``payload`` plus ``"sha256"`` (:func:`~residual_mppi_gym.utils.integrity.seal`),
    which :func:`load_payload` checks.

    Raises:
        NonFiniteModelError: a floating-point tensor or array of ``payload`` holds NaN or inf
            (named, e.g. ``state_dict['net.0.weight']``); nothing is written.
        TypeError: ``payload`` holds something the checksum cannot cover (not a dict, list,
            string, number, ``None``, array or tensor).
    """
    bad = nonfinite_tensors(payload)
    if bad:
        shown = ", ".join(bad[:6]) + (f" and {len(bad) - 6} more" if len(bad) > 6 else "")
        raise NonFiniteModelError(
            f"refusing to write {path}: expected finite tensors, got NaN or inf in {shown} — nothing was written; "
            "retrain the model (check its data for NaN/inf) or load its last good file"
        )
    buffer = io.BytesIO()
    torch.save(seal(payload), buffer)
    atomic_write_bytes(path, buffer.getvalue())


def load_payload(
    path: str | os.PathLike[str],
    what: str,
    formats: Sequence[str] | None = None,
    map_location: str | torch.device = "cpu",
    required: Sequence[str] = (),
) -> dict[str, Any]:
    """Read a dict written by :func:`save_payload` (weights only), checking its checksum and ``"format"``.

    Args:
        path: The file.
        what: What the file should hold, for messages (``"MLPDynamics"``).
        formats: The accepted ``payload["format"]`` values; ``None`` accepts any dict.
        map_location: Device to load tensors onto.
        required: Entries the payload must have.

    Returns:
        The payload without its ``"sha256"``.

    Raises:
        FileNotFoundError: no such file.
        CorruptFileError: unreadable or truncated, its content does not match its checksum or
            carries none, not a dict, of another format, lacking a ``required`` entry (named), or
            holding a NaN or inf tensor (named).
    """
    try:
        payload = torch.load(path, map_location=map_location, weights_only=True)
    except FileNotFoundError:
        raise
    except Exception as exc:  # torch raises many types for a damaged file
        raise CorruptFileError(f"{path} is not a readable {what} file ({type(exc).__name__}: {exc})") from exc
    if isinstance(payload, dict):
        verify(payload, path, what)
        payload.pop(CHECKSUM_KEY, None)
    if not isinstance(payload, dict) or (formats is not None and payload.get("format") not in formats):
        got = payload.get("format") if isinstance(payload, dict) else type(payload).__name__
        expected = " or ".join(repr(f) for f in formats) if formats is not None else "a dict"
        raise CorruptFileError(f"{path} has format {got!r}, expected {expected}")
    missing = [key for key in required if key not in payload]
    if missing:
        raise CorruptFileError(f"{path}: the {what} file lacks the entries {missing} (written incompletely or edited)")
    bad = nonfinite_tensors(payload)  # save_payload never writes these: a file of an old version, or a crafted one
    if bad:
        shown = ", ".join(bad[:6]) + (f" and {len(bad) - 6} more" if len(bad) > 6 else "")
        raise CorruptFileError(f"{path}: expected finite tensors in the {what} file, got NaN or inf in {shown}; remake it")
    return payload
