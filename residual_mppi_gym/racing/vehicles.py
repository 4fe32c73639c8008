"""The ego car: highway-env's vehicle models without their per-sub-step lane search.

``Vehicle.on_state_update`` searches every lane of the road after each 15 Hz sub-step (~60% of
a step's time). The ego cars here skip it; the env sets ``lane_index`` from its own
projection once per policy step (what highway-env's opponents and renderer read).

Two models:

* :class:`KinematicCar`: highway-env's kinematic bicycle (no grip limit: full lock gives a
  ~5.6 m radius at any speed).
* :class:`GripCar`: the kinematic bicycle inside a friction circle: the tyres give at most
  ``grip`` m/s² of combined lateral and longitudinal acceleration, so a corner taken too fast
  runs wide (the car turns less than steered) and cornering needs braking. Its state is the
  kinematic car's, so the observation stays Markov and the exact batched model is
  :class:`~residual_mppi_gym.racing.model.KinematicCarModel` with ``grip``.
* :class:`DynamicCar`: highway-env's dynamic bicycle (``BicycleVehicle``) with each axle's
  lateral tyre force saturated at ``±grip·m/2``; without a limit its linear tyres let a car
  slide sideways at any speed. Meant for a sim-to-sim shift of a policy trained on the
  kinematic car.

The opponent, :class:`LoopIDMVehicle`, is highway-env's IDM car whose lane search looks at the
lanes of its current and next edge only (the same answer on a loop, ~4× cheaper).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from highway_env.vehicle.behavior import IDMVehicle
from highway_env.vehicle.dynamics import BicycleVehicle
from highway_env.vehicle.kinematics import Vehicle


class KinematicCar(Vehicle):  # type: ignore[misc]  # highway-env ships no type information
    """highway-env's kinematic ``Vehicle`` whose lane is set by the env, not searched."""

    def on_state_update(self) -> None:  # noqa: D102
        pass

    def body_rates(self) -> tuple[float, float]:
        """``(lateral_speed, yaw_rate)`` implied by the current steering: ``v·sin β``, ``v·sin β/(L/2)``."""
        beta = math.atan(0.5 * math.tan(float(self.action["steering"])))
        lateral = self.speed * math.sin(beta)
        return float(lateral), float(lateral / (self.LENGTH / 2))


def friction_circle(speed: float, steering: float, acceleration: float, grip: float, length: float) -> tuple[float, float]:
    """The slip angle and acceleration a kinematic bicycle gets inside a friction circle of radius ``grip``.

    The bicycle asks for a lateral acceleration ``a_lat = v·ω = 2·v²·sin β/L`` (``β = atan(tan δ/2)``)
    and a longitudinal one ``a``; where ``√(a_lat² + a²) > grip`` both are scaled by
    ``grip/√(a_lat² + a²)`` (the tyre force keeps its direction), so ``sin β`` shrinks: the car
    turns less than steered (understeer) and brakes or accelerates less.

    Args:
        speed: Speed ``v`` [m/s].
        steering: Front-wheel angle ``δ`` [rad].
        acceleration: Asked-for longitudinal acceleration [m/s²].
        grip: The friction circle's radius [m/s²].
        length: The car's length ``L`` [m].

    Returns:
        ``(β, acceleration)`` as driven.
    """
    beta = math.atan(0.5 * math.tan(steering))
    lateral = 2.0 * speed * speed * math.sin(beta) / length
    total = math.hypot(lateral, acceleration)
    if total <= grip:
        return beta, acceleration
    scale = grip / total
    return math.asin(math.sin(beta) * scale), acceleration * scale


