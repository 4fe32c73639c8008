"""Residual-SAC (RQL) and Fulltask-SAC on stock SB3: rewards, initialisation, critic warm-up, resume, evaluation."""

from __future__ import annotations

import json
import math
import pickle

import numpy as np
import pytest
import torch
from stable_baselines3 import SAC
from stable_baselines3.common.callbacks import BaseCallback

from residual_mppi_gym.assets import load_prior
from residual_mppi_gym.eval.rl_baselines import evaluate_rl_baseline, load_rl_baseline
from residual_mppi_gym.pipelines.train_rl_baseline import (
    CriticWarmup,
    RLBaselineConfig,
    init_residual_actor,
    prior_entropy_coefficient,
    resolve_weights,
    train_rl_baseline,
    training_env_wrapper,
)
from residual_mppi_gym.tasks import get_task
from residual_mppi_gym.wrappers.residual_sac import ResidualPolicy

TASK = get_task("halfcheetah")
HIND_LEG = 2
#: Small networks and batches: the mechanics, not the learning, are under test.
TINY = {"policy_kwargs": {"net_arch": [16, 16]}, "batch_size": 16, "learning_starts": 10, "buffer_size": 2_000}


@pytest.fixture(scope="module")
def prior():
    return load_prior("halfcheetah_sac")


def _by_hand_log_prob(model, obs, action, eps=1e-3):
    """log π(u|x) of SB3's squashed Gaussian, written out: Gaussian of atanh(u) minus Σ log(1 − u² + 1e-6)."""
    x = torch.as_tensor(np.asarray(obs)[None], dtype=torch.float32)
    with torch.no_grad():
        mean, log_std, _ = model.actor.get_action_dist_params(x)
    u = np.clip(np.asarray(action, dtype=np.float64), -1 + eps, 1 - eps)  # the planner's (and wrapper's) clamp
    z, mu, ls = np.arctanh(u), mean[0].double().numpy(), log_std[0].double().numpy()
    gauss = -0.5 * ((z - mu) / np.exp(ls)) ** 2 - ls - 0.5 * math.log(2 * math.pi)
    return float(gauss.sum() - np.log(1 - np.tanh(z) ** 2 + 1e-6).sum())


def _residual_env(prior, weight=0.3):
    config = RLBaselineConfig(task="halfcheetah", prior_weight=weight)
    weights = resolve_weights(config, TASK, prior)
    return training_env_wrapper(config, TASK, prior, weights)(TASK.make_env())


def test_augmented_reward_is_prior_weight_log_prob_plus_addon_by_hand(prior):
    env = _residual_env(prior, weight=0.3)
    obs, _ = env.reset(seed=3)
    rng = np.random.default_rng(0)
    for i in range(6):
        residual = rng.uniform(-2.0, 2.0, size=6) if i % 2 else rng.normal(0, 0.1, size=6)  # some clipped, some not
        next_obs, reward, _, _, info = env.step(residual.astype(np.float32))
        mode = prior.predict(obs, deterministic=True)[0]
        executed = np.clip(mode + residual, -1.0, 1.0)
        assert np.allclose(info["executed_action"], executed, atol=1e-6)
        expected = 0.3 * _by_hand_log_prob(prior, obs, executed) - 10.0 * abs(next_obs[HIND_LEG])
        assert reward == pytest.approx(expected, rel=1e-4, abs=1e-3)
        assert reward == pytest.approx(0.3 * info["prior_log_prob"] + info["addon_reward"], rel=1e-6)
        obs = next_obs


def test_fulltask_reward_is_basic_weight_times_r_plus_addon():
    config = RLBaselineConfig(task="halfcheetah", method="fulltask")
    weights = resolve_weights(config, TASK, None)
    assert weights["ent_coef"] == "auto"
    env = training_env_wrapper(config, TASK, None, weights)(TASK.make_env())
    raw = TASK.make_env()
    env.reset(seed=1)
    raw.reset(seed=1)
    rng = np.random.default_rng(1)
    for _ in range(5):
        action = rng.uniform(-1, 1, size=6).astype(np.float32)
        next_obs, reward, *_ = env.step(action)
        _, basic, *_ = raw.step(action)
        assert reward == pytest.approx(TASK.basic_weight * basic - 10.0 * abs(next_obs[HIND_LEG]), rel=1e-5)


def test_prior_weight_defaults_to_omega_times_the_priors_entropy_coefficient(prior):
    alpha = float(prior.log_ent_coef.detach().exp())
    weights = resolve_weights(RLBaselineConfig(task="halfcheetah"), TASK, prior)
    assert prior_entropy_coefficient(prior) == pytest.approx(alpha)
    assert weights["prior_weight"] == pytest.approx(TASK.basic_weight * alpha) and weights["ent_coef"] == weights["prior_weight"]
    assert resolve_weights(RLBaselineConfig(task="halfcheetah", ent_coef="auto"), TASK, prior)["ent_coef"] == "auto"
    swimmer = get_task("swimmer")  # a PPO prior has no α: ω′ must be given
    with pytest.raises(ValueError, match="pass prior_weight"):
        resolve_weights(RLBaselineConfig(task="swimmer"), swimmer, swimmer.load_prior())
    with pytest.raises(ValueError, match="ent_coef must be"):
        RLBaselineConfig(task="halfcheetah", ent_coef="lots")


def _residual_sac(prior, seed=0):
    env = _residual_env(prior)
    model = SAC("MlpPolicy", env, seed=seed, ent_coef=0.1, **TINY)
    init_residual_actor(model, log_std=-1.7)
    return model, env


