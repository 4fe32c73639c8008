"""SB3 models trained under VecNormalize: the prior reads observations through their statistics on every path.

Each entry path — the model object (its ``get_env()`` holds the ``VecNormalize``) through ``as_prior``, the
wrapper and the policy; ``vec_normalize=``; ``load_prior(path=..., trusted=True)`` on SB3's and RL Zoo's
folders — gives the actions of SB3's own ``model.predict(vec_normalize.normalize_obs(obs), deterministic=True)``.
"""

import re

import gymnasium as gym
import numpy as np
import pytest
import torch
from stable_baselines3 import PPO, SAC
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import VecNormalize

from residual_mppi_gym import MPPIConfig, ResidualMPPIPolicy, ResidualMPPIWrapper
from residual_mppi_gym.assets import load_prior
from residual_mppi_gym.dynamics import PendulumDynamics
from residual_mppi_gym.errors import SpaceMismatchError, UntrustedFileError
from residual_mppi_gym.priors import SB3Prior, as_prior
from residual_mppi_gym.rewards.pendulum import torque_penalty


@pytest.fixture(scope="module")
def trained():
    """A PPO trained for 256 steps under VecNormalize (statistics far from identity: var(θ̇) ~ 13), actions ~1."""
    venv = VecNormalize(make_vec_env("Pendulum-v1", n_envs=1, seed=0))
    model = PPO("MlpPolicy", venv, n_steps=64, batch_size=64, n_epochs=1, seed=0, device="cpu").learn(256)
    with torch.no_grad():  # SB3 initialises action_net with gain 0.01: actions of order 1 make the checks sharp
        model.policy.action_net.weight.mul_(100.0)
    venv.training = False  # the tests' own stepping must not move the statistics the expectations use
    return model, venv


@pytest.fixture(scope="module")
def obs():
    rng = np.random.default_rng(0)
    th, thdot = rng.uniform(-np.pi, np.pi, 64), rng.uniform(-8, 8, 64)
    return np.stack([np.cos(th), np.sin(th), thdot], 1).astype(np.float32)


def sb3_actions(model, venv, obs):
    """SB3's own deterministic action on the statistics' normalized observations."""
    return model.predict(venv.normalize_obs(obs), deterministic=True)[0]


def assert_acts_like_sb3(prior, model, venv, obs):
    np.testing.assert_allclose(prior.mode(torch.as_tensor(obs)).numpy(), sb3_actions(model, venv, obs), atol=1e-5)


def test_the_statistics_change_the_actions(trained, obs):
    """The check below discriminates: raw observations give other actions."""
    model, venv = trained
    raw = model.predict(obs, deterministic=True)[0]
    assert np.abs(raw - sb3_actions(model, venv, obs)).max() > 0.1


def test_model_whose_env_is_a_vecnormalize(trained, obs):
    model, venv = trained
    prior = as_prior(model)
    assert_acts_like_sb3(prior, model, venv, obs)
    assert prior.statistics_source == "model.get_env()"
    assert "VecNormalize statistics of model.get_env()" in repr(prior)


def test_wrapper_and_policy_take_the_model_as_it_comes(trained, obs):
    model, venv = trained
    wrapper = ResidualMPPIWrapper(
        gym.make("Pendulum-v1"), model, torque_penalty(), PendulumDynamics(), config=MPPIConfig(samples=16, horizon=2)
    )
    policy = ResidualMPPIPolicy(model, torque_penalty(), PendulumDynamics(), config=MPPIConfig(samples=16, horizon=2))
    for prior in (wrapper.planner.prior, policy.planner.prior):
        assert_acts_like_sb3(prior, model, venv, obs)


def test_vec_normalize_argument_on_a_model_without_env(trained, obs, tmp_path):
    model, venv = trained
    model.save(tmp_path / "model.zip")
    loaded = PPO.load(tmp_path / "model.zip", device="cpu")  # no env: get_env() is None
    assert loaded.get_env() is None
    assert "raw observations" in repr(as_prior(loaded))
    config = MPPIConfig(samples=16, horizon=2)
    wrapper = ResidualMPPIWrapper(
        gym.make("Pendulum-v1"), loaded, torque_penalty(), PendulumDynamics(), config=config, vec_normalize=venv
    )
    policy = ResidualMPPIPolicy(loaded, torque_penalty(), PendulumDynamics(), config=config, vec_normalize=venv)
    for prior in (as_prior(loaded, vec_normalize=venv), wrapper.planner.prior, policy.planner.prior):
        assert prior.statistics_source == "vec_normalize="
        assert_acts_like_sb3(prior, loaded, venv, obs)


