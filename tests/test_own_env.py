"""The README's five steps with a prior of the user's own (a small SAC trained here), not a shipped one.

The README block itself (tests/test_docs.py) runs them with the shipped Pendulum SAC; this runs them with a
freshly trained SB3 model, whose zip SB3 wrote here, through to a saved and reloaded policy.
"""

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3 import SAC
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.evaluation import evaluate_policy

from residual_mppi_gym import MPPIConfig, ResidualMPPIPolicy
from residual_mppi_gym.dynamics import DynamicsTrainingConfig
from residual_mppi_gym.pipelines.learn_dynamics import LearnConfig, learn_dynamics
from residual_mppi_gym.tuning import TuningProblem, tune_config


def make_env():
    return gym.make("Pendulum-v1", max_episode_steps=30)


def one_way(obs, action, next_obs):
    return -2.0 * action.clamp(min=0.0).pow(2).sum(-1)


def test_the_five_steps_with_a_prior_trained_here(tmp_path, one_thread):
    # 1. the user's own prior: a few hundred steps of SAC, saved and loaded back as a user would
    sac = SAC("MlpPolicy", make_env(), learning_starts=100, policy_kwargs={"net_arch": [32, 32]}, seed=0)
    sac.learn(300)
    sac.save(tmp_path / "my_sac")
    prior = SAC.load(tmp_path / "my_sac.zip")  # the user's own file: SB3's own loader
    # 3. the model
    learn = LearnConfig(DynamicsTrainingConfig(max_steps=60, eval_every=20), hidden=(32, 32))
    model, report = learn_dynamics(make_env(), prior, steps=600, held_out=0.3, config=learn, addon=one_way, seed=0)
    assert report.train_transitions + report.heldout_transitions == 600
    assert report.open_loop_error[-1] < report.zero_model_error[-1]
    # 4. tuning: the first guess is trial 0, and the result is never worse than it on the tuning seeds
    guess = MPPIConfig(horizon=3, samples=32, noise_std=0.5, temperature=1.0, prior_weight=0.5)
    result = tune_config(TuningProblem(make_env, prior, one_way, model), base_config=guess, trials=3, episode_steps=30, seeds=[0])
    assert result.trials[0].hand_picked and result.trials[0].state == "complete"
    assert result.value >= result.hand_picked_value
    assert result.config.samples == guess.samples and result.config.horizon == guess.horizon  # no budget: K, T kept
    # 5. the policy: evaluated as SB3 models are, saved, loaded, planning the same
    policy = ResidualMPPIPolicy(prior, one_way, model, config=result.config)
    venv = make_vec_env(make_env, n_envs=2, seed=7)
    rewards, lengths = evaluate_policy(policy, venv, n_eval_episodes=2, return_episode_rewards=True)
    assert lengths == [30, 30] and all(np.isfinite(rewards))
    loaded = ResidualMPPIPolicy.load(policy.save(tmp_path / "one_way"), one_way, env=make_env())
    assert loaded.planner.config == result.config
    obs = np.stack([make_env().reset(seed=s)[0] for s in range(3)])
    policy.reset(0)
    loaded.reset(0)
    assert np.array_equal(policy.predict(obs)[0], loaded.predict(obs)[0])
    with torch.no_grad():  # the loaded prior is the trained one, weight for weight
        for a, b in zip(prior.policy.parameters(), loaded.planner.prior.policy.parameters(), strict=True):
            assert torch.equal(a, b)
