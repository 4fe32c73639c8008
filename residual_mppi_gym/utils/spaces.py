"""Spaces as JSON-able dicts, for files that must remember what they were made for.

A ``Box`` is stored as ``{"shape", "low", "high", "dtype"}`` (the layout every file written
so far uses); a ``Dict`` of Boxes as ``{"type": "Dict", "spaces": {key: <Box dict>}}``,
keys in the space's order.
"""

from __future__ import annotations

from collections import OrderedDict
from typing import Any

import gymnasium as gym
import numpy as np

from residual_mppi_gym.errors import SpaceMismatchError, UnsupportedSpaceError


def _unsupported(space: gym.Space[Any]) -> UnsupportedSpaceError:
    return UnsupportedSpaceError(f"only Box and Dict-of-Box spaces can be stored, got {type(space).__name__}")


def _storable(space: gym.Space[Any]) -> gym.spaces.Box | gym.spaces.Dict:
    """``space`` itself if it is a Box or a Dict (a Dict's part), else :class:`UnsupportedSpaceError`."""
    if not isinstance(space, (gym.spaces.Box, gym.spaces.Dict)):
        raise _unsupported(space)
    return space


def space_to_dict(space: gym.spaces.Box | gym.spaces.Dict) -> dict[str, Any]:
    """A JSON-able description of a Box (shape, bounds, dtype) or of a Dict of Boxes."""
    if isinstance(space, gym.spaces.Dict):
        return {"type": "Dict", "spaces": {key: space_to_dict(_storable(part)) for key, part in space.spaces.items()}}
    if not isinstance(space, gym.spaces.Box):
        raise _unsupported(space)
    return {"shape": list(space.shape), "low": space.low.tolist(), "high": space.high.tolist(), "dtype": str(space.dtype)}


def _stored_type(stored: dict[str, Any]) -> str:
    return str(stored.get("type", "Box"))


def check_space_dict(expected: gym.spaces.Box | gym.spaces.Dict, stored: dict[str, Any], what: str, source: str) -> None:
    """Raise ``SpaceMismatchError`` unless ``stored`` describes a space like ``expected``.

    Dicts must have the same keys in the same order (the order fixes the flat layout) and
    matching Boxes under each key; the message names the first key that differs.
    """
    kind = "Dict" if isinstance(expected, gym.spaces.Dict) else "Box"
    if _stored_type(stored) != kind:
        raise SpaceMismatchError(f"{source} was made for {what} in a {_stored_type(stored)} space, got a {kind} space")
    if isinstance(expected, gym.spaces.Dict):
        keys, stored_keys = list(expected.spaces), list(stored["spaces"])
        if keys != stored_keys:
            raise SpaceMismatchError(f"{source} was made for {what} with keys {stored_keys}, got keys {keys}")
        for key, part in expected.spaces.items():
            check_space_dict(_storable(part), stored["spaces"][key], f"{what}[{key!r}]", source)
        return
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


def space_from_dict(stored: dict[str, Any]) -> gym.spaces.Box | gym.spaces.Dict:
    """The space a :func:`space_to_dict` dict describes (float32 Boxes; a Dict keeps its key order)."""
    if _stored_type(stored) == "Dict":
        return gym.spaces.Dict(OrderedDict((key, space_from_dict(part)) for key, part in stored["spaces"].items()))
    return gym.spaces.Box(np.array(stored["low"], np.float32), np.array(stored["high"], np.float32), dtype=np.float32)
