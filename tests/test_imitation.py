"""Behaviour cloning: a known-answer fit, HalfCheetah on a tiny budget, the files, the shipped clone."""

import json

import gymnasium as gym
import numpy as np
import pytest
import torch
from stable_baselines3 import PPO, SAC

from residual_mppi_gym.assets import load_prior, prior_manifest
from residual_mppi_gym.dynamics import TransitionDataset
from residual_mppi_gym.pipelines.cloning import BehaviourCloningConfig, behaviour_cloning, clone_log_prob, make_clone
from residual_mppi_gym.pipelines.demonstrations import collect_demonstrations, episode_returns
from residual_mppi_gym.pipelines.imitation import ImitationConfig, clone_expert, main
from residual_mppi_gym.priors import SB3Prior

pytestmark = pytest.mark.usefixtures("one_thread")


@pytest.fixture(scope="module")
def expert():
    return load_prior("halfcheetah_sac")


def short_cheetah(steps=100):
    return gym.make("HalfCheetah-v5", max_episode_steps=steps)


@torch.no_grad()
def squashed_mode(model, obs):
    mean, _, _ = model.policy.actor.get_action_dist_params(torch.as_tensor(obs, dtype=torch.float32))
    return torch.tanh(mean)


# -- a known answer -------------------------------------------------------------------------------
def synthetic(episodes, length, rng, sigma=0.3):
    """Pendulum spaces; the 'expert' acts a = 2·tanh(x₀ + σε) (actions in [-2, 2])."""
    env = gym.make("Pendulum-v1")
    data = TransitionDataset(env.observation_space, env.action_space)
    for _ in range(episodes):
        for t in range(length):
            x = rng.normal(size=3).astype(np.float32)
            a = 2.0 * np.tanh([x[0] + sigma * rng.normal()])
            data.add(x, a, x, 0.0, False, t == length - 1)
    return env, data


def test_cloning_recovers_a_known_squashed_gaussian():
    rng = np.random.default_rng(0)
    env, data = synthetic(20, 150, rng, sigma=0.3)
    clone = SAC("MlpPolicy", env, seed=0)
    config = BehaviourCloningConfig(max_steps=600, eval_every=100, patience=4, learning_rate=1e-3, progress=False)
    history = behaviour_cloning(clone, data, config)
    x = torch.as_tensor(rng.normal(size=(2000, 3)), dtype=torch.float32)
    with torch.no_grad():
        mean, log_std, _ = clone.policy.actor.get_action_dist_params(x)
    # The pre-squash mean is x₀ and the std 0.3, in SB3's [-1, 1] scale (the env's ±2 is unscaled away).
    assert torch.mean((mean[:, 0] - x[:, 0]) ** 2).item() < 0.02
    assert abs(log_std.exp().mean().item() - 0.3) < 0.05
    # The held-out log-likelihood approaches the true model's (it cannot beat it by much).
    arrays = data.arrays()
    obs, act = torch.as_tensor(arrays["obs"]), torch.as_tensor(arrays["action"] / 2.0)
    from stable_baselines3.common.distributions import SquashedDiagGaussianDistribution

    dist = SquashedDiagGaussianDistribution(1).proba_distribution(obs[:, :1], torch.full((len(obs), 1), np.log(0.3)))
    truth = dist.log_prob(act.clamp(-0.999, 0.999)).mean().item()
    best = max(v for _, v in history.val)
    assert history.val[0][1] < truth - 0.5  # the untrained clone is far off
    assert truth - 0.1 < best < truth + 0.1
    assert history.best_step > 0 and history.train_size + history.val_size == len(data)


def test_clone_log_prob_matches_sb3s_own():
    env = gym.make("Pendulum-v1")
    model = SAC("MlpPolicy", env, seed=1)
    obs = torch.randn(64, 3)
    with torch.no_grad():
        actions, expected = model.policy.actor.action_log_prob(obs)
        got = clone_log_prob(model.policy.actor, obs, actions.clamp(-1 + 1e-6, 1 - 1e-6))
    torch.testing.assert_close(got, expected, atol=1e-3, rtol=1e-4)


