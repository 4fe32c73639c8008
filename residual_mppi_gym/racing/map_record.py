"""Which map a split-state model file was made for: what it keeps of the map, and how a track compares to it.

A :class:`~residual_mppi_gym.racing.split.SplitStateDynamics` file keeps its track's name, fingerprint
(:func:`track_fingerprint`, a hash of the centre line and widths) and geometry (:func:`track_geometry`: its
vertices and half-widths). On load the map is compared by geometry, within :data:`MAP_TOLERANCE`
(:func:`map_difference`): the centre line is rebuilt from highway-env's road on every machine, and the last bits
of its floating-point arithmetic differ between CPUs, so a fingerprint alone would refuse the same map on another
machine; files without a geometry (older ones) are compared by fingerprint.
"""

from __future__ import annotations

import hashlib
from typing import Any

import numpy as np
import torch

from residual_mppi_gym.errors import CorruptFileError

Tensor = torch.Tensor

#: Largest difference [m] between a file's map and this machine's that still counts as the same map
#: (:func:`map_difference`: vertex-to-line distances and half-width differences).
MAP_TOLERANCE = 0.01


def track_geometry(track: Any) -> dict[str, Tensor]:
    """What a model file keeps of its map: ``points`` ``(M, 2)`` and ``half_width`` ``(M,)`` [m], float64."""
    return {
        "points": torch.as_tensor(np.asarray(track.points, dtype=np.float64)),
        "half_width": torch.as_tensor(np.asarray(track.half_width, dtype=np.float64)),
    }


def _to_polyline(points: np.ndarray, line: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Each point's distance to a closed polyline ``(L, 2)``: ``(N,)`` distances, segment indices, fractions."""
    start, seg = line, np.roll(line, -1, axis=0) - line
    rel = points[:, None, :] - start[None, :, :]  # (N, L, 2)
    frac = np.clip((rel * seg).sum(-1) / np.maximum((seg * seg).sum(-1), 1e-12), 0.0, 1.0)
    dist = np.linalg.norm(rel - frac[..., None] * seg, axis=-1)
    index = dist.argmin(axis=1)
    rows = np.arange(len(points))
    return dist[rows, index], index, frac[rows, index]


def map_difference(track: Any, geometry: dict[str, Any]) -> float:
    """How far ``track`` lies from a stored :func:`track_geometry` [m] (0 for the same map).

    The largest distance from a vertex of either centre line to the other (closed) line, and
    the largest difference of the half-widths there (the other's half-width of the nearest
    segment's nearer end), over both directions: a resampled line of the same map differs by
    its chords' sagitta only (a few mm at 1 m spacing), a moved or reshaped one by the move.

    Raises:
        CorruptFileError: ``geometry`` is not ``points`` ``(M, 2)`` and ``half_width`` ``(M,)``.
    """
    try:
        ref_points = np.asarray(geometry["points"], dtype=np.float64)
        ref_half = np.asarray(geometry["half_width"], dtype=np.float64)
    except (KeyError, TypeError, ValueError) as exc:
        raise CorruptFileError(f"a track geometry should hold 'points' and 'half_width' arrays ({exc})") from exc
    if ref_points.ndim != 2 or ref_points.shape[1] != 2 or ref_half.shape != ref_points.shape[:1] or len(ref_half) < 3:
        raise CorruptFileError(
            f"a track geometry should hold points (M, 2) and half_width (M,), got {ref_points.shape} and {ref_half.shape}"
        )
    lines = [(np.asarray(track.points, dtype=np.float64), np.asarray(track.half_width, dtype=np.float64)),
             (ref_points, ref_half)]  # fmt: skip
    worst = 0.0
    for (points, half), (other, other_half) in (lines, lines[::-1]):
        dist, index, frac = _to_polyline(points, other)
        nearer = np.where(frac < 0.5, index, (index + 1) % len(other))
        worst = max(worst, float(dist.max()), float(np.abs(half - other_half[nearer]).max()))
    return worst


def track_fingerprint(track: Any) -> str:
    """A short hash of a track's centre line and widths (what the map features are computed from)."""
    digest = hashlib.sha256()
    for array in (track.points, track.heading, track.curvature, track.half_width):
        digest.update(np.round(np.asarray(array, dtype=np.float64), 6).tobytes())
    return digest.hexdigest()[:16]
