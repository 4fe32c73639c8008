"""Known models and rewards against the envs they describe; the task preset; the demo; prior training."""

import json

import gymnasium as gym
import numpy as np
import pytest
import torch

from residual_mppi_gym.assets import available_priors, load_prior, prior_manifest, prior_path
from residual_mppi_gym.cli import main as cli_main
from residual_mppi_gym.dynamics import PendulumDynamics
from residual_mppi_gym.errors import CorruptFileError
from residual_mppi_gym.pipelines.prior_config import PriorTrainingConfig
from residual_mppi_gym.pipelines.train_prior import train_prior
from residual_mppi_gym.rewards import WeightedSum
from residual_mppi_gym.rewards.pendulum import pendulum_reward
from residual_mppi_gym.tasks import get_task
from residual_mppi_gym.utils.integrity import seal_json


def test_pendulum_dynamics_and_reward_match_the_env_over_an_episode():
    env = gym.make("Pendulum-v1")
    obs, _ = env.reset(seed=4)
    f = PendulumDynamics()
    rng = np.random.default_rng(0)
    for _ in range(200):
        action = rng.uniform(-2.5, 2.5, 1).astype(np.float32)  # beyond the bounds: the env clips, so does the model
        nxt, reward, *_ = env.step(action)
        x = torch.as_tensor(obs[None], dtype=torch.float64)
        u = torch.as_tensor(action[None], dtype=torch.float64)
        np.testing.assert_allclose(f(x, u)[0].numpy(), nxt, atol=2e-5)
        assert pendulum_reward(x, u, f(x, u))[0].item() == pytest.approx(reward, abs=1e-4)
        obs = nxt


def test_weighted_sum_of_rewards():
    r = WeightedSum([(2.0, pendulum_reward), (-1.0, lambda x, u, x1: u[:, 0])])
    x, u = torch.tensor([[1.0, 0.0, 1.0]]), torch.tensor([[0.5]])
    assert r(x, u, x).item() == pytest.approx(2 * (-(0.1 + 0.00025)) - 0.5)
    with pytest.raises(ValueError):
        WeightedSum([])


def test_shipped_pendulum_prior_loads_and_acts_with_a_manifest():
    assert "pendulum_sac" in available_priors()
    manifest = prior_manifest("pendulum_sac")
    assert manifest["env_id"] == "Pendulum-v1" and manifest["algo"] == "SAC" and manifest["reproduce"]
    model = load_prior("pendulum_sac")
    action, _ = model.predict(np.array([1.0, 0.0, 0.0], dtype=np.float32), deterministic=True)
    assert action.shape == (1,)
    with pytest.raises(FileNotFoundError, match="shipped"):
        prior_path("nope")


def test_task_preset_is_usable_on_its_own():
    task = get_task("pendulum")
    env = task.make_env()
    obs, _ = env.reset(seed=0)
    x = torch.as_tensor(obs[None])
    u = torch.ones(1, 1)
    assert task.addon_reward(x, u, task.dynamics()(x, u)).shape == (1,)
    with pytest.raises(KeyError, match="available"):
        get_task("nope")


def test_demo_runs_and_prints_both_policies(capsys):
    assert cli_main(["demo", "--episodes", "1", "--samples", "16", "--horizon", "3", "--max-steps", "20"]) == 0
    out = capsys.readouterr().out
    assert "| prior" in out and "| residual-mppi" in out


