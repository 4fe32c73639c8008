"""The racing task's rewards on the racetrack observation: the paper's off-course add-on, and the env's progress.

:class:`OffCoursePenalty` is the add-on of the paper's GTS experiment (Appendix E);
:class:`ProgressReward` is the env's own reward (centre-line progress) from observations, the
basic reward of the guided, full and valued baselines.

``r_R = −c·ReLU(d_center² − d_map²)``: zero while the car's centre is on the tarmac, about
``−2c·d_map·(|d_center| − d_map)`` just beyond the edge. Both distances are read from the observation
*reached*, ``next_obs`` (see :mod:`residual_mppi_gym.racing.layout`): column 9
``d_center`` (signed distance from the centre line [m]) and column 10 ``half_width``
(``d_map`` [m]).

**The weight.** The paper uses ``c = 10⁶`` for GT Sophy in GTS. Here the default is
``c = 100`` per m²: on this 10 m wide track (``d_map`` = 5 m) a car 0.1 m beyond the edge
(``d² − d_map²`` ≈ 1 m²) pays 100 per step, and 1 m beyond (11 m²) 1,100, against a basic
reward of at most ~8 m of progress per step (40 m/s at 5 Hz) and a planning term
``ω'·log π`` whose spread between the prior's samples is a few tens (``ω'`` = 3). So any
on-course sample outweighs an off-course one, as with the paper's weight, while sums over a
horizon stay well inside float32 precision (at ``10⁶`` a 15-step rollout 3 m into the run-off
reaches ~6·10⁸, where differences below ~50 are lost).
"""

from __future__ import annotations

import math
from typing import Any

import torch

from residual_mppi_gym.racing import layout
from residual_mppi_gym.racing.layout import D_CENTER, HALF_WIDTH
from residual_mppi_gym.utils.registry import REWARD, registered

Tensor = torch.Tensor


@registered(REWARD)
class OffCoursePenalty:
    """``r_R = −c·ReLU(d_center² − d_map²)`` of the observation reached, ``(N, n) -> (N,)``.

    Args:
        weight: ``c`` [1/m²].
        d_center_index: Column of ``d_center`` in the observation.
        half_width_index: Column of ``d_map`` (the track half-width) in the observation.

    Example:
        >>> r = OffCoursePenalty(weight=100.0)
        >>> next_obs = torch.zeros(3, 19)
        >>> next_obs[:, 10] = 5.0
        >>> next_obs[:, 9] = torch.tensor([4.0, -5.0, -6.0])
        >>> r(next_obs, torch.zeros(3, 2), next_obs)
        tensor([    0.,     0., -1100.])
    """

    def __init__(self, weight: float = 100.0, d_center_index: int = D_CENTER, half_width_index: int = HALF_WIDTH) -> None:
        if not weight >= 0:
            raise ValueError(f"weight must be non-negative, got {weight!r}")
        self.weight = float(weight)
        self.d_center_index, self.half_width_index = int(d_center_index), int(half_width_index)

    def __call__(self, obs: Tensor, action: Tensor, next_obs: Tensor) -> Tensor:  # noqa: D102
        d_center = next_obs[:, self.d_center_index]
        d_map = next_obs[:, self.half_width_index]
        return self.weight * torch.clamp(d_map**2 - d_center**2, max=0.0)  # = −c·ReLU(d² − d_map²), no −0

    def __repr__(self) -> str:
        return f"OffCoursePenalty(weight={self.weight})"


#: The racing add-on with the default weight.
OFF_COURSE_PENALTY = OffCoursePenalty()


@registered(REWARD)
class ProgressReward:
    """The env's reward from observations: centre-line progress [m] minus ``action_cost·‖a‖²``.

    ``r = wrap(s(next_obs) − s(obs)) − action_cost·‖clip(a, −1, 1)‖²``, the stations ``s``
    from the known map: ``obs`` is projected onto the whole loop, ``next_obs`` within
    ``window`` metres of ``obs``'s station, as the env projects each step near the last one.

    **How exact.** Equal to the env's reward up to float32 rounding of the observed position
    (at most 4e-5 m over 358 real transitions of the noisy prior, 7e-6 in float64) while
    ``|d_center|`` of ``obs`` stays below the track's clearance (7.5 m on racetrack-v1, where
    the first straight passes 15 m from the arc ``e→f``); only in the outer 0.5 m of the 3 m
    run-off strip there can the whole-loop projection pick the other part of the loop, which
    the env's windowed search does not.
    Cost: ~13 ms for 500 rows on one thread (the whole-loop projection dominates).

    Args:
        track: Name of the track (``RacetrackConfig.track``).
        action_cost: The env's ``action_cost``.
        window: Half-size [m] of the search around ``obs``'s station (the env's ``search_window``).

    Example:
        >>> r = ProgressReward()
        >>> obs = r.track.observe(torch.tensor([[*r.track.points[0], 1.0, 0.0, 10.0, 0, 0, 0, 0]]))
        >>> nxt = obs.clone()
        >>> nxt[:, 0] += 2.0  # the lap line lies on a straight along +x
        >>> round(r(obs, torch.zeros(1, 2), nxt).item(), 3)
        2.0
    """

    def __init__(self, track: str = "racetrack", action_cost: float = 0.05, window: float = 20.0) -> None:
        if not (math.isfinite(action_cost) and action_cost >= 0):
            raise ValueError(f"expected a finite action_cost >= 0, got {action_cost!r}")
        if not window > 0:
            raise ValueError(f"expected a positive window [m], got {window!r}")
        self.track_name, self.action_cost, self.window = track, float(action_cost), float(window)

    @property
    def track(self) -> Any:
        """The known map (built on first use: it loads highway-env)."""
        from residual_mppi_gym.racing.env import get_track

        return get_track(self.track_name)

    def stations(self, obs: Tensor, next_obs: Tensor) -> tuple[Tensor, Tensor]:
        """``(N, n)`` observations -> ``(N,)`` stations [m] of ``obs`` and of ``next_obs``."""
        track = self.track
        tr = track.tensors(obs.dtype, obs.device)

        def station(rows: Tensor, hint: Tensor | None) -> Tensor:
            segment, t, _ = track.project(rows[:, layout.X : layout.Y + 1], hint, self.window)
            stations: Tensor = tr["station"][segment] + t * tr["seg_length"][segment]
            return stations

        before = station(obs, None)
        return before, station(next_obs, before)

    def __call__(self, obs: Tensor, action: Tensor, next_obs: Tensor) -> Tensor:
        """``(N, n), (N, 2), (N, n) -> (N,)`` rewards."""
        if obs.ndim != 2 or obs.shape[1] < layout.OBS_DIM or next_obs.shape != obs.shape:
            raise ValueError(
                f"expected obs and next_obs of shape (N, >= {layout.OBS_DIM}), got {tuple(obs.shape)} and {tuple(next_obs.shape)}"
            )
        before, after = self.stations(obs, next_obs)
        length = self.track.length
        progress = torch.remainder(after - before + 0.5 * length, length) - 0.5 * length
        a = action.clamp(-1.0, 1.0)
        reward: Tensor = progress - self.action_cost * (a * a).sum(dim=-1)
        return reward

    def __repr__(self) -> str:
        return f"ProgressReward(track={self.track_name!r}, action_cost={self.action_cost}, window={self.window})"
