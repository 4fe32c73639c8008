"""FlipTermination: an episode ends on the step the root turns over, and training puts it inside SB3's Monitor."""

import gymnasium as gym
import numpy as np
import pytest

from residual_mppi_gym.pipelines.prior_config import PriorTrainingConfig, env_factory
from residual_mppi_gym.wrappers.termination import FlipTermination, root_up_z

ANT = {"healthy_z_range": (0.2, float("inf")), "include_cfrc_ext_in_observation": False}  # the ant task's env


def test_upright_steps_go_on_and_a_turned_over_root_ends_the_episode():
    env = FlipTermination(gym.make("Ant-v5", **ANT))
    env.reset(seed=0)
    zero = np.zeros(env.action_space.shape)
    _, reward, terminated, truncated, info = env.step(zero)
    assert (terminated, truncated, info["flipped"]) == (False, False, False)
    assert np.isfinite(reward)
    data = env.unwrapped.data
    data.qpos[2] = 1.0  # lifted clear of the floor, so one step cannot right it
    data.qpos[3:7] = [0.0, 1.0, 0.0, 0.0]  # half a turn about x: on its back
    _, _, terminated, truncated, info = env.step(zero)
    assert root_up_z(env) < 0.0
    assert (terminated, truncated, info["flipped"]) == (True, False, True)


def test_the_plain_ant_does_not_end_on_its_back():
    """What the wrapper adds: without it the task's Ant stays 'healthy' when turned over."""
    env = gym.make("Ant-v5", **ANT)
    env.reset(seed=0)
    env.unwrapped.data.qpos[2] = 1.0
    env.unwrapped.data.qpos[3:7] = [0.0, 1.0, 0.0, 0.0]
    _, _, terminated, _, _ = env.step(np.zeros(env.action_space.shape))
    assert root_up_z(env) < 0.0 and not terminated


def test_the_threshold_is_the_up_axis_z():
    env = FlipTermination(gym.make("Ant-v5", **ANT), min_up_z=0.9)
    env.reset(seed=0)
    data = env.unwrapped.data
    data.qpos[2] = 1.0
    tilt = np.deg2rad(40.0)  # up-axis z = cos 40° ≈ 0.77 < 0.9
    data.qpos[3:7] = [np.cos(tilt / 2), np.sin(tilt / 2), 0.0, 0.0]
    _, _, terminated, _, info = env.step(np.zeros(env.action_space.shape))
    assert 0.0 < root_up_z(env) < 0.9
    assert terminated and info["flipped"]


def test_refuses_envs_without_a_free_root_and_bad_thresholds():
    with pytest.raises(ValueError, match=r"free joint.*Hopper-v5"):
        FlipTermination(gym.make("Hopper-v5"))
    with pytest.raises(ValueError, match=r"min_up_z must lie in \(-1, 1\).*got 1.5"):
        FlipTermination(gym.make("Ant-v5", **ANT), min_up_z=1.5)
    with pytest.raises(ValueError, match=r"flip_up_z must lie in \(-1, 1\).*got -1.0"):
        PriorTrainingConfig(env_id="Ant-v5", terminate_on_flip=True, flip_up_z=-1.0)


def test_training_puts_the_wrapper_inside_the_monitor():
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.monitor import Monitor

    assert env_factory(PriorTrainingConfig(env_id="Ant-v5")) == "Ant-v5"
    config = PriorTrainingConfig(env_id="Ant-v5", terminate_on_flip=True, flip_up_z=0.5, env_kwargs=ANT)
    venv = make_vec_env(env_factory(config), n_envs=1, seed=0, env_kwargs=config.env_kwargs)
    monitor = venv.envs[0]
    assert isinstance(monitor, Monitor) and isinstance(monitor.env, FlipTermination)
    assert monitor.env.min_up_z == 0.5
    assert monitor.unwrapped._healthy_z_range == (0.2, float("inf"))  # the env kwargs reached gym.make
    venv.close()
