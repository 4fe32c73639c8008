"""The wrappers and policy inside the Gymnasium / SB3 ecosystem."""

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv

from residual_mppi_gym import AddonRewardWrapper, MPPIConfig, ResidualMPPIPolicy, ResidualMPPIWrapper
from residual_mppi_gym.dynamics import PendulumDynamics
from residual_mppi_gym.errors import ResidualMPPIWarning, ShapeError, UnsupportedSpaceError
from residual_mppi_gym.rewards.pendulum import pendulum_reward, torque_penalty

CFG = MPPIConfig(horizon=4, samples=32, noise_std=0.5, temperature=1.0, prior_weight=1.0)


def wrapped(prior, **kw):
    return ResidualMPPIWrapper(gym.make("Pendulum-v1"), prior, torque_penalty(2.0), PendulumDynamics(), config=CFG, **kw)


def test_passes_gymnasium_env_checker(pendulum_sac):
    check_env(wrapped(pendulum_sac), skip_render_check=True)


def test_info_reports_the_plan_and_reward_stays_the_envs(pendulum_sac):
    env = wrapped(pendulum_sac)
    obs, _ = env.reset(seed=3)
    ref = gym.make("Pendulum-v1")
    ref.reset(seed=3)
    incoming = np.array([0.7], dtype=np.float32)
    _, reward, _, _, info = env.step(incoming)
    for key in ("incoming_action", "prior_action", "executed_action", "addon_reward", "basic_reward", "plan"):
        assert key in info
    np.testing.assert_array_equal(info["incoming_action"], incoming)
    executed = info["executed_action"]
    _, ref_reward, *_ = ref.step(executed)  # the same action in a twin env gives the same reward
    assert reward == pytest.approx(ref_reward)
    assert info["addon_reward"] == pytest.approx(-2.0 * float(executed[0]) ** 2, rel=1e-5)
    prior_mode, _ = pendulum_sac.predict(obs, deterministic=True)
    np.testing.assert_allclose(info["prior_action"], prior_mode, atol=1e-5)
    assert info["plan"].planning_ms > 0 and not info["plan"].fallback


@pytest.mark.parametrize("mode", ["addon", "total"])
def test_reward_modes(pendulum_sac, mode):
    env = wrapped(pendulum_sac, reward=mode, basic_weight=0.5)
    env.reset(seed=0)
    _, reward, _, _, info = env.step(env.action_space.sample())
    expected = info["addon_reward"] if mode == "addon" else 0.5 * info["basic_reward"] + info["addon_reward"]
    assert reward == pytest.approx(expected)


def test_nominal_from_action_customizes_any_policy(pendulum_sac):
    env = wrapped(pendulum_sac, nominal_from_action=True)
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.array([-1.5], dtype=np.float32))
    assert info["prior_action"][0] == pytest.approx(-1.5)


def test_seeded_reset_reproduces_episodes(pendulum_sac):
    def rollout():
        env = wrapped(pendulum_sac)
        env.reset(seed=11)
        return [env.step(env.action_space.low)[4]["executed_action"] for _ in range(5)]

    np.testing.assert_array_equal(rollout(), rollout())


@pytest.mark.parametrize("monitor", [gym.wrappers.RecordEpisodeStatistics, Monitor])
def test_episode_monitors_see_the_env_reward(pendulum_sac, monitor):
    env = monitor(gym.wrappers.TimeLimit(wrapped(pendulum_sac), max_episode_steps=20))
    obs, _ = env.reset(seed=0)
    total, done = 0.0, False
    while not done:
        obs, r, terminated, truncated, info = env.step(pendulum_sac.predict(obs, deterministic=True)[0])
        total += r
        done = terminated or truncated
    assert info["episode"]["l"] == 20 and info["episode"]["r"] == pytest.approx(total, rel=1e-5)


def test_evaluate_policy_on_a_dummy_vec_env(pendulum_sac):
    venv = DummyVecEnv([lambda: Monitor(gym.wrappers.TimeLimit(wrapped(pendulum_sac), 15))])
    mean, std = evaluate_policy(pendulum_sac, venv, n_eval_episodes=2)
    assert np.isfinite(mean) and std >= 0


def test_policy_predict_batched_over_a_vec_env(pendulum_sac):
    venv = make_vec_env(lambda: gym.make("Pendulum-v1", max_episode_steps=10), n_envs=3, seed=0)
    policy = ResidualMPPIPolicy(pendulum_sac, torque_penalty(), PendulumDynamics(), config=CFG)
    obs = venv.reset()
    actions, state = policy.predict(obs)
    assert actions.shape == (3, 1) and state is None
    assert np.all(np.abs(actions) <= 2.0)
    single, _ = policy.predict(obs[0])
    assert single.shape == (1,)
    mean, _ = evaluate_policy(policy, venv, n_eval_episodes=3)
    assert np.isfinite(mean)


