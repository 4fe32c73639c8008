"""The racing task (Sec. 5, Table 2, Appendix E): make a corner-cutting champion stay on course.

GT Sophy in Gran Turismo Sport becomes highway-env's racetrack
(:class:`~residual_mppi_gym.racing.env.RacetrackEnv`, 3 m of run-off beyond each edge,
3 laps from the grid, starting at 8–12 m/s: drawn by the reset seed, so that the deterministic
prior's episodes differ from seed to seed) and a PPO "champion" trained here for progress with no
off-course penalty (``racetrack_ppo``), which hugs the inside of the curves off the tarmac.

=================  ===========================================================================
basic ``r``        progress along the centre line [m] − 0.05·‖a‖² (:class:`~residual_mppi_gym.racing.rewards.ProgressReward`)
add-on ``r_R``     ``−100·ReLU(d_center² − d_map²)`` (:class:`~residual_mppi_gym.racing.rewards.OffCoursePenalty`;
                   the paper's weight is 10⁶, see that module for why 100 here)
metric             fraction of steps off course; per lap: flying-lap time and off-course steps
planning           the paper's GTS row: T=15, K=500, λ=0.5, ω′=3, γ=0.8, top ratio 0.048, and its
                   "noise std." 0.035 read as the variance σ² (σ = √0.035 ≈ 0.187 in the [-1, 1]
                   action units), as the authors' released code reads that column and as every
                   other task here does
models             ``simulator``: the exact :class:`~residual_mppi_gym.racing.model.KinematicCarModel`;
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
import functools
import math
from typing import Any

import gymnasium as gym

from residual_mppi_gym.planner.config import MPPIConfig
from residual_mppi_gym.racing.rewards import OffCoursePenalty, ProgressReward
from residual_mppi_gym.tasks.base import Task, shipped_model

ENV_ID = "residual_mppi_gym.envs:Racetrack-v0"
#: The task's env: highway-env's racetrack-v1, 3 m run-off, 3 laps from the grid at 8–12 m/s.
ENV_KWARGS: dict[str, Any] = {"runoff": 3.0, "laps": 3, "start_speed": (8.0, 12.0)}
#: Name of the learned split-state model (``assets/dynamics/<name>/model.pt``).
LEARNED_MODEL = "racetrack_split"


#: The grip-limited variant's car: the kinematic bicycle in a friction circle of this radius [m/s²]
#: (:class:`~residual_mppi_gym.racing.vehicles.GripCar`), about a tenth of what the kinematic prior asks for in corners.
GRIP = 30.0
#: Name of the grip-limited variant's learned split-state model.
GRIP_LEARNED_MODEL = "racetrack_grip_split"


def _learned_model(name: str = LEARNED_MODEL) -> Any:
    return shipped_model(
        name,
        "the racetrack's learned split-state model",
        "plan with the exact simulator meanwhile (--dynamics simulator, or the residual-sim method)",
    )


def _off_course(obs: Any, action: Any, next_obs: Any, info: dict[str, Any]) -> float:
    return float(info["off_course"])


@dataclasses.dataclass(frozen=True)
class RacetrackTask(Task):
    """A :class:`~residual_mppi_gym.tasks.Task` whose true simulator is the exact kinematic car model."""

    def simulator(self, env: gym.Env) -> Any:
        """The exact :class:`~residual_mppi_gym.racing.model.KinematicCarModel` of ``env`` (its friction circle for a grip car).

        Raises:
            TypeError: if ``env`` is not a kinematic or grip :class:`RacetrackEnv` without an
                opponent (the model has no opponent, and is only approximate for the dynamical car).
        """
        from residual_mppi_gym.racing.env import RacetrackEnv
        from residual_mppi_gym.racing.model import KinematicCarModel

        base = env.unwrapped
        if not isinstance(base, RacetrackEnv):
            raise TypeError(f"expected a RacetrackEnv (or a wrapper of one), got {type(base).__name__}")
        if base.config.vehicle not in ("kinematic", "grip") or base.config.opponent:
            raise TypeError(
                "KinematicCarModel is exact only for vehicle='kinematic' or 'grip' without an opponent, got "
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
        control_cost="quadratic",  # Algorithm 1's, as the paper plans (pinned: the package default is "none")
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

#: The grip-limited variant (issue 17): the same problem on the friction-circle car, where a fast corner runs wide,
#: so the prior (``racetrack_grip_ppo``, trained on that car) brakes for corners and on-course samples are slower ones.
RACETRACK_GRIP = dataclasses.replace(
    RACETRACK,
    name="racetrack-grip",
    env_kwargs={**ENV_KWARGS, "vehicle": "grip", "grip": GRIP},
    prior="racetrack_grip_ppo",
    dynamics_factory=functools.partial(_learned_model, GRIP_LEARNED_MODEL),
    description=(
        f"the racetrack task on a grip-limited car (friction circle {GRIP:g} m/s²: corners need braking): race 3 laps as "
        "fast as its prior while staying on the tarmac"
    ),
)
