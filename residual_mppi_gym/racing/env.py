"""``RacetrackEnv``: a fast racing task on highway-env's racetrack, with a compact observation.

highway-env's racetrack-v1 supplies the road, the vehicle models, the optional IDM opponent and
the renderer; this env drives them itself, so none of highway-env's per-step observation,
reward or lane search runs (see :mod:`~residual_mppi_gym.racing.vehicles`).

* **Action** ``Box(-1, 1, (2,))``: throttle (±``max_acceleration``) and steering
  (±``max_steering``), clipped.
* **Observation**: the car's dynamic state and map features, see
  :mod:`~residual_mppi_gym.racing.layout`; ``track.observe(car_state)`` rebuilds it.
* **Reward**: progress along the centre line [m] minus ``action_cost·‖a‖²``; no penalty for
  leaving the course, so a racing policy cuts corners as far as the run-off strip allows.
* **Termination**: the car's centre beyond ``half_width + runoff``, or a collision.
  **Truncation**: ``laps`` laps completed (the race is over, the MDP is not: a learner should
  bootstrap there, as at the registered ``max_episode_steps``).
* **Laps** are counted from the start position: lap ``k`` ends when the progress since reset
  first reaches ``k·length``; the crossing time is interpolated within the policy step.
"""

from __future__ import annotations

import importlib
import math
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from residual_mppi_gym.racing import layout
from residual_mppi_gym.racing.config import TRACKS, RacetrackConfig
from residual_mppi_gym.racing.track import Track
from residual_mppi_gym.racing.vehicles import DynamicCar, GripCar, KinematicCar, LoopIDMVehicle

_TRACKS: dict[str, Track] = {}
#: Bound of the observation entries that have no natural one (positions, speeds, distances).
_BOUND = 1e4


def _highway_env(path: str, config: dict[str, Any], render_mode: str | None) -> Any:
    module, name = path.split(":")
    return getattr(importlib.import_module(module), name)(config=config, render_mode=render_mode)


def get_track(name: str = "racetrack") -> Track:
    """The known map of a track (``RacetrackConfig.track``), built once per process.

    Example:
        >>> get_track().length > 350
        True
    """
    if name not in TRACKS:
        raise ValueError(f"track must be one of {tuple(TRACKS)}, got {name!r}")
    if name not in _TRACKS:
        highway = _highway_env(TRACKS[name], {"observation": {"type": "Kinematics"}, "other_vehicles": 0}, None)
        _TRACKS[name] = Track.from_road(highway.road.network)
        highway.close()
    return _TRACKS[name]


def _number(value: float) -> float | int:
    return int(value) if float(value).is_integer() else float(value)


