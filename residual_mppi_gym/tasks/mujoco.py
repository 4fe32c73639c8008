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
    HALFCHEETAH_REWARD,
    HOPPER_REWARD,
    SWIMMER_REWARD,
    HeightBonus,
    JointAnglePenalty,
    VelocityReward,
)
from residual_mppi_gym.tasks.base import Task, Trace

HIND_LEG = 2  # HalfCheetah-v5 obs index of the back thigh angle
FIRST_ROTOR = 1  # Swimmer-v5 obs index of the first rotor angle
HOPPER_Z = 0  # Hopper-v5 obs index of the torso height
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
    )


def _abs_obs(index: int) -> Any:
    return functools.partial(_abs_at, index=index)


def _abs_at(obs: Any, action: Any, next_obs: Any, info: dict[str, Any], *, index: int) -> float:
    return float(abs(next_obs[index]))


def _obs_at(obs: Any, action: Any, next_obs: Any, info: dict[str, Any], *, index: int) -> float:
    return float(next_obs[index])


def _y_velocity(obs: Any, action: Any, next_obs: Any, info: dict[str, Any]) -> float:
    return float(info["y_velocity"])


def _angle_trace(index: int, key: str) -> Any:
    return functools.partial(_angle_values, index=index, key=key)


def _angle_values(next_obs: Any, info: dict[str, Any], *, index: int, key: str) -> dict[str, float]:
    return {key: float(next_obs[index])}


def _xz_values(next_obs: Any, info: dict[str, Any]) -> dict[str, float]:
    return {"x": float(info["x_position"]), "z": float(next_obs[HOPPER_Z])}


def _xy_values(next_obs: Any, info: dict[str, Any]) -> dict[str, float]:
    return {"x": float(info["x_position"]), "y": float(info["y_position"])}


def _row(total: tuple, basic: tuple, metric: tuple, addon: tuple) -> dict[str, tuple[float, float]]:
    return {"total": total, "basic": basic, "metric": metric, "addon": addon}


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
    trace=Trace("step", "hind_leg_angle", "step", "hind-leg angle (rad)", _angle_trace(HIND_LEG, "hind_leg_angle")),
    paper={
        "prior": _row((1000.7, 88.8), (2449.8, 52.3), (0.14, 0.00), (-1449.1, 45.3)),
        "greedy": _row((1939.9, 134.7), (2180.9, 87.3), (0.02, 0.01), (-241.0, 50.3)),
        "full": _row((-3595.1, 322.7), (-1167.3, 144.0), (0.24, 0.03), (-2427.7, 320.3)),
        "guided": _row((1849.6, 151.0), (2154.6, 95.7), (0.03, 0.01), (-305.0, 58.7)),
        "valued": _row((1760.7, 478.8), (2201.8, 258.3), (0.04, 0.02), (-441.0, 222.5)),
        "residual": _row((1936.2, 109.3), (2178.6, 71.9), (0.02, 0.00), (-242.3, 40.5)),
    },
)

