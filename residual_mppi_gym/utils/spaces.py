"""Spaces as JSON-able dicts, for files that must remember what they were made for."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from residual_mppi_gym.errors import SpaceMismatchError


def space_to_dict(space: gym.spaces.Box) -> dict[str, Any]:
    """A JSON-able description of a Box (shape, bounds, dtype)."""
    return {"shape": list(space.shape), "low": space.low.tolist(), "high": space.high.tolist(), "dtype": str(space.dtype)}


def check_space_dict(expected: gym.spaces.Box, stored: dict[str, Any], what: str, source: str) -> None:
    """Raise ``SpaceMismatchError`` unless ``stored`` describes a Box like ``expected``."""
    if tuple(stored["shape"]) != expected.shape:
        raise SpaceMismatchError(
            f"{source} was made for {what} of shape {tuple(stored['shape'])}, got one of shape {expected.shape}"
        )
    low, high = np.asarray(stored["low"], dtype=np.float64), np.asarray(stored["high"], dtype=np.float64)
    same_low = np.array_equal(np.isinf(low), np.isinf(expected.low)) and np.allclose(
        low[~np.isinf(low)], expected.low[~np.isinf(low)]
    )
    same_high = np.array_equal(np.isinf(high), np.isinf(expected.high)) and np.allclose(
        high[~np.isinf(high)], expected.high[~np.isinf(high)]
    )
    if not (same_low and same_high):
        raise SpaceMismatchError(f"{source} was made for {what} with other bounds (low={low}, high={high}); got {expected}")


def space_from_dict(stored: dict[str, Any]) -> gym.spaces.Box:
    """The float32 Box a :func:`space_to_dict` dict describes."""
    return gym.spaces.Box(np.array(stored["low"], np.float32), np.array(stored["high"], np.float32), dtype=np.float32)
