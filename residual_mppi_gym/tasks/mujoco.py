"""The paper's four MuJoCo customization tasks (Sec. 4, Appendix C) on Gymnasium's v5 envs.

============  ===========================  ==========  ==============================
task          add-on ``r_R``               metric      planning row (paper, Table 6)
============  ===========================  ==========  ==============================
halfcheetah   ``−10·|θ_hind leg|``         ``|θ|``     T=2, K=10000, λ=5e-5, ω′=1e-7
hopper        ``10·(z − 1)``               ``z``       T=8, K=10000, λ=1e-5, ω′=2e-7
swimmer       ``−|θ_first rotor|``         ``|θ|``     T=5, K=5000, λ=1e-4, ω′=1e-4
ant           ``Δy/Δt``                    ``v_y``     T=5, K=5000, λ=5e-3, ω′=1e-2
============  ===========================  ==========  ==============================

All use γ=0.9 and the full-task weight ω=1 (the paper's Table 1 totals are basic + add-on).
The planning table's "noise std." column is used as a variance, as the authors' release does
(``noise_std = √value``, see ``docs/algorithm.md``). Ant is the paper's 27-dimensional Ant (no
contact forces in the observation) with the healthy range ``[0.2, ∞)`` it trained and planned
with. The HalfCheetah add-on penalises the back thigh (``obs[2]``), the hind leg the paper
names; the authors' release indexes the front foot instead.

Example:
    >>> from residual_mppi_gym.tasks import get_task
    >>> task = get_task("ant")
    >>> env = task.make_env()
    >>> env.observation_space.shape, task.config.horizon, round(task.config.noise_std[0], 4)
    ((27,), 5, 0.0707)
    >>> env.close()
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any

import numpy as np

from residual_mppi_gym.planner.config import MPPIConfig
from residual_mppi_gym.rewards.mujoco import (
    ANT_REWARD,
    ANT_TERMINATED,
    HALFCHEETAH_REWARD,
    HOPPER_REWARD,
    HOPPER_TERMINATED,
    SWIMMER_REWARD,
    HeightBonus,
    JointAnglePenalty,
    VelocityReward,
)
from residual_mppi_gym.tasks.base import Task

HIND_LEG = 2  # HalfCheetah-v5 obs index of the back thigh angle
FIRST_ROTOR = 1  # Swimmer-v5 obs index of the first rotor angle
HOPPER_Z = 0  # Hopper-v5 obs index of the torso height
HOPPER_ANGLE = 1  # Hopper-v5 obs index of the torso pitch (qpos[2], rad); the env ends an episode outside ±0.2
ANT_VY = 14  # Ant-v5 (27-dim) obs index of the torso y velocity


def _shipped_dynamics(name: str) -> Any:
    from residual_mppi_gym.assets import load_dynamics

    return load_dynamics(name)


def _planning(horizon: int, samples: int, noise_variance: float, prior_weight: float, temperature: float) -> MPPIConfig:
    return MPPIConfig(
        horizon=horizon,
        samples=samples,
        noise_std=float(np.sqrt(noise_variance)),
        temperature=temperature,
        prior_weight=prior_weight,
        discount=0.9,
        control_cost="quadratic",  # Algorithm 1's, as the paper plans (pinned: the package default is "none")
    )


def _abs_obs(index: int) -> Any:
    return functools.partial(_abs_at, index=index)


def _abs_at(obs: Any, action: Any, next_obs: Any, info: dict[str, Any], *, index: int) -> float:
    return float(abs(next_obs[index]))


def _obs_at(obs: Any, action: Any, next_obs: Any, info: dict[str, Any], *, index: int) -> float:
    return float(next_obs[index])


def _y_velocity(obs: Any, action: Any, next_obs: Any, info: dict[str, Any]) -> float:
    return float(info["y_velocity"])


_TRAPEZOID = "forward term ½(v_t+v_{t+1}) from the observed velocity (the env rewards Δx/Δt); control cost exact"

HALFCHEETAH = Task(
    name="halfcheetah",
    env_id="HalfCheetah-v5",
    addon_reward=JointAnglePenalty(HIND_LEG, 10.0),
    basic_reward=HALFCHEETAH_REWARD,
    basic_weight=1.0,
    config=_planning(horizon=2, samples=10_000, noise_variance=0.017, prior_weight=1e-7, temperature=5e-5),
    prior="halfcheetah_sac",
    dynamics_factory=functools.partial(_shipped_dynamics, "halfcheetah_mlp"),
    metric=("|θ|", _abs_obs(HIND_LEG)),
    description="run forward (basic) with a broken hind-leg motor: −10·|back thigh angle| (add-on)",
    basic_note=_TRAPEZOID + "; mean abs error / reward std 0.14",
)

HOPPER = Task(
    name="hopper",
    env_id="Hopper-v5",
    addon_reward=HeightBonus(HOPPER_Z, 10.0, 1.0),
    basic_reward=HOPPER_REWARD,
    basic_weight=1.0,
    config=_planning(horizon=8, samples=10_000, noise_variance=0.005, prior_weight=2e-7, temperature=1e-5),
    prior="hopper_sac_v2",  # issue 17: 0 falls in 60 episodes; hopper_sac (4-7 falls in 20) is still shipped
    dynamics_factory=functools.partial(_shipped_dynamics, "hopper_mlp"),
    metric=("z", functools.partial(_obs_at, index=HOPPER_Z)),
    description="hop forward (basic) and jump higher: 10·(z − 1) (add-on)",
    basic_note=_TRAPEZOID
    + " (error/std 0.002); healthy bonus exact except the ±100 check of joint velocities the observation clips to ±10",
    terminated=HOPPER_TERMINATED,
)

SWIMMER = Task(
    name="swimmer",
    env_id="Swimmer-v5",
    addon_reward=JointAnglePenalty(FIRST_ROTOR, 1.0),
    basic_reward=SWIMMER_REWARD,
    basic_weight=1.0,
    config=_planning(horizon=5, samples=5_000, noise_variance=0.02, prior_weight=1e-4, temperature=1e-4),
    prior="swimmer_ppo",
    dynamics_factory=functools.partial(_shipped_dynamics, "swimmer_mlp"),
    metric=("|θ|", _abs_obs(FIRST_ROTOR)),
    description="swim forward (basic) with a broken first rotor: −|first rotor angle| (add-on)",
    basic_note=_TRAPEZOID + "; mean abs error / reward std 0.006",
)

ANT = Task(
    name="ant",
    env_id="Ant-v5",
    addon_reward=VelocityReward(ANT_VY, 1.0),
    basic_reward=ANT_REWARD,
    basic_weight=1.0,
    config=_planning(horizon=5, samples=5_000, noise_variance=0.005, prior_weight=1e-2, temperature=5e-3),
    prior="ant_ppo",
    dynamics_factory=functools.partial(_shipped_dynamics, "ant_mlp"),
    metric=("v_y", _y_velocity),
    env_kwargs={"include_cfrc_ext_in_observation": False, "healthy_z_range": (0.2, float("inf"))},
    description="walk forward along x (basic) and also along y: Δy/Δt (add-on, orthogonal to the basic task)",
    step_addon=_y_velocity,
    basic_note=_TRAPEZOID + " (error/std 0.05); healthy bonus exact; the contact cost (≤ 0.042 per step) left out",
    terminated=ANT_TERMINATED,
)

#: HalfCheetah with the imitation-learned prior (behaviour cloning of ``halfcheetah_sac``), the
#: paper's IL appendix (its report: the paper's GAIL-prior table, :mod:`residual_mppi_gym.eval.mujoco`).
HALFCHEETAH_BC = dataclasses.replace(
    HALFCHEETAH,
    name="halfcheetah-bc",
    prior="halfcheetah_bc",
    description="HalfCheetah's hind-leg task customizing an imitation-learned (behaviour-cloned) prior",
)

MUJOCO_TASKS = (HALFCHEETAH, HOPPER, SWIMMER, ANT)