def test_zero_last_layer_starts_as_the_prior(prior):
    model, _ = _residual_sac(prior)
    policy = ResidualPolicy(model, prior, TASK.make_env().action_space)
    obs, _ = TASK.make_env().reset(seed=0)
    raw = TASK.make_env()
    raw.reset(seed=0)
    rng = np.random.default_rng(2)
    for _ in range(8):  # observations along a prior rollout with noise
        residual, _ = model.predict(obs, deterministic=True)
        assert np.array_equal(residual, np.zeros(6, dtype=np.float32))
        assert np.allclose(policy.predict(obs)[0], prior.predict(obs, deterministic=True)[0], atol=1e-6)
        obs, *_ = raw.step(np.clip(prior.predict(obs, deterministic=True)[0] + rng.normal(0, 0.3, 6), -1, 1))
    with torch.no_grad():
        _, log_std, _ = model.actor.get_action_dist_params(torch.zeros(3, 17))
    assert torch.allclose(log_std, torch.full_like(log_std, -1.7))


def _actor_state(model):
    return [p.detach().clone() for p in model.actor.parameters()]


def test_critic_warmup_freezes_the_actor_then_both_learn(prior):
    model, _ = _residual_sac(prior)
    actor0, critic0 = _actor_state(model), [p.detach().clone() for p in model.critic.parameters()]
    model.learn(total_timesteps=60, callback=CriticWarmup(60))  # 50 gradient steps after learning_starts=10
    assert all(torch.equal(a, b) for a, b in zip(actor0, _actor_state(model)))
    assert any(not torch.equal(a, b.detach()) for a, b in zip(critic0, model.critic.parameters()))
    model.learn(total_timesteps=20, callback=CriticWarmup(60), reset_num_timesteps=False)
    assert any(not torch.equal(a, b) for a, b in zip(actor0, _actor_state(model)))


class _Interrupt(BaseCallback):
    def __init__(self, at: int) -> None:
        super().__init__()
        self.at = at

    def _on_step(self) -> bool:
        if self.num_timesteps >= self.at:
            raise KeyboardInterrupt(f"interrupted at step {self.num_timesteps}")
        return True


def test_interrupted_run_resumes_from_its_checkpoint_and_evaluates(tmp_path, capsys):
    config = RLBaselineConfig(
        task="halfcheetah",
        total_steps=80,
        checkpoint_every=40,
        warmup_steps=20,
        eval_episodes=1,
        env_kwargs={"max_episode_steps": 30},
        algo_kwargs=TINY,
    )
    with pytest.raises(KeyboardInterrupt):
        train_rl_baseline(config, tmp_path, callbacks=[_Interrupt(60)])
    assert (tmp_path / "checkpoints" / "model_40_steps.zip").exists() and not (tmp_path / "model.zip").exists()
    # Still training (no manifest): its checkpoints load, what the manifest will say rebuilt from rl_baseline.json.
    early, unfinished = load_rl_baseline(tmp_path, steps=40, trusted=True)
    assert isinstance(early, ResidualPolicy) and unfinished["unfinished"] is True
    obs = np.stack([TASK.make_env().reset(seed=s)[0] for s in range(4)])
    early_actions = np.stack([early.predict(o, deterministic=True)[0] for o in obs])
    manifest = train_rl_baseline(config, tmp_path)
    assert "resuming from" in capsys.readouterr().out and manifest["train_steps_last_run"] == 40
    with open(tmp_path / "checkpoints" / "replay_buffer_80_steps.pkl", "rb") as f:  # our own file
        # 40 + 40, not 0 + 40: the first run's transitions came back with the checkpoint, every one of them
        # (an off-policy checkpoint is saved at the rollout's end, after SB3 stored the step's transition).
        assert pickle.load(f).pos == 80
    info = manifest["rl_baseline"]
    assert info["method"] == "residual" and info["prior"] == "halfcheetah_sac" and info["prior_weight"] > 0
    assert json.loads((tmp_path / "manifest.json").read_text())["sb3"] is not None
    with pytest.raises(ValueError, match="other settings"):
        train_rl_baseline(RLBaselineConfig(**{**config.__dict__, "prior_weight": 0.5}), tmp_path)

    policy, _ = load_rl_baseline(tmp_path, steps=40, trusted=True)
    assert isinstance(policy, ResidualPolicy)
    np.testing.assert_array_equal(np.stack([policy.predict(o, deterministic=True)[0] for o in obs]), early_actions)
    rebuilt = {k: v for k, v in unfinished.items() if k not in ("config", "unfinished")}
    assert rebuilt == {k: v for k, v in info.items() if k != "config"}  # the manifest's section, but for the settings
    results = evaluate_rl_baseline(tmp_path, [0], trusted=True)
    (r,) = results
    assert r.steps == 1000 and r.total == pytest.approx(r.basic + r.addon)  # the task's own env: full episodes


def test_an_unfinished_run_with_a_damaged_settings_file_is_reported(tmp_path):
    from residual_mppi_gym.errors import CorruptFileError

    (tmp_path / "rl_baseline.json").write_text('{"format": "residual_mppi_gym.rl_baseline/1", "settings": {"task": 3')
    with pytest.raises(CorruptFileError, match=r"rl_baseline\.json is not an RL-baseline settings file"):
        load_rl_baseline(tmp_path, steps=40, trusted=True)
    with pytest.raises(FileNotFoundError, match="expected an RL-baseline run's manifest"):
        load_rl_baseline(tmp_path / "elsewhere", trusted=True)
