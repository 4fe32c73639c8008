"""PlanLogger / PlanLogCallback: real TensorBoard event files and CSV, read back, hold the values logged."""

import csv

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.logger import configure

from residual_mppi_gym import AddonRewardWrapper, MPPIConfig, ResidualMPPIPolicy, ResidualMPPIWrapper
from residual_mppi_gym.assets import load_prior
from residual_mppi_gym.dynamics import PendulumDynamics
from residual_mppi_gym.rewards.pendulum import torque_penalty
from residual_mppi_gym.wrappers import PlanLogCallback, PlanLogger

CONFIG = MPPIConfig(horizon=3, samples=32, noise_std=0.5, temperature=1.0, prior_weight=0.5, seed=0)
STEPS = 12  # two episodes of 6


@pytest.fixture(scope="module")
def prior():
    return load_prior("pendulum_sac")


def customized(prior, **kw):
    env = gym.make("Pendulum-v1", max_episode_steps=STEPS // 2)
    return ResidualMPPIWrapper(env, prior, torque_penalty(2.0), PendulumDynamics(), config=CONFIG, **kw)


def run(env, steps):
    """Step with None (the wrapper plans) across episode ends; the infos of every step."""
    infos = []
    env.reset(seed=0)
    for _ in range(steps):
        *_, terminated, truncated, info = env.step(None)
        infos.append(info)
        if terminated or truncated:
            env.reset()
    return infos


def scalars(folder):
    """``{tag: [(step, value), ...]}`` from the TensorBoard event files under ``folder``."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    acc = EventAccumulator(str(folder))
    acc.Reload()
    return {tag: [(e.step, e.value) for e in acc.Scalars(tag)] for tag in acc.Tags()["scalars"]}


def test_tensorboard_events_hold_the_logged_step_and_episode_values(prior, tmp_path):
    pytest.importorskip("tensorboard")
    env = PlanLogger(customized(prior), tmp_path, log_every=3)
    infos = run(env, STEPS)
    env.close()
    logged = scalars(tmp_path)
    # step values: the mean of each window of 3 steps (episode ends fall on window ends here), at steps 3, 6, 9, 12
    ess = [info["plan"].effective_sample_size for info in infos]
    assert [step for step, _ in logged["plan/effective_sample_size"]] == [3, 6, 9, 12]
    np.testing.assert_allclose([v for _, v in logged["plan/effective_sample_size"]],
                               np.mean(np.reshape(ess, (4, 3)), axis=1), rtol=1e-6)  # fmt: skip
    change = [np.abs(info["executed_action"] - info["prior_action"]).mean() for info in infos]
    np.testing.assert_allclose([v for _, v in logged["plan/action_change"]], np.mean(np.reshape(change, (4, 3)), 1),
                               rtol=1e-5, atol=1e-7)  # fmt: skip
    spread = [info["plan"].score_spread["addon"] for info in infos]
    np.testing.assert_allclose([v for _, v in logged["plan/spread/addon"]], np.mean(np.reshape(spread, (4, 3)), 1),
                               rtol=1e-5)  # fmt: skip
    assert "plan/spread/log_prob" in logged and "plan/inert" in logged and "plan/planning_ms" in logged
    # episode values: the sums of each episode's step rewards, written at its last step
    basic = [info["basic_reward"] for info in infos]
    addon = [info["addon_reward"] for info in infos]
    half = STEPS // 2
    expected_basic = [sum(basic[:half]), sum(basic[half:])]
    expected_addon = [sum(addon[:half]), sum(addon[half:])]
    assert [s for s, _ in logged["episode/basic_return"]] == [half, STEPS]
    np.testing.assert_allclose([v for _, v in logged["episode/basic_return"]], expected_basic, rtol=1e-5)
    np.testing.assert_allclose([v for _, v in logged["episode/addon_return"]], expected_addon, rtol=1e-5)
    np.testing.assert_allclose(
        [v for _, v in logged["episode/total_return"]], np.add(expected_basic, expected_addon), rtol=1e-5
    )  # fmt: skip  ω = 1
    assert [v for _, v in logged["episode/length"]] == [half, half]


def test_an_sb3_logger_of_the_users_formats_and_the_wrappers_basic_weight(prior, tmp_path):
    logger = configure(str(tmp_path), ["csv"])
    env = PlanLogger(customized(prior, basic_weight=0.5), logger, log_every=100)
    infos = run(env, STEPS // 2)
    env.close()
    logger.close()  # the user's logger: PlanLogger does not close it
    rows = list(csv.DictReader(open(tmp_path / "progress.csv")))
    assert len(rows) == 1  # one write: the episode's end (log_every is longer than the episode)
    basic = sum(i["basic_reward"] for i in infos)
    addon = sum(i["addon_reward"] for i in infos)
    assert float(rows[0]["episode/total_return"]) == pytest.approx(0.5 * basic + addon, rel=1e-6)
    assert float(rows[0]["plan/fallback"]) == 0.0


def test_callback_logs_the_policys_rows_under_evaluate_policy(prior, tmp_path):
    pytest.importorskip("tensorboard")
    policy = ResidualMPPIPolicy(prior, torque_penalty(2.0), PendulumDynamics(), config=CONFIG)
    policy.reset(0)
    env = AddonRewardWrapper(gym.make("Pendulum-v1", max_episode_steps=5), torque_penalty(2.0))  # reports the add-on
    seen = []
    with PlanLogCallback(policy, tmp_path, log_every=1) as callback:

        def spy(locals_, globals_):
            callback(locals_, globals_)
            seen.append((policy.planner.last_info.effective_sample_size[0], locals_["info"]["addon_reward"]))

        mean, _ = evaluate_policy(policy, env, n_eval_episodes=2, callback=spy)
    assert callback.num_steps == 10
    logged = scalars(tmp_path)
    np.testing.assert_allclose([v for _, v in logged["plan/effective_sample_size"]], [s for s, _ in seen], rtol=1e-6)
    addon = [a for _, a in seen]
    np.testing.assert_allclose([v for _, v in logged["episode/addon_return"]], [sum(addon[:5]), sum(addon[5:])],
                               rtol=1e-5)  # fmt: skip
    # evaluate_policy's mean is of the env's reward: ω·r + r_R, our total_return with ω = 1
    assert np.mean([v for _, v in logged["episode/total_return"]]) == pytest.approx(mean, rel=1e-5)


def test_clear_errors(prior, tmp_path):
    plain = PlanLogger(gym.make("Pendulum-v1"), tmp_path / "a", formats=("csv",))
    plain.reset(seed=0)
    with pytest.raises(ValueError, match=r"expected info\['plan'\].*wrap a ResidualMPPIWrapper"):
        plain.step(plain.action_space.sample())
    with pytest.raises(ValueError, match="log_every must be an int >= 1"):
        PlanLogger(customized(prior), tmp_path / "b", formats=("csv",), log_every=0)
    with pytest.raises(TypeError, match="SB3 Logger or a folder"):
        PlanLogger(customized(prior), 3)
    policy = ResidualMPPIPolicy(prior, torque_penalty(2.0), PendulumDynamics(), config=CONFIG)
    with pytest.raises(ValueError, match="has not planned yet"):
        PlanLogCallback(policy, tmp_path / "c", formats=("csv",))({"i": 0, "reward": 0.0, "done": False}, {})
