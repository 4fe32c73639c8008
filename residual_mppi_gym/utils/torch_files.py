"""Model files as ``torch.save`` dicts: written atomically, read back with clear errors."""

from __future__ import annotations

import io
import os
from collections.abc import Sequence
from typing import Any

import torch

from residual_mppi_gym.errors import CorruptFileError
from residual_mppi_gym.utils.io import atomic_write_bytes


def save_model(path: str | os.PathLike, model: Any, fmt: str, kwargs: dict[str, Any], extra: dict[str, Any], **more: Any) -> None:
    """Save a planning model's file atomically: what every model file holds, plus ``more``.

    Args:
        path: Destination (``.pt``).
        model: A ``torch.nn.Module`` with ``observation_space`` and ``action_space``.
        fmt: The file format tag.
        kwargs: Constructor parameters to rebuild it with.
        extra: JSON-able metadata kept with the model.
        **more: Class-specific entries (a layout, a track fingerprint, ...).
    """
    from residual_mppi_gym import __version__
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


def save_payload(path: str | os.PathLike, payload: dict[str, Any]) -> None:
    """``torch.save`` a dict to ``path`` atomically (a crash never leaves half a file)."""
    buffer = io.BytesIO()
    torch.save(payload, buffer)
    atomic_write_bytes(path, buffer.getvalue())


def load_payload(
    path: str | os.PathLike, what: str, formats: Sequence[str] | None = None, map_location: str | torch.device = "cpu"
) -> dict[str, Any]:
    """Read a dict written by :func:`save_payload` (weights only), checking its ``"format"``.

    Args:
        path: The file.
        what: What the file should hold, for messages (``"MLPDynamics"``).
        formats: The accepted ``payload["format"]`` values; ``None`` accepts any dict.
        map_location: Device to load tensors onto.

    Raises:
        FileNotFoundError: no such file.
        CorruptFileError: unreadable or truncated, not a dict, or of another format.
    """
    try:
        payload = torch.load(path, map_location=map_location, weights_only=True)
    except FileNotFoundError:
        raise
    except Exception as exc:  # torch raises many types for a damaged file
        raise CorruptFileError(f"{path} is not a readable {what} file ({type(exc).__name__}: {exc})") from exc
    if not isinstance(payload, dict) or (formats is not None and payload.get("format") not in formats):
        got = payload.get("format") if isinstance(payload, dict) else type(payload).__name__
        expected = " or ".join(repr(f) for f in formats) if formats is not None else "a dict"
        raise CorruptFileError(f"{path} has format {got!r}, expected {expected}")
    return payload
