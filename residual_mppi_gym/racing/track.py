"""The known map: a closed-loop centre line built from highway-env's lanes, and its features.

highway-env's racetrack is a loop of edges (``a→b→…→a``), each holding parallel lanes. Their
ends do not join exactly (gaps of 0.35–2.6 m) and the lanes of one arc differ in length, so
the centre line here is built from the midpoints of the first and last lane *paired by
fraction of lane length*, resampled by arc length, smoothed with a circular Gaussian and
resampled again (``spacing`` apart). The lap line is the start of edge ``a→b``, station 0.

The same map features come from two code paths that agree to float precision (tested):
:meth:`Track.locate` and :meth:`Track.features_at` (numpy, one car, a window around the last
match: what :class:`~residual_mppi_gym.racing.env.RacetrackEnv` puts in its
observation) and :meth:`Track.features` / :meth:`Track.observe` (batched torch, what a
split-state dynamics model uses to turn predicted car states into observations).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from residual_mppi_gym.racing import layout

Tensor = torch.Tensor


def _closed_resample(points: np.ndarray, spacing: float) -> np.ndarray:
    """Resample a closed polyline ``(P, 2)`` at equal arc length, starting at its first point."""
    closed = np.vstack([points, points[:1]])
    stations = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(closed, axis=0), axis=1))])
    count = max(8, round(stations[-1] / spacing))
    target = np.linspace(0.0, stations[-1], count, endpoint=False)
    return np.stack([np.interp(target, stations, closed[:, k]) for k in range(2)], axis=1)


def _advancing(points: np.ndarray, tangents: np.ndarray, step: float) -> np.ndarray:
    """Indices of a closed sequence of points that move forward along their tangents.

    Where one edge's lanes end beyond the start of the next edge's (the racetrack's last arc
    overlaps the first straight by ~1 m), the points behind the last kept one are dropped,
    and so are the closing points beyond the first one.
    """
    keep = [0]
    for i in range(1, len(points)):
        if (points[i] - points[keep[-1]]) @ tangents[i] > step:
            keep.append(i)
    while len(keep) > 2 and (points[0] - points[keep[-1]]) @ tangents[keep[-1]] <= step:
        keep.pop()
    return np.asarray(keep)


def _circular_smooth(values: np.ndarray, sigma: float) -> np.ndarray:
    """Gaussian smoothing along axis 0 of a periodic sequence; ``sigma`` in samples."""
    if sigma <= 0:
        same: np.ndarray = values.copy()
        return same
    half = math.ceil(4 * sigma)
    kernel = np.exp(-0.5 * (np.arange(-half, half + 1) / sigma) ** 2)
    kernel /= kernel.sum()
    padded = np.concatenate([values[-half:], values, values[:half]], axis=0)
    return np.stack([np.convolve(padded[:, k], kernel, mode="valid") for k in range(values.shape[1])], axis=1)


@dataclass(frozen=True, eq=False)
class Track:
    """A closed centre line with per-vertex heading, curvature and half-width.

    Vertex ``i`` sits at station ``station[i]``; segment ``i`` runs from vertex ``i`` to vertex
    ``i+1`` (the last one closes the loop). Headings are unwrapped; going once round the loop
    adds ``winding`` (±2π) to them.

    Attributes:
        points: ``(M, 2)`` vertices [m].
        heading: ``(M,)`` unwrapped track heading at the vertices [rad].
        curvature: ``(M,)`` signed curvature ``dψ/ds`` [1/m], + turning left.
        half_width: ``(M,)`` half-width of the tarmac [m].
        lane_width: Width of one highway-env lane [m].
        edges: The highway-env edge ``(from, to)`` of each vertex's lanes, ``(M,)`` indices into
            :attr:`edge_names`.
        edge_names: The loop's edges in driving order.
        lane_sign: ``(M,)`` +1 where highway-env's lane ids grow to the left of the driving
            direction, −1 where they grow to the right.
    """

    points: np.ndarray
    heading: np.ndarray
    curvature: np.ndarray
    half_width: np.ndarray
    lane_width: float = 5.0
    edges: np.ndarray | None = None
    edge_names: tuple[tuple[str, str], ...] = ()
    lane_sign: np.ndarray | None = None
    _torch: dict[Any, dict[str, Tensor]] = field(default_factory=dict, repr=False)
    # Derived in __post_init__ (not constructor arguments): segment i runs from vertex i to i+1.
    segments: np.ndarray = field(init=False, repr=False)  # (M, 2) vertex i -> i+1 [m]
    seg_length: np.ndarray = field(init=False, repr=False)  # (M,) [m]
    seg_length2: np.ndarray = field(init=False, repr=False)  # (M,) [m²]
    normals: np.ndarray = field(init=False, repr=False)  # (M, 2) unit left normals
    station: np.ndarray = field(init=False, repr=False)  # (M,) arc length of each vertex [m]
    heading_next: np.ndarray = field(init=False, repr=False)  # (M,) heading at vertex i+1, unwrapped
    curvature_next: np.ndarray = field(init=False, repr=False)  # (M,)
    half_width_next: np.ndarray = field(init=False, repr=False)  # (M,)
    length: float = field(init=False, repr=False)  # lap length [m]
    winding: float = field(init=False, repr=False)  # heading gained over one lap (±2π)
    lookahead: np.ndarray = field(init=False, repr=False)  # layout.LOOKAHEAD [m]

    def __post_init__(self) -> None:
        points = np.asarray(self.points, dtype=np.float64)
        if points.ndim != 2 or points.shape[1] != 2 or points.shape[0] < 8:
            raise ValueError(f"Track points must have shape (M, 2) with M >= 8, got {points.shape}")
        m = points.shape[0]
        for name in ("heading", "curvature", "half_width"):
            value = np.asarray(getattr(self, name), dtype=np.float64)
            if value.shape != (m,):
                raise ValueError(f"Track {name} must have shape ({m},) like points, got {value.shape}")
            object.__setattr__(self, name, value)
        if np.any(self.half_width <= 0):
            raise ValueError(f"Track half_width must be positive, got min {self.half_width.min()}")
        object.__setattr__(self, "points", points)
        segments = np.roll(points, -1, axis=0) - points
        seg_length = np.linalg.norm(segments, axis=1)
        if np.any(seg_length <= 0):
            raise ValueError("Track points must be distinct consecutive vertices, got a zero-length segment")
        winding = float(2 * math.pi * round((self._closing_heading() - self.heading[0]) / (2 * math.pi)))
        derived = {
            "segments": segments,
            "seg_length": seg_length,
            "seg_length2": seg_length**2,
            "normals": np.stack([-segments[:, 1], segments[:, 0]], axis=1) / seg_length[:, None],
            "station": np.concatenate([[0.0], np.cumsum(seg_length[:-1])]),
            "heading_next": np.append(self.heading[1:], self.heading[0] + winding),
            "curvature_next": np.roll(self.curvature, -1),
            "half_width_next": np.roll(self.half_width, -1),
        }
        for name, value in derived.items():
            object.__setattr__(self, name, value)
        object.__setattr__(self, "length", float(seg_length.sum()))
        object.__setattr__(self, "winding", winding)
        object.__setattr__(self, "lookahead", np.asarray(layout.LOOKAHEAD))

    @functools.cached_property
    def clearance(self) -> float:
        """Half the closest approach [m] of two parts of the loop more than 40 m apart along it.

        Within this distance of the centre line the nearest centre-line point is the right one,
        so a search over the whole loop is exact (racetrack-v1: 7.5 m, where the first straight
        passes 15 m from the arc ``e→f``; beyond, only a windowed search is).
        """
        dist = np.linalg.norm(self.points[:, None, :] - self.points[None, :, :], axis=-1)
        apart = np.abs(self.station[:, None] - self.station[None, :])
        dist[np.minimum(apart, self.length - apart) < 40.0] = np.inf
        return 0.5 * float(dist.min())

    def _closing_heading(self) -> float:
        """Heading after the last vertex, unwrapped from ``heading[-1]``."""
        closing = self.points[0] - self.points[-1]
        angle = math.atan2(closing[1], closing[0])
        return float(self.heading[-1] + (angle - self.heading[-1] + math.pi) % (2 * math.pi) - math.pi)

    # ------------------------------------------------------------------ building
    @classmethod
    def from_road(
        cls, network: Any, start: str = "a", spacing: float = 0.5, smoothing: float = 1.0, curvature_smoothing: float = 2.0
    ) -> Track:
        """Build the centre line of a highway-env loop road network.

        Args:
            network: A ``highway_env.road.road.RoadNetwork`` whose edges form one loop.
            start: The node where the lap line lies.
            spacing: Vertex spacing of the centre line [m].
            smoothing: Standard deviation of the Gaussian smoothing along the line [m] (1 m
                moves arc centre lines inward by ``σ²/2R`` ≈ 0.03 m).
            curvature_smoothing: Further smoothing of the curvature feature [m]: the lane joints
                leave heading kinks of up to ~0.14 rad, curvature spikes without it.

        Returns:
            The track.

        Raises:
            ValueError: if the edges from ``start`` do not form a single loop.
        """
        if spacing <= 0:
            raise ValueError(f"spacing must be positive, got {spacing}")
        if smoothing < 0 or curvature_smoothing < 0:
            raise ValueError(f"smoothing must be non-negative, got {smoothing} and {curvature_smoothing}")
        graph = network.graph
        if start not in graph:
            raise ValueError(f"expected start node {start!r} in the road network, got nodes {sorted(graph)}")
        edge_names, node = [], start
        while True:
            successors = list(graph[node])
            if len(successors) != 1:
                raise ValueError(f"expected a single loop of edges, node {node!r} has successors {successors}")
            edge_names.append((node, successors[0]))
            node = successors[0]
            if node == start:
                break
            if len(edge_names) > len(graph):
                raise ValueError(f"the edges from {start!r} do not return to it")
        raw, raw_tangent, raw_edge, raw_half, raw_sign = [], [], [], [], []
        widths = []
        for k, (u, v) in enumerate(edge_names):
            lanes = graph[u][v]
            first, last = lanes[0], lanes[-1]
            count = max(2, math.ceil(max(first.length, last.length) / (0.5 * spacing)))
            fractions = np.arange(count) / count
            p_first = np.array([first.position(f * first.length, 0.0) for f in fractions])
            p_last = np.array([last.position(f * last.length, 0.0) for f in fractions])
            middle = 0.5 * (p_first + p_last)
            width = float(first.width_at(0.0))
            widths.append(width)
            heading0 = first.heading_at(0.5 * first.length)
            normal0 = np.array([-math.sin(heading0), math.cos(heading0)])
            mid_index = count // 2
            sign = 1.0 if len(lanes) == 1 or np.dot(p_last[mid_index] - p_first[mid_index], normal0) >= 0 else -1.0
            raw.append(middle)
            h_first = np.array([first.heading_at(f * first.length) for f in fractions])
            h_last = np.array([last.heading_at(f * last.length) for f in fractions])
            tangent = np.stack([np.cos(h_first) + np.cos(h_last), np.sin(h_first) + np.sin(h_last)], axis=1)
            raw_tangent.append(tangent / np.linalg.norm(tangent, axis=1, keepdims=True))
            raw_edge.append(np.full(count, k))
            raw_half.append(np.full(count, 0.5 * len(lanes) * width))
            raw_sign.append(np.full(count, sign))
        keep = _advancing(np.concatenate(raw), np.concatenate(raw_tangent), 0.25 * spacing)
        raw_points = np.concatenate(raw)[keep]
        points = _closed_resample(raw_points, spacing)
        points = _circular_smooth(points, smoothing / spacing)
        points = _closed_resample(points, spacing)
        nearest = np.argmin(((points[:, None, :] - raw_points[None, :, :]) ** 2).sum(-1), axis=1)
        edges = np.concatenate(raw_edge)[keep][nearest]
        half_width = np.concatenate(raw_half)[keep][nearest]
        lane_sign = np.concatenate(raw_sign)[keep][nearest]
        chord = np.roll(points, -1, axis=0) - np.roll(points, 1, axis=0)
        heading = np.unwrap(np.arctan2(chord[:, 1], chord[:, 0]))
        seg = np.linalg.norm(np.roll(points, -1, axis=0) - points, axis=1)
        span = seg + np.roll(seg, 1)
        # central difference of the heading, periodic: ψ_{i+1} − ψ_{i−1} wrapped to (−π, π]
        dpsi = np.roll(heading, -1) - np.roll(heading, 1)
        curvature = ((dpsi + math.pi) % (2 * math.pi) - math.pi) / span
        curvature = _circular_smooth(curvature[:, None], curvature_smoothing / spacing)[:, 0]
        return cls(
            points=points,
            heading=heading,
            curvature=curvature,
            half_width=half_width,
            lane_width=float(np.mean(widths)),
            edges=edges.astype(np.int64),
            edge_names=tuple(edge_names),
            lane_sign=lane_sign,
        )

    # ------------------------------------------------------------------ numpy, one car
    def locate(self, xy: np.ndarray, hint: int | None = None, window: float = 20.0) -> tuple[int, float, float]:
        """Project one position onto the centre line.

        Args:
            xy: ``(2,)`` position [m].
            hint: Segment index of the last match; the search is restricted to ``±window``
                metres of it (parts of the loop pass within 15 m of each other, see
                :attr:`clearance`). ``None`` searches the whole loop.
            window: Half-size of the search window [m].

        Returns:
            ``(segment, t, d_center)``: the segment index, the fraction along it in [0, 1] and
            the signed distance to the centre line [m] (+ left).
        """
        q = np.asarray(xy, dtype=np.float64)
        m = self.points.shape[0]
        if hint is None:
            index = np.arange(m)
        else:
            half = math.ceil(window / (self.length / m))
            index = (int(hint) + np.arange(-half, half + 1)) % m
        rel = q - self.points[index]
        t = np.clip((rel * self.segments[index]).sum(-1) / self.seg_length2[index], 0.0, 1.0)
        off = rel - t[:, None] * self.segments[index]
        dist2 = (off**2).sum(-1)
        k = int(np.argmin(dist2))
        i = int(index[k])
        return i, float(t[k]), math.copysign(math.sqrt(dist2[k]), float(off[k] @ self.normals[i]))

    def station_of(self, segment: int, t: float) -> float:
        """Station [m] in ``[0, length)`` of a point ``t`` along ``segment``."""
        return float(self.station[segment] + t * self.seg_length[segment])

    def pose_at(self, station: float, lateral: float = 0.0) -> tuple[np.ndarray, float]:
        """World position ``(2,)`` and track heading at a station [m] and lateral offset [m] (+ left)."""
        s = float(station) % self.length
        i = int(np.clip(np.searchsorted(self.station, s, side="right") - 1, 0, len(self.station) - 1))
        t = (s - self.station[i]) / self.seg_length[i]
        heading = self.heading[i] + t * (self.heading_next[i] - self.heading[i])
        base = self.points[i] + t * self.segments[i]
        return base + lateral * np.array([-math.sin(heading), math.cos(heading)]), float(heading)

    def heading_at(self, station: np.ndarray) -> np.ndarray:
        """Unwrapped track heading at any stations (beyond the lap: ``+ k·winding``)."""
        s = np.asarray(station, dtype=np.float64)
        laps = np.floor(s / self.length)
        rem = s - laps * self.length
        i = np.clip(np.searchsorted(self.station, rem, side="right") - 1, 0, len(self.station) - 1)
        t = (rem - self.station[i]) / self.seg_length[i]
        heading: np.ndarray = self.heading[i] + t * (self.heading_next[i] - self.heading[i]) + laps * self.winding
        return heading

    def features_at(self, state: np.ndarray, segment: int, t: float, d_center: float) -> np.ndarray:
        """Map features of one car state at a known projection (see :meth:`locate`).

        Args:
            state: ``(STATE_DIM,)`` car state (:data:`layout.STATE_COLUMNS`).
            segment: Segment index of the projection.
            t: Fraction along the segment.
            d_center: Signed lateral distance [m].

        Returns:
            ``(FEATURE_DIM,)`` features (:data:`layout.FEATURE_COLUMNS`).
        """
        i = segment
        psi = self.heading[i] + t * (self.heading_next[i] - self.heading[i])
        half = self.half_width[i] + t * (self.half_width_next[i] - self.half_width[i])
        kappa = self.curvature[i] + t * (self.curvature_next[i] - self.curvature[i])
        c, s = state[layout.COS_HEADING], state[layout.SIN_HEADING]
        cp, sp = math.cos(psi), math.sin(psi)
        station = self.station[i] + t * self.seg_length[i]
        ahead = self.heading_at(station + self.lookahead) - psi
        return np.concatenate([[d_center, half, s * cp - c * sp, c * cp + s * sp, kappa], ahead])

    # ------------------------------------------------------------------ torch, batched
    def tensors(self, dtype: torch.dtype = torch.float32, device: torch.device | str = "cpu") -> dict[str, Tensor]:
        """The track's arrays as torch tensors (cached per dtype and device)."""
        key = (dtype, str(device))
        if key not in self._torch:
            names: tuple[str, ...] = ("points", "segments", "seg_length", "seg_length2", "normals", "station", "heading")
            names += ("heading_next", "half_width", "half_width_next", "curvature", "curvature_next", "lookahead")
            arrays = {n: torch.as_tensor(getattr(self, n), dtype=dtype, device=device) for n in names}
            # one gather per candidate: vertex x, y, segment x, y, 1/|segment|²
            packed = [arrays["points"].T, arrays["segments"].T, 1.0 / arrays["seg_length2"][None, :]]
            arrays["packed"] = torch.cat(packed, 0).contiguous()  # (5, M)
            self._torch[key] = arrays
        return self._torch[key]

    def project(self, xy: Tensor, station_hint: Tensor | None = None, window: float = 20.0) -> tuple[Tensor, Tensor, Tensor]:
        """Project a batch of positions onto the centre line.

        Args:
            xy: ``(N, 2)`` positions [m].
            station_hint: ``(N,)`` stations [m] (any lap) near which to search, ``±window``
                metres; ``None`` searches the whole loop (exact only while ``|d_center|`` stays
                below :attr:`clearance`, 7.5 m on racetrack-v1: inside a 3 m run-off strip
                the two can differ, so carry the station of the last match as the hint).
            window: Half-size of the search window [m]: at least the distance a car covers
                between the hint and now (≤ 8 m per 5 Hz step at 40 m/s), and no larger than
                needed: the cost grows with it (N = 10,000 on 1 thread: ~20 ms at 12 m,
                ~40 ms at 20 m, ~250 ms for the whole loop).

        Returns:
            ``(segment, t, d_center)``: ``(N,)`` long segment indices, ``(N,)`` fractions and
            ``(N,)`` signed lateral distances [m].
        """
        tr = self.tensors(xy.dtype, xy.device)
        m = tr["points"].shape[0]
        if station_hint is None:
            half, candidates = 0, tr["packed"][:, None, :]  # (5, 1, M), broadcast over the batch
        else:
            half = math.ceil(window / (self.length / m))
            packed, _ = self._wrapped(tr, half)
            rem = torch.remainder(station_hint.to(xy.dtype), self.length)
            hint = (torch.searchsorted(tr["station"], rem.contiguous(), right=True) - 1).clamp(0, m - 1)
            index = hint[:, None] + torch.arange(2 * half + 1, device=xy.device)[None, :]  # into the wrapped table
            candidates = packed[:, index]  # (5, N, 2·half + 1), each component contiguous
        rel_x = xy[:, 0:1] - candidates[0]
        rel_y = xy[:, 1:2] - candidates[1]
        seg_x, seg_y = candidates[2], candidates[3]
        t = ((rel_x * seg_x + rel_y * seg_y) * candidates[4]).clamp(0.0, 1.0)
        off_x, off_y = rel_x - t * seg_x, rel_y - t * seg_y
        dist2 = off_x * off_x + off_y * off_y
        k = dist2.argmin(dim=1, keepdim=True)
        if station_hint is None:
            segment = k[:, 0]
        else:
            segment = self._wrapped(tr, half)[1][index.gather(1, k)[:, 0]]
        t_best = t.gather(1, k)[:, 0]
        normal = tr["normals"][segment]
        side = off_x.gather(1, k)[:, 0] * normal[:, 0] + off_y.gather(1, k)[:, 0] * normal[:, 1]
        d_center = torch.copysign(dist2.gather(1, k)[:, 0].sqrt(), side)
        return segment, t_best, d_center

    @staticmethod
    def _wrapped(tr: dict[str, Tensor], half: int) -> tuple[Tensor, Tensor]:
        """The ``(5, M + 2·half)`` packed table wrapped ``half`` columns round each end, and each column's segment."""
        key = f"wrapped_{half}"
        if key not in tr:
            m = tr["packed"].shape[1]
            segment = torch.remainder(torch.arange(-half, m + half, device=tr["packed"].device), m)
            tr[key], tr[f"{key}_segment"] = tr["packed"][:, segment].contiguous(), segment
        return tr[key], tr[f"{key}_segment"]

    def features(self, state: Tensor, station_hint: Tensor | None = None, window: float = 20.0) -> Tensor:
        """Batched map features of car states, as the env computes them.

        Args:
            state: ``(N, STATE_DIM)`` car states (:data:`layout.STATE_COLUMNS`; only x, y and
                the heading's cos/sin are read).
            station_hint: Optional ``(N,)`` stations near which to search (see :meth:`project`).
            window: Half-size of the search window [m].

        Returns:
            ``(N, FEATURE_DIM)`` features (:data:`layout.FEATURE_COLUMNS`).
        """
        return self.features_and_station(state, station_hint, window)[0]

    def features_and_station(
        self, state: Tensor, station_hint: Tensor | None = None, window: float = 20.0
    ) -> tuple[Tensor, Tensor]:
        """:meth:`features` and the ``(N,)`` stations in ``[0, length)`` of the projections."""
        if state.ndim != 2 or state.shape[1] < layout.SIN_HEADING + 1:
            raise ValueError(f"expected car states of shape (N, {layout.STATE_DIM}), got {tuple(state.shape)}")
        tr = self.tensors(state.dtype, state.device)
        segment, t, d_center = self.project(state[:, : layout.Y + 1], station_hint, window)

        def lerp(name: str) -> Tensor:
            return tr[name][segment] + t * (tr[f"{name}_next"][segment] - tr[name][segment])

        psi = lerp("heading")
        half = lerp("half_width")
        kappa = lerp("curvature")
        c, s = state[:, layout.COS_HEADING], state[:, layout.SIN_HEADING]
        cp, sp = torch.cos(psi), torch.sin(psi)
        station = tr["station"][segment] + t * tr["seg_length"][segment]
        ahead = station[:, None] + tr["lookahead"][None, :]
        laps = torch.floor(ahead / self.length)
        rem = ahead - laps * self.length
        j = (torch.searchsorted(tr["station"], rem.contiguous(), right=True) - 1).clamp(0, tr["station"].shape[0] - 1)
        tau = (rem - tr["station"][j]) / tr["seg_length"][j]
        psi_ahead = tr["heading"][j] + tau * (tr["heading_next"][j] - tr["heading"][j]) + laps * self.winding
        columns = [d_center, half, s * cp - c * sp, c * cp + s * sp, kappa]
        return torch.cat([torch.stack(columns, dim=1), psi_ahead - psi[:, None]], dim=1), station

    def observe(self, state: Tensor, station_hint: Tensor | None = None, window: float = 20.0) -> Tensor:
        """``(N, STATE_DIM)`` car states -> ``(N, OBS_DIM)`` observations (state, then features)."""
        return torch.cat([state[:, : layout.STATE_DIM], self.features(state, station_hint, window)], dim=1)

    def __repr__(self) -> str:
        return f"Track(length={self.length:.1f} m, vertices={self.points.shape[0]}, edges={len(self.edge_names)})"