def test_a_saved_policy_keeps_the_statistics(trained, obs, tmp_path):
    model, venv = trained
    policy = ResidualMPPIPolicy(model, torque_penalty(), PendulumDynamics(), config=MPPIConfig(samples=16, horizon=2))
    again = ResidualMPPIPolicy.load(policy.save(tmp_path / "policy"), torque_penalty())
    assert_acts_like_sb3(again.planner.prior, model, venv, obs)


def rl_zoo_run(root, model, venv):
    """RL Zoo's training logs: ppo/Pendulum-v1_1/{Pendulum-v1.zip, best_model.zip, Pendulum-v1/vecnormalize.pkl}."""
    run = root / "ppo" / "Pendulum-v1_1"
    (run / "Pendulum-v1").mkdir(parents=True)
    model.save(run / "Pendulum-v1.zip")
    model.save(run / "best_model.zip")
    venv.save(run / "Pendulum-v1" / "vecnormalize.pkl")
    return run


@pytest.mark.parametrize("layout", ["zoo-folder", "zoo-zip", "zoo-best-model", "sb3-vecnormalize", "sb3-vec_normalize"])
def test_load_prior_reads_sb3_and_rl_zoo_statistics(trained, obs, tmp_path, layout):
    model, venv = trained
    if layout.startswith("zoo"):
        run = rl_zoo_run(tmp_path, model, venv)
        path = {"zoo-folder": run, "zoo-zip": run / "Pendulum-v1.zip", "zoo-best-model": run / "best_model.zip"}[layout]
        algo = None  # RL Zoo's <algo>/<EnvId>_<n>/ names it
    else:
        path = tmp_path / "agent"
        path.mkdir()
        model.save(path / "model.zip")
        venv.save(path / {"sb3-vecnormalize": "vecnormalize.pkl", "sb3-vec_normalize": "vec_normalize.pkl"}[layout])
        algo = "PPO"
    prior = load_prior(path=path, trusted=True, algo=algo)
    assert_acts_like_sb3(prior, model, venv, obs)
    assert "VecNormalize statistics of the files of" in repr(prior)
    # SB3's own predict on the loaded object normalizes too (NormalizedSB3Model)
    np.testing.assert_allclose(prior.predict(obs, deterministic=True)[0], sb3_actions(model, venv, obs), atol=1e-5)


@pytest.mark.parametrize("layout", ["zoo-folder", "sb3-folder"])
def test_untrusted_folder_with_statistics_is_refused_naming_the_file(trained, tmp_path, layout):
    model, venv = trained
    if layout == "zoo-folder":
        path = rl_zoo_run(tmp_path, model, venv)
        pkl = path / "Pendulum-v1" / "vecnormalize.pkl"
    else:
        path = tmp_path / "agent"
        path.mkdir()
        model.save(path / "model.zip")
        pkl = path / "vecnormalize.pkl"
        venv.save(pkl)
    with pytest.raises(UntrustedFileError, match=re.escape(str(pkl))):
        load_prior(path=path, algo="PPO")
    with pytest.raises(UntrustedFileError, match="VecNormalize statistics"):
        SB3Prior.from_file(path, algo="PPO")


def test_two_statistics_files_are_refused(trained, tmp_path):
    model, venv = trained
    run = rl_zoo_run(tmp_path, model, venv)
    venv.save(run / "vecnormalize.pkl")
    with pytest.raises(ValueError, match="several VecNormalize statistics files"):
        load_prior(path=run, trusted=True)


def test_the_prior_keeps_a_frozen_copy(obs):
    venv = VecNormalize(make_vec_env("Pendulum-v1", n_envs=1, seed=1))
    model = PPO("MlpPolicy", venv, n_steps=64, batch_size=64, n_epochs=1, seed=0, device="cpu").learn(64)
    prior = as_prior(model)
    before = prior.mode(torch.as_tensor(obs)).clone()
    venv.reset()
    for _ in range(200):  # the user's env trains on: its statistics move, the prior's do not
        venv.step(np.array([venv.action_space.sample()]))
    assert venv.training and prior._vec_normalize.training is False
    assert not np.allclose(venv.obs_rms.mean, prior._vec_normalize.obs_rms.mean)
    torch.testing.assert_close(prior.mode(torch.as_tensor(obs)), before)


def test_vecnormalize_without_norm_obs_changes_nothing(obs):
    venv = VecNormalize(make_vec_env("Pendulum-v1", n_envs=1, seed=0), norm_obs=False)
    model = PPO("MlpPolicy", venv, seed=0, device="cpu")
    prior = as_prior(model)
    assert prior.statistics_source is None and "raw observations" in repr(prior)
    np.testing.assert_allclose(prior.mode(torch.as_tensor(obs)).numpy(), model.predict(obs, deterministic=True)[0], atol=1e-5)