def test_prior_training_checkpoints_and_resumes(tmp_path):
    cfg = PriorTrainingConfig(
        env_id="Pendulum-v1",
        algo="PPO",
        total_steps=128,
        checkpoint_every=64,
        eval_episodes=1,
        algo_kwargs={"n_steps": 64, "batch_size": 64},
    )
    manifest = train_prior(cfg, tmp_path)
    assert (tmp_path / "model.zip").exists() and (tmp_path / "checkpoints" / "model_128_steps.zip").exists()
    assert json.loads((tmp_path / "manifest.json").read_text())["eval_return_mean"] == manifest["eval_return_mean"]
    longer = PriorTrainingConfig(**{**cfg.__dict__, "total_steps": 256})
    resumed = train_prior(longer, tmp_path)  # resumes from step 128
    assert (tmp_path / "checkpoints" / "model_256_steps.zip").exists() and resumed["train_steps_last_run"] == 128
    written = (tmp_path / "manifest.json").read_bytes()
    assert train_prior(longer, tmp_path) == resumed  # finished: its manifest comes back, its training time kept
    assert (tmp_path / "manifest.json").read_bytes() == written
    (tmp_path / "model.zip").write_bytes(b"damaged")  # no longer the manifest's file: rebuilt from the checkpoint
    rebuilt = train_prior(longer, tmp_path)
    assert rebuilt["train_steps_last_run"] == 0 and (tmp_path / "model.zip").read_bytes() != b"damaged"


def test_shipped_halfcheetah_dynamics_model_loads_for_its_env():
    from residual_mppi_gym.assets import load_dynamics

    env = gym.make("HalfCheetah-v5")
    model = load_dynamics("halfcheetah_mlp", env=env)
    prior = load_prior("halfcheetah_sac")
    obs, _ = env.reset(seed=0)
    errors = []
    for t in range(150):  # on the prior's own states (the data it was trained on)
        action = prior.predict(obs, deterministic=True)[0]
        nxt, *_ = env.step(action)
        if t >= 50:
            with torch.no_grad():
                pred = model(torch.as_tensor(obs[None]), torch.as_tensor(action[None]))[0]
            errors.append((((pred - torch.as_tensor(nxt)) / model.obs_std) ** 2).mean().item())
        obs = nxt
    assert np.mean(errors) < 0.05  # its manifest reports 0.012 one step ahead on held-out noisy episodes
    with pytest.raises(Exception, match="observations of shape"):
        load_dynamics("halfcheetah_mlp", env=gym.make("Hopper-v5"))


def test_halfcheetah_prior_is_shipped_and_runs():
    manifest = prior_manifest("halfcheetah_sac")
    assert manifest["env_id"] == "HalfCheetah-v5" and manifest["total_steps"] == 300_000
    model = load_prior("halfcheetah_sac")
    env = gym.make("HalfCheetah-v5")
    obs, _ = env.reset(seed=0)
    total = 0.0
    for _ in range(100):
        obs, reward, *_ = env.step(model.predict(obs, deterministic=True)[0])
        total += reward
    assert total > 200  # it runs forward (~500 per 100 steps at its 5082 episode return)


def test_ant_prior_is_shipped_normalizes_and_walks_forward():
    from residual_mppi_gym.tasks import get_task

    task = get_task("ant")
    manifest = prior_manifest(task.prior)
    assert manifest["env_id"] == "Ant-v5" and manifest["vec_normalize"] == "vecnormalize.npz"
    model = task.load_prior()  # normalizes the 27-dim observation with the shipped statistics
    env = task.make_env()
    obs, _ = env.reset(seed=0)
    for _ in range(200):
        obs, _, terminated, _, info = env.step(model.predict(obs, deterministic=True)[0])
        assert not terminated
    assert info["x_position"] > 3.0  # ~1.6 m/s forward in its manifest's evaluation: ~16 m in these 10 s


@pytest.mark.slow
def test_dynamics_study_end_to_end_on_a_tiny_budget(tmp_path):
    from residual_mppi_gym.pipelines.dynamics_study import main as study

    args = ["--prior", str(prior_path("halfcheetah_sac")), "--out", str(tmp_path), "--steps", "600", "--train-steps", "10",
            "--samples", "16", "--episode-steps", "10", "--heldout-steps", "300", "--threads", "1"]  # fmt: skip
    study(args)
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert len(summary["multistep_noisy"]["open_loop_error"]) == 8
    assert set(summary["learned_vs_simulator"]) - {"seconds"} == {"prior", "learned", "simulator"}
    assert (tmp_path / "open_loop_error.png").stat().st_size > 1000
    study(args)  # resumes: every stage is already there


