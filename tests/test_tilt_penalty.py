"""TiltPenalty: each step pays weight · (1 − up_z), and training puts it inside SB3's Monitor."""

import gymnasium as gym
import numpy as np
import pytest

from residual_mppi_gym.pipelines.prior_config import PriorTrainingConfig, env_factory
from residual_mppi_gym.wrappers import FlipTermination, TiltPenalty
from residual_mppi_gym.wrappers.termination import root_up_z

ANT = {"healthy_z_range": (0.2, float("inf")), "include_cfrc_ext_in_observation": False}  # the ant task's env


def _tilted_step(env: gym.Env, degrees: float) -> tuple[float, dict]:
    """Tilt the root by ``degrees`` about x, lifted clear of the floor, and step with zero action."""
    env.reset(seed=0)
    data = env.unwrapped.data
    data.qpos[2] = 1.0
    half = np.deg2rad(degrees) / 2
    data.qpos[3:7] = [np.cos(half), np.sin(half), 0.0, 0.0]
    data.qvel[:] = 0.0
    _, reward, _, _, info = env.step(np.zeros(env.action_space.shape))
    return float(reward), info


@pytest.mark.parametrize("degrees", [0.0, 60.0, 180.0])
def test_the_reward_pays_weight_times_one_minus_up_z(degrees):
    plain = gym.make("Ant-v5", **ANT)
    shaped = TiltPenalty(gym.make("Ant-v5", **ANT), weight=0.5)
    plain_reward, _ = _tilted_step(plain, degrees)
    reward, info = _tilted_step(shaped, degrees)
    up = root_up_z(shaped)
    # One step from rest barely turns the body: up_z is near cos(tilt) (1, 0.5, −1).
    assert up == pytest.approx(np.cos(np.deg2rad(degrees)), abs=0.05)
    assert info["untilted_reward"] == pytest.approx(plain_reward)  # same physics, same reset seed
    assert info["tilt_penalty"] == pytest.approx(0.5 * (1.0 - up))
    assert reward == pytest.approx(plain_reward - 0.5 * (1.0 - up))


def test_refuses_envs_without_a_free_root_and_bad_weights():
    with pytest.raises(ValueError, match=r"free joint.*Hopper-v5"):
        TiltPenalty(gym.make("Hopper-v5"), weight=1.0)
    for bad in (0.0, -1.0, float("nan")):
        with pytest.raises(ValueError, match=r"weight must be a finite number > 0"):
            TiltPenalty(gym.make("Ant-v5", **ANT), weight=bad)
    with pytest.raises(ValueError, match=r"tilt_penalty must be a finite number >= 0.*got -0.5"):
        PriorTrainingConfig(env_id="Ant-v5", tilt_penalty=-0.5)


def test_training_stacks_flip_and_tilt_inside_the_monitor():
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.monitor import Monitor

    config = PriorTrainingConfig(env_id="Ant-v5", tilt_penalty=0.25, env_kwargs=ANT)
    venv = make_vec_env(env_factory(config), n_envs=1, seed=0, env_kwargs=config.env_kwargs)
    monitor = venv.envs[0]
    assert isinstance(monitor, Monitor) and isinstance(monitor.env, TiltPenalty)
    assert monitor.env.weight == 0.25 and not isinstance(monitor.env.env, FlipTermination)
    venv.close()

    both = PriorTrainingConfig(env_id="Ant-v5", terminate_on_flip=True, tilt_penalty=1.0, env_kwargs=ANT)
    venv = make_vec_env(env_factory(both), n_envs=1, seed=0, env_kwargs=both.env_kwargs)
    shaped = venv.envs[0].env
    assert isinstance(shaped, TiltPenalty) and isinstance(shaped.env, FlipTermination)
    venv.close()