class RacetrackEnv(gym.Env):
    """Time-trial racing on highway-env's racetrack with throttle and steering.

    Args:
        render_mode: ``None`` or ``"rgb_array"`` (highway-env's top view).
        **kwargs: Fields of :class:`~residual_mppi_gym.racing.config.RacetrackConfig`.

    Attributes:
        config: The validated configuration.
        track: The known map (:class:`~residual_mppi_gym.racing.track.Track`).
        lap_times: Times [s] of the laps completed since reset.
        lap_off_course_steps: Off-course policy steps in each completed lap.

    Example:
        >>> env = RacetrackEnv()
        >>> obs, info = env.reset(seed=0)
        >>> obs.shape, round(info["half_width"], 1)
        ((19,), 5.0)
    """

    # gymnasium's Env.metadata: an instance attribute (as gymnasium declares it), __init__ sets this env's render_fps.
    metadata: dict[str, Any] = {"render_modes": ["rgb_array"], "render_fps": 5}  # noqa: RUF012

    def __init__(self, render_mode: str | None = None, **kwargs: Any) -> None:
        self.config = cfg = RacetrackConfig(**kwargs)
        if render_mode not in (None, *self.metadata["render_modes"]):
            raise ValueError(f"render_mode must be None or one of {self.metadata['render_modes']}, got {render_mode!r}")
        self.render_mode = render_mode
        self.metadata = {**self.metadata, "render_fps": _number(cfg.policy_frequency)}
        self._highway = _highway_env(
            TRACKS[cfg.track],
            {
                "observation": {"type": "Kinematics"},
                "action": {"type": "ContinuousAction", "longitudinal": True, "lateral": True},
                "other_vehicles": 0,
                "simulation_frequency": _number(cfg.simulation_frequency),
                "policy_frequency": _number(cfg.policy_frequency),
                "terminate_off_road": False,
            },
            render_mode,
        )
        self.road = self._highway.road
        if cfg.track not in _TRACKS:
            _TRACKS[cfg.track] = Track.from_road(self.road.network)
        self.track = get_track(cfg.track)
        size = layout.OBS_DIM + (len(layout.OPPONENT_COLUMNS) if cfg.opponent else 0)
        high = np.full(size, _BOUND, dtype=np.float32)
        unit = [layout.COS_HEADING, layout.SIN_HEADING, layout.PREV_THROTTLE, layout.PREV_STEERING]
        high[unit] = 1.0
        self.observation_space = spaces.Box(-high, high, dtype=np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, (2,), np.float32)
        self._scale = np.array([cfg.max_acceleration, cfg.max_steering])
        self._dt = 1.0 / cfg.simulation_frequency
        self.car: KinematicCar | DynamicCar | None = None
        self.opponent: Any = None
        self.lap_times: list[float] = []
        self.lap_off_course_steps: list[int] = []

    # ------------------------------------------------------------------ state
    def car_state(self) -> np.ndarray:
        """``(STATE_DIM,)`` float64 dynamic state of the car (:data:`layout.STATE_COLUMNS`)."""
        car = self._driven()
        lateral, yaw_rate = car.body_rates()
        return np.array(
            [
                car.position[0],
                car.position[1],
                math.cos(car.heading),
                math.sin(car.heading),
                car.speed,
                lateral,
                yaw_rate,
                self._prev_action[0],
                self._prev_action[1],
            ]
        )

    def _driven(self) -> KinematicCar | DynamicCar:
        """The car, placed by ``reset``."""
        if self.car is None:
            raise RuntimeError("call reset() before stepping or reading the car")
        return self.car

    @property
    def progress(self) -> float:
        """Distance along the centre line since reset [m] (negative when driven backwards)."""
        return self._progress

    @property
    def station(self) -> float:
        """The car's station on the centre line [m], in ``[0, length)``; 0 is the lap line."""
        return self._station

    def _make_car(self, position: np.ndarray, heading: float, speed: float) -> KinematicCar | DynamicCar:
        if self.config.vehicle == "dynamical":
            return DynamicCar(self.road, position, heading, speed, grip=self.config.grip)
        if self.config.vehicle == "grip":
            return GripCar(self.road, position, heading, speed, grip=self.config.grip)
        return KinematicCar(self.road, position, heading, speed)

    def _spawn_opponent(self, station: float, rng: np.random.Generator) -> Any:
        track = self.track
        side = float(rng.choice([-1.0, 1.0])) * 0.5 * track.lane_width  # a lane next to the centre line
        position, _ = track.pose_at(station, side)
        segment, _, d_center = track.locate(position)
        lane_index = self._lane_index(segment, d_center, track.half_width[segment])
        lane = self.road.network.get_lane(lane_index)
        longitudinal, _ = lane.local_coordinates(position)
        speed = self.config.opponent_speed
        vehicle = LoopIDMVehicle.make_on_lane(self.road, lane_index, longitudinal=longitudinal, speed=speed)
        vehicle.target_speed = speed
        return vehicle

    def _lane_index(self, segment: int, d_center: float, half_width: float) -> tuple[str, str, int]:
        track, edges, lane_sign = self.track, self.track.edges, self.track.lane_sign
        if edges is None or lane_sign is None:  # a Track from highway-env's road (Track.from_road) has both
            raise ValueError("the track has no highway-env lanes (edges, lane_sign): build it with Track.from_road")
        u, v = track.edge_names[edges[segment]]
        count = len(self.road.network.graph[u][v])
        lane = int(np.clip(math.floor((lane_sign[segment] * d_center + half_width) / track.lane_width), 0, count - 1))
        return u, v, lane

    # ------------------------------------------------------------------ gym API
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        """Place the car (see ``RacetrackConfig.start``) and, if configured, the opponent."""
        super().reset(seed=seed, options=options)
        cfg, track, rng = self.config, self.track, self.np_random
        self.road.vehicles = []
        self.road.np_random = rng
        if cfg.start == "grid":
            station, lateral, dheading = 0.0, 0.0, 0.0
        else:
            station = float(rng.uniform(0.0, track.length))
            half = float(np.interp(station, track.station, track.half_width))
            lateral = float(rng.uniform(-1.0, 1.0)) * max(half - 1.5, 0.0)
            dheading = float(rng.uniform(-0.2, 0.2))
        low, high = cfg.speed_range
        speed = float(rng.uniform(low, high)) if high > low else low
        position, heading = track.pose_at(station, lateral)
        self.car = car = self._make_car(position, heading + dheading, speed)
        self.road.vehicles.append(car)
        self._highway.controlled_vehicles = [car]
        self.opponent = None
        if cfg.opponent:
            self.opponent = self._spawn_opponent(station + cfg.opponent_gap, rng)
            self.road.vehicles.append(self.opponent)
            self._opponent_segment = track.locate(self.opponent.position)[0]
        self._segment, self._t, self._d_center = track.locate(car.position)
        self._station = track.station_of(self._segment, self._t)
        self._progress = 0.0
        self._time = 0.0
        self._lap_start = 0.0
        self._lap_off = 0
        self.laps_completed = 0
        self.lap_times, self.lap_off_course_steps = [], []
        self._prev_action = np.zeros(2)
        self._fast = len(self.road.vehicles) == 1 and not self.road.objects
        obs = self._observe()
        return obs, self._info(obs)

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Apply ``action`` for ``simulation_frequency / policy_frequency`` sub-steps."""
        if self.car is None:
            raise RuntimeError("call reset() before step()")
        a = np.asarray(action, dtype=np.float64).reshape(-1)
        if a.shape != (2,) or not np.all(np.isfinite(a)):
            raise ValueError(f"expected a finite action of shape (2,) (throttle, steering), got {np.asarray(action)!r}")
        a = np.clip(a, -1.0, 1.0)
        cfg, track, car = self.config, self.track, self.car
        command = a * self._scale
        car.action = {"acceleration": float(command[0]), "steering": float(command[1])}
        for _ in range(cfg.frames):
            if self._fast:
                car.step(self._dt)
            else:
                self.road.act()
                self.road.step(self._dt)
        self._prev_action = a
        self._segment, self._t, self._d_center = track.locate(car.position, self._segment, cfg.window)
        station = track.station_of(self._segment, self._t)
        delta = (station - self._station + 0.5 * track.length) % track.length - 0.5 * track.length
        self._station = station
        before, self._progress = self._progress, self._progress + delta
        start_time, self._time = self._time, self._time + 1.0 / cfg.policy_frequency
        obs = self._observe()
        half_width = float(obs[layout.HALF_WIDTH])
        off_course = abs(self._d_center) > half_width
        self._lap_off += int(off_course)
        finished: list[tuple[float, int]] = []
        target = (self.laps_completed + 1) * track.length
        while self._progress >= target:
            crossing = start_time + (target - before) / (self._progress - before) / cfg.policy_frequency
            finished.append((crossing - self._lap_start, self._lap_off))
            self._lap_start, self._lap_off = crossing, 0
            self.laps_completed += 1
            target += track.length
        info = self._info(obs)
        for lap_time, off in finished:
            self.lap_times.append(lap_time)
            self.lap_off_course_steps.append(off)
            info["lap_time"], info["lap_off_course_steps"] = lap_time, off
        if self.opponent is not None or self.render_mode is not None:
            car.lane_index = self._lane_index(self._segment, self._d_center, half_width)
            car.lane = self.road.network.get_lane(car.lane_index)
        reward = delta - cfg.action_cost * float(a @ a)
        beyond = abs(self._d_center) > half_width + cfg.runoff
        terminated = bool(beyond or car.crashed)
        truncated = bool(self.laps_completed >= cfg.laps and not terminated)
        return obs, float(reward), terminated, truncated, info

    def _observe(self) -> np.ndarray:
        state = self.car_state()
        parts = [state, self.track.features_at(state, self._segment, self._t, self._d_center)]
        if self.opponent is not None:
            track, opponent = self.track, self.opponent
            self._opponent_segment, t, d = track.locate(opponent.position, self._opponent_segment, self.config.window)
            station = track.station_of(self._opponent_segment, t)
            gap = (station - self._station + 0.5 * track.length) % track.length - 0.5 * track.length
            parts.append(np.array([gap, d, opponent.speed]))
        return np.concatenate(parts).astype(np.float32)

    def _info(self, obs: np.ndarray) -> dict[str, Any]:
        half_width, car = float(obs[layout.HALF_WIDTH]), self._driven()
        return {
            "lap_progress": self._progress / self.track.length - self.laps_completed,
            "progress": self._progress,
            "station": self._station,
            "laps_completed": self.laps_completed,
            "off_course": bool(abs(self._d_center) > half_width),
            "d_center": self._d_center,
            "half_width": half_width,
            "position": car.position.copy(),
            "heading": float((car.heading + math.pi) % (2 * math.pi) - math.pi),
            "speed": float(car.speed),
            "time": self._time,
            "crashed": bool(car.crashed),
        }

    def render(self) -> np.ndarray | None:
        """highway-env's top view as an ``(H, W, 3)`` array (``render_mode="rgb_array"``)."""
        if self.render_mode is None:
            gym.logger.warn('RacetrackEnv.render() needs render_mode="rgb_array" at construction')
            return None
        frame: np.ndarray | None = self._highway.render()
        return frame

    def close(self) -> None:
        """Close highway-env's viewer."""
        self._highway.close()