HOPPER = Task(
    name="hopper",
    env_id="Hopper-v5",
    addon_reward=HeightBonus(HOPPER_Z, 10.0, 1.0),
    basic_reward=HOPPER_REWARD,
    basic_weight=1.0,
    config=_planning(horizon=8, samples=10_000, noise_variance=0.005, prior_weight=2e-7, temperature=1e-5),
    prior="hopper_sac",
    dynamics_factory=functools.partial(_shipped_dynamics, "hopper_mlp"),
    metric=("z", functools.partial(_obs_at, index=HOPPER_Z)),
    description="hop forward (basic) and jump higher: 10·(z − 1) (add-on)",
    basic_note=_TRAPEZOID
    + " (error/std 0.002); healthy bonus exact except the ±100 check of joint velocities the observation clips to ±10",
    trace=Trace("x", "z", "x (m)", "z (m)", _xz_values),
    paper={
        "prior": _row((7252.7, 49.2), (3574.5, 9.7), (1.37, 0.00), (3678.2, 48.3)),
        "greedy": _row((7367.0, 199.4), (3553.0, 58.4), (1.38, 0.01), (3814.0, 156.8)),
        "full": _row((20.5, 3.0), (3.6, 0.7), (1.24, 0.00), (16.9, 2.4)),
        "guided": _row((6121.3, 1590.1), (3067.8, 679.0), (1.35, 0.03), (3053.4, 917.7)),
        "valued": _row((7243.9, 75.7), (3562.7, 14.5), (1.37, 0.01), (3681.2, 74.6)),
        "residual": _row((7363.0, 254.9), (3547.6, 78.0), (1.38, 0.01), (3815.4, 186.4)),
    },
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
    trace=Trace("step", "rotor_angle", "step", "first rotor angle (rad)", _angle_trace(FIRST_ROTOR, "rotor_angle")),
    paper={
        "prior": _row((-245.2, 5.6), (345.8, 3.2), (0.59, 0.01), (-591.0, 5.8)),
        "greedy": _row((-58.9, 5.4), (275.8, 3.1), (0.33, 0.01), (-334.7, 7.4)),
        "full": _row((-1686.6, 106.7), (14.1, 6.3), (1.70, 0.11), (-1700.7, 106.2)),
        "guided": _row((-149.0, 5.6), (292.9, 3.8), (0.44, 0.01), (-441.9, 7.2)),
        "valued": _row((-205.8, 6.3), (335.1, 1.6), (0.54, 0.01), (-540.9, 6.3)),
        "residual": _row((-60.0, 5.2), (275.8, 3.4), (0.34, 0.01), (-335.9, 7.6)),
    },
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
    trace=Trace("x", "y", "x (m)", "y (m)", _xy_values),
    paper={
        "prior": _row((6333.7, 753.9), (6177.1, 703.7), (0.16, 0.22), (156.6, 200.5)),
        "greedy": _row((6104.2, 1532.0), (5092.8, 1305.2), (1.01, 0.27), (1011.3, 277.7)),
        "full": _row((-2767.7, 154.0), (-2764.4, 114.2), (-0.00, 0.11), (-3.3, 108.0)),
        "guided": _row((5160.9, 1963.0), (4999.8, 1887.9), (0.16, 0.22), (161.2, 217.7)),
        "valued": _row((6437.0, 1021.9), (6230.7, 959.0), (0.21, 0.20), (206.3, 196.3)),
        "residual": _row((6846.7, 647.8), (5984.8, 541.5), (0.86, 0.19), (861.8, 189.8)),
    },
)

#: HalfCheetah with the imitation-learned prior (behaviour cloning of ``halfcheetah_sac``), the
#: paper's IL appendix; its ``paper`` rows are the paper's GAIL-prior table (no critic: no valued).
HALFCHEETAH_BC = dataclasses.replace(
    HALFCHEETAH,
    name="halfcheetah-bc",
    prior="halfcheetah_bc",
    description="HalfCheetah's hind-leg task customizing an imitation-learned (behaviour-cloned) prior",
    paper={
        "prior": _row((-971.3, 689.1), (2288.9, 725.5), (0.33, 0.01), (-3260.3, 93.5)),
        "greedy": _row((-408.5, 247.4), (2397.9, 285.3), (0.28, 0.01), (-2806.4, 141.3)),
        "full": _row((-3569.7, 353.9), (-1164.4, 152.0), (0.24, 0.03), (-2415.2, 341.3)),
        "guided": _row((-620.3, 217.6), (2236.3, 219.2), (0.29, 0.01), (-2856.6, 93.6)),
        "valued": _row((-643.7, 224.3), (2231.7, 202.9), (0.29, 0.01), (-2875.5, 79.9)),
        "residual": _row((-415.2, 265.5), (2383.7, 303.6), (0.28, 0.01), (-2798.9, 145.1)),
    },
)

MUJOCO_TASKS = (HALFCHEETAH, HOPPER, SWIMMER, ANT)
