"""The first runnable task: Pendulum-v1 with a torque (energy) add-on and exact dynamics."""

from __future__ import annotations

import numpy as np

from residual_mppi_gym.dynamics.analytic import PendulumDynamics
from residual_mppi_gym.planner.config import MPPIConfig
from residual_mppi_gym.rewards.pendulum import pendulum_reward, torque_penalty
from residual_mppi_gym.tasks.base import Task

TORQUE_WEIGHT = 2.0

PENDULUM = Task(
    name="pendulum",
    env_id="Pendulum-v1",
    addon_reward=torque_penalty(TORQUE_WEIGHT),
    basic_reward=pendulum_reward,
    basic_weight=1.0,
    # Algorithm 1's control cost, pinned (it was the default when the documented figures were made).
    config=MPPIConfig(
        horizon=10, samples=256, noise_std=0.5, temperature=1.0, prior_weight=1.0, discount=0.9, control_cost="quadratic"
    ),
    prior="pendulum_sac",
    dynamics_factory=PendulumDynamics,
    metric=("mean abs torque", lambda obs, action, next_obs, info: float(np.abs(np.asarray(action)).sum())),
    description=f"swing up and balance (basic) while paying {TORQUE_WEIGHT}·u² for torque (add-on)",
)