class GripCar(KinematicCar):
    """The kinematic bicycle with a friction circle (:func:`friction_circle`), stepped like highway-env's.

    Args:
        road: The road.
        position: ``(2,)`` position [m].
        heading: Heading [rad].
        speed: Speed [m/s].
        grip: The friction circle's radius [m/s²].
    """

    def __init__(self, road: Any, position: Any, heading: float = 0.0, speed: float = 0.0, grip: float = 30.0) -> None:
        super().__init__(road, position, heading, speed)
        self.grip = float(grip)

    def _driven(self) -> tuple[float, float]:
        return friction_circle(
            float(self.speed), float(self.action["steering"]), float(self.action["acceleration"]), self.grip, self.LENGTH
        )

    def step(self, dt: float) -> None:
        """``Vehicle.step`` (its speed limit and integration order) with :func:`friction_circle`'s β and acceleration."""
        self.clip_actions()
        beta, acceleration = self._driven()
        self.position += self.speed * np.array([math.cos(self.heading + beta), math.sin(self.heading + beta)]) * dt
        impact: np.ndarray | None = getattr(self, "impact", None)  # highway-env's (untyped) collision response
        if impact is not None:  # an opponent's, as Vehicle.step applies it
            self.position += impact
            self.crashed = True
            self.impact = None
        self.heading += self.speed * math.sin(beta) / (self.LENGTH / 2) * dt
        self.speed += acceleration * dt
        self.on_state_update()

    def body_rates(self) -> tuple[float, float]:
        """``(lateral_speed, yaw_rate)`` of the slip angle the friction circle allows now."""
        self.clip_actions()
        beta, _ = self._driven()
        lateral = self.speed * math.sin(beta)
        return float(lateral), float(lateral / (self.LENGTH / 2))


class DynamicCar(BicycleVehicle):  # type: ignore[misc]  # highway-env ships no type information
    """highway-env's ``BicycleVehicle`` with saturating lateral tyre forces.

    Args:
        road: The road.
        position: ``(2,)`` position [m].
        heading: Heading [rad].
        speed: Longitudinal speed [m/s].
        grip: Largest lateral acceleration the tyres can give [m/s²] (each axle ``grip·m/2``).
    """

    def __init__(self, road: Any, position: Any, heading: float = 0.0, speed: float = 0.0, grip: float = 30.0) -> None:
        super().__init__(road, position, heading, speed)
        self.grip = float(grip)

    def on_state_update(self) -> None:  # noqa: D102
        pass

    def body_rates(self) -> tuple[float, float]:
        """``(lateral_speed, yaw_rate)`` of the bicycle state."""
        return float(self.lateral_speed), float(self.yaw_rate)

    def derivative_func(self, time: float, state: np.ndarray, **kwargs: Any) -> np.ndarray:
        """highway-env's (Rajamani, ch. 2) bicycle derivative with each tyre force clipped to ``±grip·m/2``."""
        del time
        heading, speed, lateral_speed, yaw_rate = state[2:, 0]
        delta_f = self.action["steering"]
        theta_vf = np.arctan2(lateral_speed + self.LENGTH_A * yaw_rate, speed)
        theta_vr = np.arctan2(lateral_speed - self.LENGTH_B * yaw_rate, speed)
        limit = 0.5 * self.grip * self.MASS
        f_yf = np.clip(2 * self.FRICTION_FRONT * (delta_f - theta_vf), -limit, limit)
        f_yr = np.clip(2 * self.FRICTION_REAR * (0.0 - theta_vr), -limit, limit)
        if abs(speed) < 1:  # highway-env's low-speed damping of lateral speed and yaw rate
            f_yf = -self.MASS * lateral_speed - self.INERTIA_Z / self.LENGTH_A * yaw_rate
            f_yr = -self.MASS * lateral_speed + self.INERTIA_Z / self.LENGTH_A * yaw_rate
        d_lateral_speed = (f_yf + f_yr) / self.MASS - yaw_rate * speed
        d_yaw_rate = (self.LENGTH_A * f_yf - self.LENGTH_B * f_yr) / self.INERTIA_Z
        c, s = math.cos(heading), math.sin(heading)
        return np.array(
            [
                [c * speed - s * lateral_speed],
                [s * speed + c * lateral_speed],
                [yaw_rate],
                [self.action["acceleration"]],
                [d_lateral_speed],
                [d_yaw_rate],
            ]
        )


class LoopIDMVehicle(IDMVehicle):  # type: ignore[misc]  # highway-env ships no type information
    """highway-env's ``IDMVehicle`` searching its closest lane among the current and next edge's lanes."""

    lane_index: tuple[str, str, int]  # highway-env's LaneIndex (its package carries no types)

    def on_state_update(self) -> None:  # noqa: D102
        if not self.road:
            return
        network = self.road.network
        u, v, _ = self.lane_index
        w = next(iter(network.graph[v]))
        candidates = [(u, v, i) for i in range(len(network.graph[u][v]))]
        candidates += [(v, w, i) for i in range(len(network.graph[v][w]))]
        distances = [network.get_lane(index).distance_with_heading(self.position, self.heading) for index in candidates]
        self.lane_index = candidates[int(np.argmin(distances))]
        self.lane = network.get_lane(self.lane_index)
        if self.road.record_history:
            self.history.appendleft(self.create_from(self))