def test_policy_plans_the_same_as_the_wrapper(pendulum_sac):
    env = wrapped(pendulum_sac)
    obs, _ = env.reset(seed=5)
    policy = ResidualMPPIPolicy(pendulum_sac, torque_penalty(2.0), PendulumDynamics(), config=CFG)
    policy.reset(5)
    action, _ = policy.predict(obs)
    np.testing.assert_allclose(env.step(action)[4]["executed_action"], action, rtol=1e-6)


def test_guided_objective_through_the_wrapper(pendulum_sac):
    cfg = MPPIConfig(horizon=3, samples=32, objective="guided")
    env = ResidualMPPIWrapper(
        gym.make("Pendulum-v1"), pendulum_sac, torque_penalty(), PendulumDynamics(), config=cfg, basic_reward=pendulum_reward
    )
    env.reset(seed=0)
    assert np.isfinite(env.step(env.action_space.sample())[1])


def test_nan_model_never_reaches_the_env(pendulum_sac):
    class Recorder(gym.Wrapper):
        def step(self, action):
            assert np.all(np.isfinite(action))
            return super().step(action)

    env = ResidualMPPIWrapper(
        Recorder(gym.make("Pendulum-v1")), pendulum_sac, torque_penalty(), lambda x, u: torch.full_like(x, torch.nan), config=CFG
    )
    obs, _ = env.reset(seed=0)
    with pytest.warns(ResidualMPPIWarning, match="100% of the planned samples had a non-finite rollout or score"):
        _, _, _, _, info = env.step(env.action_space.sample())
    assert info["plan"].fallback
    np.testing.assert_allclose(info["executed_action"], pendulum_sac.predict(obs, deterministic=True)[0], atol=1e-5)


def test_discrete_env_is_refused(pendulum_sac):
    with pytest.raises(UnsupportedSpaceError, match=r"env action space must be a gymnasium\.spaces\.Box, got Discrete"):
        ResidualMPPIWrapper(gym.make("CartPole-v1"), pendulum_sac, torque_penalty(), PendulumDynamics())


def test_dict_observations_are_refused_with_advice(pendulum_sac):
    env = gym.wrappers.FilterObservation(
        gym.wrappers.TransformObservation(
            gym.make("Pendulum-v1"), lambda o: {"state": o}, gym.spaces.Dict(state=gym.make("Pendulum-v1").observation_space)
        ),
        ["state"],
    )
    with pytest.raises(UnsupportedSpaceError, match="FlattenObservation"):
        ResidualMPPIWrapper(env, pendulum_sac, torque_penalty(), PendulumDynamics())


def test_model_of_another_env_is_refused_at_construction(pendulum_sac):
    with pytest.raises(ShapeError, match=r"for N=2 it returned \(2, 17\)"):
        ResidualMPPIWrapper(gym.make("Pendulum-v1"), pendulum_sac, torque_penalty(), lambda x, u: torch.zeros(len(x), 17))


def test_reward_of_wrong_shape_is_refused_at_construction(pendulum_sac):
    with pytest.raises(ShapeError, match=r"shape \(N,\) = \(2,\)"):
        ResidualMPPIWrapper(gym.make("Pendulum-v1"), pendulum_sac, lambda x, u, x1: u, PendulumDynamics())


def test_step_before_reset_is_an_error(pendulum_sac):
    with pytest.raises(gym.error.ResetNeeded):
        wrapped(pendulum_sac).step(np.zeros(1, dtype=np.float32))


def test_addon_reward_wrapper_adds_weighted_parts():
    env = AddonRewardWrapper(gym.make("Pendulum-v1"), torque_penalty(3.0), weight=0.5)
    check_env(env, skip_render_check=True)
    env.reset(seed=0)
    _, reward, _, _, info = env.step(np.array([1.0], dtype=np.float32))
    assert info["addon_reward"] == pytest.approx(-3.0)
    assert reward == pytest.approx(0.5 * info["basic_reward"] - 3.0)


def test_stateful_dynamics_get_the_env_and_plan_like_the_observation_model(pendulum_sac):
    from residual_mppi_gym.dynamics import PendulumStateDynamics

    seen = []

    class Spy(PendulumStateDynamics):
        def initial_state(self, obs, env=None):
            seen.append(env)
            return super().initial_state(obs, env)

    cfg = MPPIConfig(horizon=4, samples=64, noise_std=0.5, temperature=1.0, prior_weight=1.0, dtype="float64")
    stateful = ResidualMPPIWrapper(gym.make("Pendulum-v1"), pendulum_sac, torque_penalty(2.0), Spy(), config=cfg)
    plain = ResidualMPPIWrapper(gym.make("Pendulum-v1"), pendulum_sac, torque_penalty(2.0), PendulumDynamics(), config=cfg)
    stateful.reset(seed=2), plain.reset(seed=2)
    for _ in range(3):
        a = stateful.step(np.zeros(1, dtype=np.float32))[4]["executed_action"]
        b = plain.step(np.zeros(1, dtype=np.float32))[4]["executed_action"]
        np.testing.assert_allclose(a, b, atol=1e-4)
    assert seen and seen[0] is stateful.env