def test_every_shipped_prior_has_a_manifest_and_loads():
    for name in available_priors():
        manifest = prior_manifest(name)
        for key in ("env_id", "algo", "total_steps", "seed", "eval_return_mean", "reproduce"):
            assert key in manifest, (name, key)
        model = load_prior(name)
        env = gym.make(manifest["env_id"], **manifest.get("config", {}).get("env_kwargs", {}))
        obs, _ = env.reset(seed=0)
        assert env.action_space.contains(model.predict(obs, deterministic=True)[0])


def test_refill_collects_with_the_policy_and_leaves_it_unchanged():
    from stable_baselines3 import SAC

    from residual_mppi_gym.pipelines.replay_refill import refill_replay_buffer

    model = SAC("MlpPolicy", "Pendulum-v1", learning_starts=10, seed=0, verbose=0)
    model.learn(50)
    before = {k: v.clone() for k, v in model.policy.state_dict().items()}
    model.replay_buffer.reset()  # what a resume without its buffer file starts from
    refill_replay_buffer(model, 30)
    assert model.num_timesteps == 80 and model.replay_buffer.size() == 30 and model.gradient_steps == 1
    assert all(torch.equal(before[k], v) for k, v in model.policy.state_dict().items())  # no update
    model.learn(5, reset_num_timesteps=False)  # then training goes on
    assert not all(torch.equal(before[k], v) for k, v in model.policy.state_dict().items())


def test_a_checkpoint_without_its_replay_buffer_resumes_after_a_refill(tmp_path, capsys):
    cfg = PriorTrainingConfig(
        env_id="Pendulum-v1", algo="SAC", total_steps=200, checkpoint_every=100, eval_episodes=1,
        algo_kwargs={"learning_starts": 50},
    )  # fmt: skip
    train_prior(cfg, tmp_path)
    ckpt = tmp_path / "checkpoints"
    assert (ckpt / "replay_buffer_200_steps.pkl").exists()
    (ckpt / "replay_buffer_200_steps.pkl").unlink()  # only the model was kept
    longer = PriorTrainingConfig(**{**cfg.__dict__, "total_steps": 300})
    with pytest.raises(ValueError, match="refill_steps must be >= 0"):
        train_prior(longer, tmp_path, refill_steps=-1)
    capsys.readouterr()
    resumed = train_prior(longer, tmp_path, refill_steps=40)
    out, err = capsys.readouterr()
    assert "collecting 40 steps with its policy" in out
    assert "refill: 100%" in err and "40/40" in err and "SAC: 100%" in err and "60/60" in err  # plain tqdm bars
    assert resumed["buffer_refills"] == [{"at_steps": 200, "steps": 40}] and resumed["train_steps_last_run"] == 100
    assert (ckpt / "model_300_steps.zip").exists()
    from stable_baselines3 import SAC

    model = SAC.load(ckpt / "model_300_steps.zip")
    model.load_replay_buffer(ckpt / "replay_buffer_300_steps.pkl")
    assert model.num_timesteps == 300 and model.replay_buffer.size() == 100  # the refill's 40 + 60 trained steps
    with_buffer = train_prior(PriorTrainingConfig(**{**cfg.__dict__, "total_steps": 400}), tmp_path, refill_steps=40)
    assert with_buffer["buffer_refills"] == [{"at_steps": 200, "steps": 40}]  # its buffer was there: no new refill
    (ckpt / "buffer_refills.json").write_text('{"at_steps": 200}')
    with pytest.raises(CorruptFileError, match=r"buffer_refills\.json: this record of buffer refills file carries no SHA"):
        train_prior(PriorTrainingConfig(**{**cfg.__dict__, "total_steps": 500}), tmp_path)
    refills = {"format": "residual_mppi_gym.buffer_refills/1", "refills": {"at_steps": 200}}
    (ckpt / "buffer_refills.json").write_text(json.dumps(seal_json(refills)))  # sealed, but not what the trainer writes
    with pytest.raises(CorruptFileError, match=r"buffer_refills.json: expected a JSON list"):
        train_prior(PriorTrainingConfig(**{**cfg.__dict__, "total_steps": 500}), tmp_path)
    assert not (ckpt / "model_500_steps.zip").exists()  # refused before training
