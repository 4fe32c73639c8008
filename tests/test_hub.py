"""RL Zoo / Hugging Face Hub priors from a local folder laid out as the Hub delivers it (no network)."""

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3 import SAC
from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

from residual_mppi_gym import MPPIConfig, ResidualMPPIPolicy
from residual_mppi_gym.assets import NormalizedSB3Model
from residual_mppi_gym.assets.hub import load_zoo_prior, snapshot_folder, zoo_files
from residual_mppi_gym.dynamics import PendulumDynamics
from residual_mppi_gym.errors import CorruptFileError, UntrustedFileError
from residual_mppi_gym.rewards.pendulum import torque_penalty

# What RL Zoo writes in config.yml: Python-object YAML tags, which a safe loader refuses (the loader never reads it).
CONFIG_YML = "!!python/object/apply:collections.OrderedDict\n- - - learning_starts\n    - 100\n"


def hub_repo(cache, name="sac-Pendulum-v1", revision="0123abcd", normalize=False):
    """A Hub cache entry ``models--sb3--<name>`` as huggingface_hub lays it out: refs/main and a snapshot."""
    repo = cache / f"models--sb3--{name}"
    snapshot = repo / "snapshots" / revision
    snapshot.mkdir(parents=True)
    (repo / "refs").mkdir()
    (repo / "refs" / "main").write_text(revision)
    model = SAC("MlpPolicy", "Pendulum-v1", seed=0, policy_kwargs={"net_arch": [16, 16]})
    model.save(snapshot / f"{name}.zip")
    (snapshot / "env_kwargs.yml").write_text("{}\n")
    (snapshot / "config.yml").write_text(CONFIG_YML)
    (snapshot / "train_eval_metrics.zip").write_bytes(b"PK\x05\x06" + bytes(18))  # another zip RL Zoo uploads
    vec = None
    if normalize:
        vec = VecNormalize(DummyVecEnv([lambda: gym.make("Pendulum-v1")]), norm_reward=False)
        vec.obs_rms.mean, vec.obs_rms.var = np.array([0.5, -0.2, 1.0]), np.array([0.3, 0.2, 4.0])
        vec.save(str(snapshot / "vec_normalize.pkl"))
    return snapshot, model, vec


def test_a_hub_repo_in_the_cache_loads_as_a_prior_and_plans(tmp_path):
    snapshot, model, _ = hub_repo(tmp_path)
    assert snapshot_folder("sb3/sac-Pendulum-v1", cache_dir=tmp_path) == snapshot
    with pytest.raises(UntrustedFileError, match="without trusted=True"):
        load_zoo_prior("sb3/sac-Pendulum-v1", cache_dir=tmp_path)
    prior = load_zoo_prior("sb3/sac-Pendulum-v1", cache_dir=tmp_path, trusted=True)
    assert (prior.zoo.algo, prior.zoo.env_id, prior.zoo.env_kwargs) == ("SAC", "Pendulum-v1", {})
    obs = np.array([[0.3, 0.9, -1.2], [-1.0, 0.1, 4.0]], dtype=np.float32)
    np.testing.assert_allclose(prior.predict(obs, deterministic=True)[0], model.predict(obs, deterministic=True)[0])
    policy = ResidualMPPIPolicy(prior, torque_penalty(2.0), PendulumDynamics(), config=MPPIConfig(horizon=3, samples=16))
    assert policy.predict(obs[0])[0].shape == (1,)


def test_normalized_agent_and_local_folder(tmp_path):
    snapshot, model, vec = hub_repo(tmp_path, normalize=True)
    prior = load_zoo_prior(snapshot, trusted=True)  # the folder itself
    assert isinstance(prior, NormalizedSB3Model)
    obs = np.array([0.3, 0.9, -1.2], dtype=np.float32)
    expected = model.predict(vec.normalize_obs(obs), deterministic=True)[0]
    np.testing.assert_allclose(prior.predict(obs, deterministic=True)[0], expected, rtol=1e-5)


def test_clear_errors(tmp_path):
    with pytest.raises(FileNotFoundError, match="not in the Hub cache"):
        snapshot_folder("sb3/ppo-Missing-v0", cache_dir=tmp_path)
    with pytest.raises(ValueError, match="'<org>/<name>'"):
        snapshot_folder("just-a-name", cache_dir=tmp_path)
    (tmp_path / "bad").mkdir()
    (tmp_path / "bad" / "model.zip").write_bytes(b"")
    with pytest.raises(CorruptFileError, match="<algo>-<EnvId>"):
        zoo_files(tmp_path / "bad")
    (tmp_path / "empty").mkdir()
    with pytest.raises(FileNotFoundError, match=r"no <algo>-<EnvId>\.zip"):
        zoo_files(tmp_path / "empty")