# -- HalfCheetah on a tiny budget -------------------------------------------------------------------
def test_demonstrations_sample_the_expert(expert):
    env = short_cheetah(40)
    data = collect_demonstrations(expert, env, 3, seed=5, progress=False)
    arrays = data.arrays()
    assert len(data) == 120 and list(data.episode_ids()) == [0, 1, 2]
    assert np.all(np.abs(arrays["action"]) <= 1.0)
    gap = np.abs(arrays["action"] - squashed_mode(expert, arrays["obs"]).numpy()).mean()
    assert gap > 0.02  # samples, not the mode
    returns = episode_returns(data)
    np.testing.assert_allclose(returns.sum(), arrays["reward"].astype(np.float64).sum(), rtol=1e-6)
    again = collect_demonstrations(expert, short_cheetah(40), 3, seed=5, progress=False)
    np.testing.assert_array_equal(again.arrays()["action"], arrays["action"])  # seeded


def test_tiny_clone_gains_likelihood_and_approaches_the_expert_mean(expert):
    env = short_cheetah(100)
    data = collect_demonstrations(expert, env, 6, seed=0, progress=False)
    heldout = collect_demonstrations(expert, short_cheetah(100), 1, seed=100, progress=False).arrays()["obs"]
    clone = make_clone(expert, env, seed=0)
    target = squashed_mode(expert, heldout)
    before = torch.mean((squashed_mode(clone, heldout) - target) ** 2).item()
    history = behaviour_cloning(clone, data, BehaviourCloningConfig(max_steps=300, eval_every=100, progress=False))
    after = torch.mean((squashed_mode(clone, heldout) - target) ** 2).item()
    initial = history.val[0][1]
    assert max(v for _, v in history.val) > initial + 2.0
    assert after < 0.5 * before
    assert clone.policy.actor.latent_pi[0].weight.shape == expert.policy.actor.latent_pi[0].weight.shape


def test_pipeline_writes_a_model_sb3prior_loads(tmp_path, expert, capsys):
    out = tmp_path / "bc"
    argv = ["--expert", "halfcheetah_sac", "--episodes", "3", "--episode-steps", "50", "--out", str(out),
            "--max-steps", "40", "--eval-every", "20", "--eval-episodes", "1", "--no-progress"]  # fmt: skip
    main(argv)
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["algo"] == "SAC" and manifest["env_id"] == "HalfCheetah-v5" and manifest["critic_trained"] is False
    assert manifest["demonstrations"]["transitions"] == 150 and manifest["training"]["steps"] == 40
    assert manifest["reproduce"].startswith("python -m residual_mppi_gym.pipelines.imitation --expert halfcheetah_sac")
    assert np.isfinite(manifest["eval_return_mean"]) and set(manifest["versions"]) >= {"torch", "stable_baselines3"}
    prior = SB3Prior(SAC.load(out / "model.zip", device="cpu"))
    obs = torch.randn(8, 17, dtype=torch.float64)
    mode = prior.mode(obs)
    edge = torch.ones(8, 6, dtype=torch.float64)  # at the bound: clamped, still finite
    assert torch.all(mode.abs() <= 1.0)
    assert torch.isfinite(prior.log_prob(obs, mode)).all() and torch.isfinite(prior.log_prob(obs, edge)).all()
    # A rerun reuses the demonstrations; one asking for others is refused.
    capsys.readouterr()
    main(argv)
    assert "reusing" in capsys.readouterr().out
    with pytest.raises(ValueError, match="delete the demonstrations"):
        main([*argv[:3], "4", *argv[4:]])


def test_clear_errors(expert, tmp_path):
    env = short_cheetah(20)
    with pytest.raises(TypeError, match="must be a SAC model, got PPO"):
        make_clone(PPO("MlpPolicy", env), env)
    with pytest.raises(ValueError, match="at least 2 demonstration episodes"):
        behaviour_cloning(make_clone(expert, env), collect_demonstrations(expert, env, 1, progress=False))
    with pytest.raises(ValueError, match="shape"):
        make_clone(expert, gym.make("Pendulum-v1"))
    with pytest.raises(ValueError, match="val_fraction"):
        BehaviourCloningConfig(val_fraction=0.0)
    with pytest.raises(ValueError, match="episodes"):
        ImitationConfig(expert="halfcheetah_sac", episodes=1)
    with pytest.raises(TypeError, match="must be a SAC prior"):
        clone_expert(ImitationConfig(expert="swimmer_ppo", episodes=2), tmp_path / "a")
    with pytest.raises(FileNotFoundError, match="shipped"):
        clone_expert(ImitationConfig(expert="no_such_prior", episodes=2), tmp_path / "b")
    assert not any(tmp_path.iterdir())  # refused before writing anything