def test_bad_vec_normalize_arguments(trained, tmp_path):
    model, venv = trained
    with pytest.raises(TypeError, match=r"must be a stable_baselines3 VecNormalize .*got str .*load_vec_normalize"):
        as_prior(model, vec_normalize="vecnormalize.pkl")
    with pytest.raises(TypeError, match="already a SB3Prior"):
        as_prior(SB3Prior(model), vec_normalize=venv)
    other = VecNormalize(make_vec_env("MountainCarContinuous-v0", n_envs=1, seed=0))
    with pytest.raises(SpaceMismatchError, match="normalizes observations in"):
        as_prior(SAC("MlpPolicy", "Pendulum-v1", device="cpu"), vec_normalize=other)


def test_the_tuner_reads_observations_through_the_statistics(trained, obs, tmp_path):
    """``TuningProblem(vec_normalize=...)``: the prior alone and every trial's planner read them, as SB3 does."""
    from residual_mppi_gym.rewards.pendulum import pendulum_reward
    from residual_mppi_gym.tuning import TuningProblem, tune_config
    from residual_mppi_gym.tuning.objective import make_problem

    model, venv = trained
    model.save(tmp_path / "model.zip")
    loaded = PPO.load(tmp_path / "model.zip", device="cpu")  # no env: the statistics must be given
    make_env = lambda: gym.make("Pendulum-v1")  # noqa: E731
    parts = (make_env, loaded, torque_penalty(), PendulumDynamics())
    problem, _ = make_problem(TuningProblem(*parts, vec_normalize=venv), episode_steps=5)
    assert problem.prior.statistics_source == "vec_normalize="
    assert_acts_like_sb3(problem.prior, loaded, venv, obs)
    base = MPPIConfig(horizon=2, samples=16, noise_std=0.5, temperature=1.0, prior_weight=1.0, seed=0)

    def tune(problem):
        return tune_config(problem, base_config=base, trials=1, episode_steps=20, seeds=[0], progress=False)

    given = tune(TuningProblem(*parts, basic_reward=pendulum_reward, vec_normalize=venv))
    held = tune(TuningProblem(make_env, model, torque_penalty(), PendulumDynamics(), basic_reward=pendulum_reward))
    raw = tune(TuningProblem(*parts, basic_reward=pendulum_reward))
    assert given.objective.startswith("total")
    assert given.prior_value == pytest.approx(held.prior_value)  # the model whose get_env() holds them: the same
    assert given.value == pytest.approx(held.value)  # the trial (the hand-picked row) too
    assert abs(given.prior_value - raw.prior_value) > 1.0  # without them the prior acts otherwise
    with pytest.raises(TypeError, match="already a SB3Prior"):
        make_problem(TuningProblem(make_env, SB3Prior(loaded), torque_penalty(), PendulumDynamics(), vec_normalize=venv),
                     episode_steps=5)  # fmt: skip


def test_tune_on_the_command_line_reads_a_folders_vecnormalize_pkl(trained, tmp_path, monkeypatch):
    """``residual-mppi tune --prior FOLDER`` loads SB3's ``vecnormalize.pkl`` beside the zip (``load_prior(path=...)``)."""
    import residual_mppi_gym.tuning as tuning
    from residual_mppi_gym.cli import main
    from residual_mppi_gym.tuning.objective import make_problem

    model, venv = trained
    folder = tmp_path / "agent"
    folder.mkdir()
    model.save(folder / "model.zip")
    venv.save(folder / "vecnormalize.pkl")
    seen = []
    real = tuning.tune_config
    monkeypatch.setattr(tuning, "tune_config", lambda problem, **kw: seen.append(problem) or real(problem, **kw))
    argv = ["tune", "--env-id", "Pendulum-v1", "--prior", str(folder), "--algo", "PPO", "--trusted", "--addon", "pendulum",
            "--dynamics", "residual_mppi_gym.dynamics.analytic:PendulumDynamics", "--trials", "1", "--episode-steps", "5",
            "--seeds", "0", "--no-progress", "--base", "MPPIConfig(horizon=2, samples=8)",
            "--storage", f"sqlite:///{tmp_path / 's.db'}"]  # fmt: skip
    assert main(argv) == 0
    (problem,) = seen
    built, _ = make_problem(problem, episode_steps=5)
    assert "VecNormalize statistics of the files of" in repr(built.prior)
    assert_acts_like_sb3(built.prior, model, venv, np.array([[1.0, 0.0, 5.0], [0.0, 1.0, -7.0]], np.float32))
