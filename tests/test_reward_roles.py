"""The add-on and the basic reward in their roles (issue 41's one silent misuse: the two given the other way round)."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest

from residual_mppi_gym import MPPIConfig, ResidualMPPIWrapper
from residual_mppi_gym.errors import ResidualMPPIWarning
from residual_mppi_gym.rewards.pendulum import pendulum_reward, torque_penalty
from residual_mppi_gym.rewards.roles import ADDON_FOLLOWS, BASIC_AGAINST, ROLE_STEPS, RewardRoles
from residual_mppi_gym.tasks import TASKS, get_task
from residual_mppi_gym.tuning import TuningProblem, compare_configs, tune_config
from residual_mppi_gym.tuning.objective import make_problem

SMALL = MPPIConfig(horizon=3, samples=16, noise_std=0.3, temperature=1.0, prior_weight=0.1, seed=0)
TASK = get_task("pendulum")


def _roles(env: np.ndarray, addon: np.ndarray, basic: np.ndarray | None = None) -> RewardRoles:
    roles = RewardRoles(steps=len(env))
    for i in range(len(env)):
        roles.add(env_reward=env[i], addon=addon[i], basic=None if basic is None else basic[i])
    return roles


def test_the_add_on_following_the_envs_reward_is_named_and_right_roles_pass():
    rng = np.random.default_rng(0)
    env, other = rng.normal(size=50), rng.normal(size=50)
    swapped = _roles(env, 3.0 * env + 1.0, other).advice("X")
    assert swapped is not None and swapped.startswith("X: addon_reward and basic_reward look swapped")
    assert "over 50 real steps" in swapped and "(correlation +1.000)" in swapped
    alone = _roles(env, env).advice("X")  # the env's reward as the add-on, no basic reward
    assert alone is not None and "should be the new requirement alone" in alone and "swapped" not in alone
    both = _roles(env, env, env).advice("X")  # the env's reward given as both
    assert both is not None and "swapped" not in both
    assert _roles(env, other, env).advice("X") is None  # the right roles
    assert _roles(env, 0.9 * env + 0.5 * other, env).advice("X") is None  # an add-on only partly like the task
    assert _roles(np.ones(50), np.ones(50)).advice("X") is None  # a flat reward says nothing (Hopper's alive bonus)
    assert _roles(env, np.where(np.arange(50) == 3, np.nan, env)).advice("X") is None  # not finite: no verdict
    almost = 0.2 * rng.normal(size=50) + env  # just below the threshold
    corr = np.corrcoef(almost, env)[0, 1]
    assert (_roles(env, almost).advice("X") is None) == (corr < ADDON_FOLLOWS)


def test_a_basic_reward_against_the_envs_is_named():
    rng = np.random.default_rng(1)
    env, addon = rng.normal(size=50), rng.normal(size=50)
    flipped = _roles(env, addon, -2.0 * env).advice("X")  # a cost given as the basic reward
    assert flipped is not None and "basic_reward runs against the env's own reward (correlation -1.000)" in flipped
    assert _roles(env, addon, -0.5 * env + rng.normal(size=50)).advice("X") is None  # only partly against: no verdict
    assert BASIC_AGAINST == 0.9


def test_roles_collect_only_their_steps():
    roles = RewardRoles(steps=3)
    for r in range(5):
        roles.add(env_reward=float(r), addon=float(r))
    assert roles.full and roles.correlations()[0] == pytest.approx(1.0)
    assert roles.advice("X") is not None and "over 3 real steps" in roles.advice("X")


def _run_wrapper(addon, basic, steps: int = ROLE_STEPS + 5, **kwargs):
    env = ResidualMPPIWrapper(gym.make("Pendulum-v1"), TASK.load_prior(), addon, TASK.dynamics(), config=SMALL,
                              basic_reward=basic, **kwargs)  # fmt: skip
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        env.reset(seed=0)
        for _ in range(steps):
            env.step(None)
    return [str(w.message) for w in caught if "real steps" in str(w.message)]


def test_the_wrapper_warns_once_when_the_rewards_are_swapped():
    swapped = _run_wrapper(pendulum_reward, torque_penalty(0.1), steps=2 * ROLE_STEPS)
    assert len(swapped) == 1 and "ResidualMPPIWrapper: addon_reward and basic_reward look swapped" in swapped[0]
    assert _run_wrapper(torque_penalty(0.1), pendulum_reward) == []  # the preset's own roles
    assert _run_wrapper(pendulum_reward, None)[0].startswith("ResidualMPPIWrapper: over 50 real steps the add-on")
    assert _run_wrapper(pendulum_reward, None, steps=ROLE_STEPS - 1) == []  # judged after ROLE_STEPS steps
    assert _run_wrapper(pendulum_reward, torque_penalty(0.1), warn_after=None) == []  # warn_after=None: silent

    def pendulum_cost(obs, action, next_obs):
        return -pendulum_reward(obs, action, next_obs)

    flipped = _run_wrapper(torque_penalty(0.1), pendulum_cost)
    assert len(flipped) == 1 and "basic_reward runs against the env's own reward" in flipped[0]


def test_tune_and_compare_warn_when_the_rewards_are_swapped():
    swapped = TuningProblem(lambda: gym.make("Pendulum-v1"), TASK.load_prior(), pendulum_reward, TASK.dynamics(),
                            basic_reward=torque_penalty(0.1))  # fmt: skip
    for call in (
        lambda: compare_configs(swapped, {"small": SMALL}, seeds=(0,), episode_steps=60, progress=False),
        lambda: tune_config(swapped, base_config=SMALL, trials=1, episode_steps=60, seeds=(0,), progress=False),
    ):
        with pytest.warns(ResidualMPPIWarning, match="look swapped"):
            call()


@pytest.mark.parametrize("name", sorted(TASKS))
def test_no_preset_looks_swapped(name):
    """The class: every preset's own add-on and basic reward pass the check its users' rewards go through."""
    problem, _ = make_problem(TASKS[name], episode_steps=ROLE_STEPS)
    with warnings.catch_warnings():
        warnings.simplefilter("error", ResidualMPPIWarning)
        problem.check_reward_roles(0, name)