# -- the shipped clone ------------------------------------------------------------------------------
def test_shipped_halfcheetah_bc_loads_and_acts():
    model = load_prior("halfcheetah_bc")
    manifest = prior_manifest("halfcheetah_bc")
    assert manifest["expert"] == "halfcheetah_sac" and manifest["critic_trained"] is False
    assert manifest["eval_episodes"] == 10 and manifest["eval_return_mean"] > 1000
    prior = SB3Prior(model)
    env = gym.make("HalfCheetah-v5")
    obs, _ = env.reset(seed=0)
    total = 0.0
    for _ in range(50):
        action = prior.mode(torch.as_tensor(obs[None], dtype=torch.float32))[0].numpy()
        assert torch.isfinite(prior.log_prob(torch.as_tensor(obs[None]), torch.as_tensor(action[None]))).all()
        obs, reward, *_ = env.step(action)
        total += reward
    assert total > 0  # it runs forward


def test_the_loop_settings_are_declared_once_and_the_pipeline_clones_with_its_own(monkeypatch):
    """Issue 38 item 5: both trainers' configs are the one SupervisedTrainingConfig plus their own fields; the
    pipeline's cloning (its config's default and its command line's) is CLONING_TRAINING."""
    import dataclasses
    import inspect

    import residual_mppi_gym.pipelines.imitation as imitation
    from residual_mppi_gym.dynamics import DynamicsTrainingConfig
    from residual_mppi_gym.pipelines.cloning import CLONING_TRAINING
    from residual_mppi_gym.utils.early_stopping import SupervisedTrainingConfig

    shared = {f.name for f in dataclasses.fields(SupervisedTrainingConfig)}
    assert shared == {"batch_size", "learning_rate", "max_steps", "eval_every", "patience", "val_fraction", "grad_clip",
                      "seed", "progress"}  # fmt: skip
    for cls in (DynamicsTrainingConfig, BehaviourCloningConfig):
        assert issubclass(cls, SupervisedTrainingConfig)
        assert not shared & set(inspect.get_annotations(cls)), f"{cls.__name__} redeclares a shared field"
    assert (CLONING_TRAINING.max_steps, CLONING_TRAINING.eval_every, CLONING_TRAINING.patience) == (20_000, 500, 8)
    assert ImitationConfig(expert="halfcheetah_sac").training == CLONING_TRAINING
    seen = []

    def capture(config, *args, **kwargs):
        seen.append(config)
        raise SystemExit(0)

    monkeypatch.setattr(imitation, "clone_expert", capture)
    for argv in (["--expert", "halfcheetah_sac", "--out", "x"], ["--expert", "halfcheetah_sac", "--out", "x", "--seed", "3",
                 "--max-steps", "10", "--lr", "3e-4"]):  # fmt: skip
        with pytest.raises(SystemExit):
            imitation.main(argv)
    assert seen[0].training == CLONING_TRAINING
    assert seen[1].training == dataclasses.replace(CLONING_TRAINING, seed=3, max_steps=10, learning_rate=3e-4)


# -- an expert trained under VecNormalize: its statistics are carried, never dropped (issue 41) -------
@pytest.fixture(scope="module")
def normalized_expert(tmp_path_factory):
    """A SAC trained briefly under VecNormalize on Pendulum (θ̇'s var ~ 13: the statistics matter), saved as SB3 does."""
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import VecNormalize

    venv = VecNormalize(make_vec_env("Pendulum-v1", n_envs=1, seed=0), norm_reward=False)
    model = SAC("MlpPolicy", venv, learning_starts=50, policy_kwargs={"net_arch": [16, 16]}, seed=0, device="cpu")
    model.learn(300)
    with torch.no_grad():  # actions of order one, so that normalized and raw inputs act apart
        model.policy.actor.mu.weight.mul_(30.0)
    venv.training = False
    folder = tmp_path_factory.mktemp("expert")
    model.save(folder / "model.zip")
    venv.save(folder / "vecnormalize.pkl")
    return model, venv, folder


