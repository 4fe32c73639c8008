"""``KinematicCarModel``: the env's kinematic car and the known map as a batched planning model.

A reference for the split state of the paper's GTS model (Appendix E): the *dynamic state* is
stepped by a model (here highway-env's kinematic bicycle, copied exactly in torch; a learned
MLP can take its place) and the *map features* are computed from it by the known track
(:meth:`~residual_mppi_gym.racing.track.Track.observe`). It follows the
:class:`~residual_mppi_gym.types.StatefulDynamics` protocol. On the kinematic env without an
opponent its observations equal the env's (tested); on ``vehicle="dynamical"`` it is the
mis-specified model of a sim-to-sim shift.

The model state is the car state (:data:`~residual_mppi_gym.racing.layout.STATE_COLUMNS`)
plus one column, the station [m] of the last projection, which keeps the next projection in a
window around it (two parts of racetrack-v1 pass 15 m apart, see ``Track.clearance``).
"""

from __future__ import annotations

import math
from typing import Any

import torch
from highway_env.vehicle.kinematics import Vehicle

from residual_mppi_gym.racing import layout
from residual_mppi_gym.racing.track import Track

Tensor = torch.Tensor


class KinematicCarModel:
    """Batched highway-env kinematic bicycle + map features, ``(N, STATE_DIM + 1)`` states.

    Args:
        track: The known map.
        frames: Integration sub-steps per action (``simulation_frequency / policy_frequency``).
        simulation_frequency: Sub-steps per second [Hz].
        max_acceleration: Throttle ±1 in m/s².
        max_steering: Steering ±1 in rad.
        window: Projection window around the last station [m].
        grip: The friction circle's radius [m/s²] of ``vehicle="grip"``
            (:func:`~residual_mppi_gym.racing.vehicles.friction_circle`); ``None``: no limit.
    """

    def __init__(
        self,
        track: Track,
        frames: int = 3,
        simulation_frequency: float = 15.0,
        max_acceleration: float = 5.0,
        max_steering: float = math.pi / 4,
        window: float = 20.0,
        grip: float | None = None,
    ) -> None:
        if frames < 1 or simulation_frequency <= 0:
            raise ValueError(f"expected frames >= 1 and a positive frequency, got {frames} and {simulation_frequency}")
        if grip is not None and not (math.isfinite(grip) and grip > 0):
            raise ValueError(f"grip must be None or a positive number [m/s²], got {grip!r}")
        self.track, self.frames, self.dt = track, int(frames), 1.0 / float(simulation_frequency)
        self.max_acceleration, self.max_steering, self.window = float(max_acceleration), float(max_steering), float(window)
        self.grip = None if grip is None else float(grip)

    @classmethod
    def from_env(cls, env: Any) -> KinematicCarModel:
        """The model of a :class:`~residual_mppi_gym.racing.env.RacetrackEnv` (or a wrapper of one)."""
        base = env.unwrapped
        cfg = base.config
        grip = cfg.grip if cfg.vehicle == "grip" else None
        return cls(
            base.track, cfg.frames, cfg.simulation_frequency, cfg.max_acceleration, cfg.max_steering, cfg.search_window, grip
        )

    def initial_state(self, obs: Tensor, env: Any | None = None) -> Tensor:
        """``(B, n)`` observations -> ``(B, STATE_DIM + 1)`` states (station from the env, else a global search)."""
        state = obs[:, : layout.STATE_DIM]
        if env is not None:
            station = torch.full((obs.shape[0],), float(env.unwrapped.station), dtype=obs.dtype, device=obs.device)
        else:
            station = self.track.features_and_station(state)[1]
        return torch.cat([state, station[:, None]], dim=1)

    def step(self, state: Tensor, action: Tensor) -> Tensor:
        """``(N, STATE_DIM + 1)`` states, ``(N, 2)`` actions in [-1, 1] -> next states (``Vehicle.step`` × frames)."""
        a = action.clamp(-1.0, 1.0)
        acceleration, steering = a[:, 0] * self.max_acceleration, a[:, 1] * self.max_steering
        x, y, speed = state[:, layout.X], state[:, layout.Y], state[:, layout.SPEED]
        heading = torch.atan2(state[:, layout.SIN_HEADING], state[:, layout.COS_HEADING])
        asked = torch.atan(0.5 * torch.tan(steering))
        beta, sin_beta = asked, torch.sin(asked)
        for _ in range(self.frames):
            # Vehicle.clip_actions: a soft speed limit
            accel = self._speed_limited(acceleration, speed)
            if self.grip is not None:
                beta, accel = self._friction_circle(asked, accel, speed)
                sin_beta = torch.sin(beta)
            x = x + speed * torch.cos(heading + beta) * self.dt
            y = y + speed * torch.sin(heading + beta) * self.dt
            heading = heading + speed * sin_beta / (Vehicle.LENGTH / 2) * self.dt
            speed = speed + accel * self.dt
        if self.grip is not None:  # GripCar.body_rates: the slip angle allowed at the new speed
            sin_beta = torch.sin(self._friction_circle(asked, self._speed_limited(acceleration, speed), speed)[0])
        lateral = speed * sin_beta
        car = torch.stack(
            [x, y, torch.cos(heading), torch.sin(heading), speed, lateral, lateral / (Vehicle.LENGTH / 2), a[:, 0], a[:, 1]],
            dim=1,
        )
        _, station = self.track.features_and_station(car, state[:, layout.STATE_DIM], self.window)
        return torch.cat([car, station[:, None]], dim=1)

    @staticmethod
    def _speed_limited(acceleration: Tensor, speed: Tensor) -> Tensor:
        return torch.where(
            speed > Vehicle.MAX_SPEED,
            torch.minimum(acceleration, Vehicle.MAX_SPEED - speed),
            torch.where(speed < Vehicle.MIN_SPEED, torch.maximum(acceleration, Vehicle.MIN_SPEED - speed), acceleration),
        )

    def _friction_circle(self, beta: Tensor, accel: Tensor, speed: Tensor) -> tuple[Tensor, Tensor]:
        """:func:`~residual_mppi_gym.racing.vehicles.friction_circle`, batched: the driven ``(β, acceleration)``."""
        if self.grip is None:
            return beta, accel
        grip = self.grip
        lateral = 2.0 * speed * speed * torch.sin(beta) / Vehicle.LENGTH
        total = torch.hypot(lateral, accel)
        over = total > grip
        scale = torch.where(over, grip / total.clamp_min(1e-12), torch.ones_like(total))
        return torch.where(over, torch.asin((torch.sin(beta) * scale).clamp(-1.0, 1.0)), beta), accel * scale

    def observe(self, state: Tensor) -> Tensor:
        """``(N, STATE_DIM + 1)`` states -> ``(N, OBS_DIM)`` observations."""
        return self.track.observe(state[:, : layout.STATE_DIM], state[:, layout.STATE_DIM], self.window)

    def __repr__(self) -> str:
        grip = "" if self.grip is None else f", grip={self.grip:g}"
        return f"KinematicCarModel({self.track!r}, frames={self.frames}, dt={self.dt:.4f}{grip})"
