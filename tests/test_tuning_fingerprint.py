"""A stored tuning study resumes only with the prior, model and rewards its trials were scored with."""

import copy
import functools

import numpy as np
import pytest
import torch

from residual_mppi_gym import MPPIConfig
from residual_mppi_gym.dynamics import MLPDynamics
from residual_mppi_gym.priors import SB3Prior
from residual_mppi_gym.rewards.pendulum import torque_penalty
from residual_mppi_gym.tasks import get_task
from residual_mppi_gym.tuning.fingerprint import DIGEST_DIGITS, component_digest

TINY = MPPIConfig(horizon=3, samples=16, noise_std=0.5, temperature=1.0, prior_weight=1.0, control_cost="none")


def _scaled(weight):
    def reward(obs, action, next_obs):
        return -weight * (action**2).sum(-1)

    return reward


def test_a_digest_follows_weights_statistics_code_and_values():
    import gymnasium as gym

    model = MLPDynamics(gym.spaces.Box(-1, 1, (3,)), gym.spaces.Box(-1, 1, (1,)), hidden=(8,))
    same = copy.deepcopy(model)
    digest = component_digest(model)
    assert len(digest) == DIGEST_DIGITS and component_digest(same) == digest
    with torch.no_grad():
        next(same.parameters()).add_(1e-3)
    assert component_digest(same) != digest  # retrained: another model

    assert component_digest(None) is None
    assert component_digest(torque_penalty()) == component_digest(torque_penalty())
    assert component_digest(_scaled(1.0)) != component_digest(_scaled(2.0))  # a closure's value
    assert component_digest(lambda o, a, n: a.sum(-1)) != component_digest(lambda o, a, n: -a.sum(-1))  # its code
    first, second = functools.partial(_scaled, 1.0), functools.partial(_scaled, 2.0)
    assert component_digest(first) != component_digest(second)

    class Weighted:  # statistics kept in a dict of arrays, as a prior's per-key ones are
        def __init__(self, scale):
            self.stats = {"a": (np.zeros(2), np.full(2, scale))}

        def __call__(self, obs, action, next_obs):
            return action.sum(-1)

    assert component_digest(Weighted(1.0)) == component_digest(Weighted(1.0))
    assert component_digest(Weighted(1.0)) != component_digest(Weighted(2.0))


def test_a_prior_without_its_observation_statistics_is_another_prior():
    from stable_baselines3 import PPO
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import VecNormalize

    venv = VecNormalize(make_vec_env("Pendulum-v1", n_envs=1, seed=0))
    venv.obs_rms.mean = np.array([0.5, -0.5, 2.0])
    model = PPO("MlpPolicy", make_vec_env("Pendulum-v1", n_envs=1, seed=0), n_steps=64, seed=0, device="cpu")
    raw, normalized = SB3Prior(model), SB3Prior(model, vec_normalize=venv)
    assert component_digest(SB3Prior(model)) == component_digest(raw)
    assert component_digest(normalized) != component_digest(raw)
    venv.obs_rms.mean = np.array([0.5, -0.5, 2.5])
    assert component_digest(SB3Prior(model, vec_normalize=venv)) != component_digest(normalized)


def test_resuming_a_study_with_another_model_is_refused_and_with_the_same_resumes(tmp_path):
    pytest.importorskip("optuna")
    from residual_mppi_gym.dynamics import PendulumDynamics
    from residual_mppi_gym.tuning import TuningProblem, tune_config

    task = get_task("pendulum")
    storage = f"sqlite:///{tmp_path / 'study.db'}"
    fast = {"base_config": TINY, "episode_steps": 10, "seeds": (0,), "storage": storage, "progress": False}
    first = tune_config(TuningProblem(task, dynamics=PendulumDynamics()), trials=2, **fast)
    again = tune_config(TuningProblem(task, dynamics=PendulumDynamics()), trials=2, study_name=first.study_name, **fast)
    assert again.trials == first.trials  # the same parts: resumed, nothing rerun
    other = TuningProblem(task, dynamics=PendulumDynamics(m=1.5))
    with pytest.raises(ValueError, match=r"made with other settings \(dynamics: '[0-9a-f]{12}' there, '[0-9a-f]{12}' here\)"):
        tune_config(other, trials=2, study_name=first.study_name, **fast)