def test_the_expert_acts_through_its_statistics_and_the_demonstrations_stay_raw(normalized_expert, monkeypatch):
    model, venv, _ = normalized_expert
    seen = []
    predict = model.predict
    monkeypatch.setattr(model, "predict", lambda obs, **kw: seen.append(np.array(obs)) or predict(obs, **kw))
    data = collect_demonstrations(model, gym.make("Pendulum-v1", max_episode_steps=20), 2, seed=3, progress=False)
    raw = data.arrays()["obs"]  # the model's get_env() is its VecNormalize: it is found there
    np.testing.assert_allclose(np.stack(seen), venv.normalize_obs(raw), rtol=1e-5, atol=1e-6)
    assert not np.allclose(venv.normalize_obs(raw), raw, atol=0.1)  # the check discriminates: the stored ones are raw
    with pytest.raises(TypeError, match="vec_normalize= applies to an SB3 expert"):
        collect_demonstrations(SB3Prior(model), gym.make("Pendulum-v1", max_episode_steps=5), 1, vec_normalize=venv)


def test_the_clone_is_fitted_on_the_statistics_and_carries_them(normalized_expert):
    from residual_mppi_gym.pipelines.cloning import clone_pairs
    from residual_mppi_gym.priors import as_prior

    model, venv, _ = normalized_expert
    env = gym.make("Pendulum-v1", max_episode_steps=20)
    data = collect_demonstrations(model, env, 2, seed=0, progress=False)
    clone = make_clone(model, env, seed=0)  # the expert's get_env() holds them
    obs, _ = clone_pairs(clone, data, np.arange(len(data)), 1e-3)
    np.testing.assert_allclose(obs.numpy(), venv.normalize_obs(data.arrays()["obs"]), rtol=1e-5, atol=1e-6)
    assert as_prior(clone).statistics_source == "model.get_env()"  # the wrapper, the policy, the tuner find them
    plain = make_clone(SAC("MlpPolicy", "Pendulum-v1", policy_kwargs={"net_arch": [16, 16]}, device="cpu"), env)
    assert as_prior(plain).statistics_source is None  # an expert without statistics: nothing added


def test_clone_expert_writes_the_statistics_beside_the_clone(normalized_expert, tmp_path):
    import re

    from residual_mppi_gym.errors import UntrustedFileError
    from residual_mppi_gym.utils.integrity import sha256_file

    _, venv, folder = normalized_expert
    training = BehaviourCloningConfig(max_steps=20, eval_every=10, progress=False)
    config = ImitationConfig(expert=str(folder), env_id="Pendulum-v1", episodes=2, episode_steps=30, eval_episodes=1,
                             training=training)  # fmt: skip
    with pytest.raises(UntrustedFileError, match=re.escape(str(folder / "vecnormalize.pkl"))):
        clone_expert(config, tmp_path / "refused")  # the statistics file is named: it unpickles too
    out = tmp_path / "bc"
    manifest = clone_expert(config, out, trusted=True)
    assert manifest["vec_normalize"] == "vecnormalize.npz"
    assert manifest["files"]["vecnormalize.npz"]["sha256"] == sha256_file(out / "vecnormalize.npz")
    demonstrations = json.loads((out / "demonstrations.json").read_text())
    assert "normalized by its VecNormalize statistics" in demonstrations["observations"]
    prior = load_prior(path=out, trusted=True)
    assert "VecNormalize statistics of the files of" in repr(prior)
    np.testing.assert_allclose(prior.vec_normalize.obs_rms.mean, venv.obs_rms.mean)
    np.testing.assert_allclose(prior.vec_normalize.obs_rms.var, venv.obs_rms.var)
    assert manifest["demonstrations"]["transitions"] == 60 and np.isfinite(manifest["training"]["val_log_likelihood_expert"])
