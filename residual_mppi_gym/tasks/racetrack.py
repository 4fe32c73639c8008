"""The racing task (Sec. 5, Table 2, Appendix E): make a corner-cutting champion stay on course.

GT Sophy in Gran Turismo Sport becomes highway-env's racetrack
(:class:`~residual_mppi_gym.envs.racetrack.env.RacetrackEnv`, 3 m of run-off beyond each edge,
3 laps from the grid, starting at 8–12 m/s: drawn by the reset seed, so that the deterministic
prior's episodes differ from seed to seed) and a PPO "champion" trained here for progress with no
off-course penalty (``racetrack_ppo``), which hugs the inside of the curves off the tarmac.

=================  ===========================================================================
basic ``r``        progress along the centre line [m] − 0.05·‖a‖² (:class:`ProgressReward`)
add-on ``r_R``     ``−100·ReLU(d_center² − d_map²)`` (:class:`~residual_mppi_gym.rewards.highway.OffCoursePenalty`;
                   the paper's weight is 10⁶, see that module for why 100 here)
metric             fraction of steps off course; per lap: flying-lap time and off-course steps
planning           the paper's GTS row: T=15, K=500, λ=0.5, ω′=3, γ=0.8, top ratio 0.048, and its
                   "noise std." 0.035 read as the variance σ² (σ = √0.035 ≈ 0.187 in the [-1, 1]
                   action units), as the authors' released code reads that column and as every
                   other task here does
models             ``simulator``: the exact :class:`~residual_mppi_gym.envs.racetrack.model.KinematicCarModel`;
                   learned: the split-state model ``racetrack_split`` (shipped separately)
=================  ===========================================================================

The paper's Table 2 is GTS at 10 Hz on Lago Maggiore (~118 s laps); here a lap is ~7–8 s at
5 Hz (~37 steps), so only the relative changes compare: +4.7% lap time and −90% off-course
steps for zero-shot Residual-MPPI, +4.4% and −95% few-shot.

Example:
    >>> from residual_mppi_gym.tasks import get_task
    >>> task = get_task("racetrack")
    >>> task.config.horizon, task.config.samples, round(task.config.noise_std[0], 3), task.config.top_k
    (15, 500, 0.187, 24)
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import gymnasium as gym
import torch

from residual_mppi_gym.envs.racetrack import layout
from residual_mppi_gym.planner.config import MPPIConfig
from residual_mppi_gym.rewards.highway import OffCoursePenalty
from residual_mppi_gym.tasks.base import Task, shipped_model
from residual_mppi_gym.utils.deprecation import moved

Tensor = torch.Tensor

ENV_ID = "residual_mppi_gym.envs:Racetrack-v0"
#: The task's env: highway-env's racetrack-v1, 3 m run-off, 3 laps from the grid at 8–12 m/s.
ENV_KWARGS: dict[str, Any] = {"runoff": 3.0, "laps": 3, "start_speed": (8.0, 12.0)}
#: Name of the learned split-state model (``assets/dynamics/<name>/model.pt``).
LEARNED_MODEL = "racetrack_split"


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
        from residual_mppi_gym.envs.racetrack.env import get_track

        return get_track(self.track_name)

    def stations(self, obs: Tensor, next_obs: Tensor) -> tuple[Tensor, Tensor]:
        """``(N, n)`` observations -> ``(N,)`` stations [m] of ``obs`` and of ``next_obs``."""
        track = self.track
        tr = track.tensors(obs.dtype, obs.device)

        def station(rows: Tensor, hint: Tensor | None) -> Tensor:
            segment, t, _ = track.project(rows[:, layout.X : layout.Y + 1], hint, self.window)
            return tr["station"][segment] + t * tr["seg_length"][segment]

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
        return progress - self.action_cost * (a * a).sum(dim=-1)

    def __repr__(self) -> str:
        return f"ProgressReward(track={self.track_name!r}, action_cost={self.action_cost}, window={self.window})"


def _learned_model() -> Any:
    return shipped_model(
        LEARNED_MODEL,
        "the racetrack's learned split-state model",
        "plan with the exact simulator meanwhile (--dynamics simulator, or the residual-sim method)",
    )


def _off_course(obs: Any, action: Any, next_obs: Any, info: dict[str, Any]) -> float:
    return float(info["off_course"])


@dataclasses.dataclass(frozen=True)
class RacetrackTask(Task):
    """A :class:`~residual_mppi_gym.tasks.Task` whose true simulator is the exact kinematic car model."""

    def simulator(self, env: gym.Env) -> Any:
        """The exact :class:`~residual_mppi_gym.envs.racetrack.model.KinematicCarModel` of ``env``.

        Raises:
            TypeError: if ``env`` is not a kinematic :class:`RacetrackEnv` without an opponent
                (the model has no opponent, and is only approximate for the dynamical car).
        """
        from residual_mppi_gym.envs.racetrack.env import RacetrackEnv
        from residual_mppi_gym.envs.racetrack.model import KinematicCarModel

        base = env.unwrapped
        if not isinstance(base, RacetrackEnv):
            raise TypeError(f"expected a RacetrackEnv (or a wrapper of one), got {type(base).__name__}")
        if base.config.vehicle != "kinematic" or base.config.opponent:
            raise TypeError(
                "KinematicCarModel is exact only for vehicle='kinematic' without an opponent, got "
                f"vehicle={base.config.vehicle!r}, opponent={base.config.opponent}"
            )
        return KinematicCarModel.from_env(env)


RACETRACK = RacetrackTask(
    name="racetrack",
    env_id=ENV_ID,
    addon_reward=OffCoursePenalty(100.0),
    basic_reward=ProgressReward(),
    basic_weight=1.0,
    config=MPPIConfig(
        horizon=15,
        samples=500,
        noise_std=math.sqrt(0.035),
        temperature=0.5,
        prior_weight=3.0,
        discount=0.8,
        top_ratio=0.048,
    ),
    prior="racetrack_ppo",
    dynamics_factory=_learned_model,
    metric=("off-course/step", _off_course),
    env_kwargs=dict(ENV_KWARGS),
    description=(
        "race 3 laps as fast as the corner-cutting prior (basic: progress) while staying on the tarmac: "
        "−100·ReLU(d_center² − d_map²) (add-on)"
    ),
    basic_note=(
        "progress from the known map's projection of the observed positions: the env's reward up to float32 rounding "
        "(at most 4e-5 m) while |d_center| < 7.5 m (the track's clearance; the run-off strip ends at 8 m); action cost exact"
    ),
)

# The report hooks moved to eval (a task is only the problem).
__getattr__ = moved(__name__, "residual_mppi_gym.eval.racing", {"LAP_METRICS", "TABLE2", "lap_metrics"})
