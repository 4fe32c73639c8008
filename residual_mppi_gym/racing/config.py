"""``RacetrackConfig``: every knob of the racing env, validated once."""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass

import numpy as np

#: highway-env classes of the tracks (the ``-v1`` ids: neighbours found through connected lanes).
TRACKS: dict[str, str] = {
    "racetrack": "highway_env.envs.racetrack_env:ConnectedLaneRacetrackEnv",
    "large": "highway_env.envs.racetrack_env:ConnectedLaneRacetrackEnvLarge",
    "oval": "highway_env.envs.racetrack_env:ConnectedLaneRacetrackEnvOval",
}
VEHICLES = ("kinematic", "dynamical", "grip")
STARTS = ("grid", "random")


@dataclass(frozen=True)
class RacetrackConfig:
    """Configuration of :class:`~residual_mppi_gym.racing.env.RacetrackEnv`.

    Attributes:
        track: ``"racetrack"`` (highway-env's ``racetrack-v1``, 361 m, 2 lanes: the default),
            ``"large"`` (``racetrack-large-v1``, 3 lanes) or ``"oval"`` (``racetrack-oval-v1``).
        vehicle: ``"kinematic"`` (highway-env's kinematic bicycle), ``"dynamical"`` (its dynamic
            bicycle with saturating tyres, see :class:`~residual_mppi_gym.racing.vehicles.DynamicCar`)
            or ``"grip"`` (the kinematic bicycle in a friction circle of radius ``grip``, see
            :class:`~residual_mppi_gym.racing.vehicles.GripCar`: corners need braking).
        policy_frequency: Actions per second [Hz].
        simulation_frequency: Integration steps per second [Hz]; a multiple of ``policy_frequency``.
        laps: The episode is truncated once this many laps are completed.
        runoff: Width of the run-off strip beyond each track edge [m]: the episode terminates
            once the car's centre is further than ``half_width + runoff`` from the centre line.
            ``inf`` never terminates off course.
        opponent: Add one highway-env IDM car ahead (and three observation columns).
        opponent_speed: The opponent's target speed [m/s].
        opponent_gap: How far ahead of the ego car the opponent starts, along the track [m].
        start: ``"grid"``: on the centre line at the lap line, along the track; ``"random"``:
            anywhere along the loop, up to ``half_width − 1.5`` m off centre, heading ±0.2 rad.
        start_speed: Initial speed [m/s], or a ``(low, high)`` range sampled uniformly.
        action_cost: Weight of ``−‖a‖²`` (actions in [-1, 1]) in the reward.
        max_acceleration: Throttle ±1 maps to ± this [m/s²] (highway-env: 5).
        max_steering: Steering ±1 maps to ± this front-wheel angle [rad] (highway-env: π/4).
        grip: The dynamical car's largest lateral acceleration, the grip car's largest combined
            acceleration [m/s²].
        search_window: Half-size of the projection window around the last match [m]; at least
            twice the distance covered in one policy step at top speed. ``None``:
            ``max(20, 2·40/policy_frequency + 4)`` (20 m at 5 Hz).
    """

    track: str = "racetrack"
    vehicle: str = "kinematic"
    policy_frequency: float = 5.0
    simulation_frequency: float = 15.0
    laps: int = 3
    runoff: float = 3.0
    opponent: bool = False
    opponent_speed: float = 15.0
    opponent_gap: float = 40.0
    start: str = "grid"
    start_speed: float | tuple[float, float] = 10.0
    action_cost: float = 0.05
    max_acceleration: float = 5.0
    max_steering: float = math.pi / 4
    grip: float = 30.0
    search_window: float | None = None

    def __post_init__(self) -> None:
        def choice(name: str, options: tuple[str, ...]) -> None:
            if getattr(self, name) not in options:
                raise ValueError(f"{name} must be one of {options}, got {getattr(self, name)!r}")

        def positive(name: str, allow_zero: bool = False, allow_inf: bool = False) -> None:
            value = getattr(self, name)
            real = isinstance(value, numbers.Real) and not isinstance(value, bool)
            ok = real and not math.isnan(value) and (value >= 0 if allow_zero else value > 0)
            if not ok or (math.isinf(value) and not allow_inf):
                kind = "non-negative" if allow_zero else "positive"
                raise ValueError(f"{name} must be a {kind}{'' if allow_inf else ' finite'} number, got {value!r}")

        if not isinstance(self.opponent, bool | np.bool_):
            raise ValueError(f"opponent must be True or False, got {self.opponent!r}")
        choice("track", tuple(TRACKS))
        choice("vehicle", VEHICLES)
        choice("start", STARTS)
        for name in ("policy_frequency", "simulation_frequency", "opponent_gap", "max_acceleration", "max_steering"):
            positive(name)
        positive("grip")
        positive("opponent_speed", allow_zero=True)
        positive("action_cost", allow_zero=True)
        positive("runoff", allow_zero=True, allow_inf=True)
        ratio = self.simulation_frequency / self.policy_frequency
        if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
            raise ValueError(
                "simulation_frequency must be a whole multiple of policy_frequency, got "
                f"{self.simulation_frequency} and {self.policy_frequency}"
            )
        if not isinstance(self.laps, numbers.Integral) or isinstance(self.laps, bool) or self.laps < 1:
            raise ValueError(f"laps must be an integer >= 1, got {self.laps!r}")
        object.__setattr__(self, "laps", int(self.laps))
        low, high = self.speed_range
        if not isinstance(self.start_speed, numbers.Real):
            object.__setattr__(self, "start_speed", (low, high))
        if not (math.isfinite(low) and math.isfinite(high) and 0 <= low <= high <= 40.0):
            raise ValueError(f"start_speed must be a speed or (low, high) range within [0, 40] m/s, got {self.start_speed!r}")
        reach = 40.0 / self.policy_frequency
        if self.search_window is None:
            object.__setattr__(self, "search_window", max(20.0, 2 * reach + 4.0))
        if not isinstance(self.search_window, numbers.Real) or self.search_window < 2 * reach:
            raise ValueError(
                f"search_window must be at least twice the distance of one policy step at 40 m/s ({2 * reach:.1f} m), "
                f"got {self.search_window}"
            )

    @property
    def window(self) -> float:
        """:attr:`search_window` as filled in by validation (a ``None`` given becomes its default) [m]."""
        if self.search_window is None:  # never after __post_init__; tells the type checker so
            raise RuntimeError("RacetrackConfig.search_window was not filled in")
        return float(self.search_window)

    @property
    def frames(self) -> int:
        """Simulation sub-steps per policy step."""
        return round(self.simulation_frequency / self.policy_frequency)

    @property
    def speed_range(self) -> tuple[float, float]:
        """``start_speed`` as a ``(low, high)`` range."""
        if isinstance(self.start_speed, (float, numbers.Real)):  # float: tells the type checker what is left
            return float(self.start_speed), float(self.start_speed)
        try:
            low, high = self.start_speed
        except (TypeError, ValueError):
            raise ValueError(f"start_speed must be a number or a (low, high) pair, got {self.start_speed!r}") from None
        return float(low), float(high)
