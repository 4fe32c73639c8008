"""Warm starts (``init_from``): a run continues from a prior's networks; mismatches are refused; the actor can be held."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from residual_mppi_gym.assets import prior_manifest
from residual_mppi_gym.pipelines.prior_config import PriorTrainingConfig
from residual_mppi_gym.pipelines.train_prior import train_prior
from residual_mppi_gym.priors.loading import read_prior_folder
from residual_mppi_gym.priors.warm_start import source_path
from residual_mppi_gym.tasks import get_task

#: No gradient step within the run: the model is exactly the source's.
NO_UPDATES = {"learning_starts": 10_000, "batch_size": 16}


def _params(module: torch.nn.Module) -> dict[str, torch.Tensor]:
    return {k: v.detach().clone() for k, v in module.state_dict().items()}


def test_warm_start_without_updates_is_the_source_prior(tmp_path):
    config = PriorTrainingConfig(
        env_id="Pendulum-v1",
        total_steps=40,
        checkpoint_every=20,
        eval_episodes=1,
        algo_kwargs=NO_UPDATES,
        init_from="pendulum_sac",
    )
    manifest = train_prior(config, tmp_path / "run")
    source, _ = read_prior_folder(source_path("pendulum_sac").parent)
    trained, _ = read_prior_folder(tmp_path / "run", trusted=True)
    ours, theirs = _params(trained.policy), _params(source.policy)
    assert ours.keys() == theirs.keys() and any("critic_target" in k for k in ours)  # critics and targets came too
    for key in ours:
        assert torch.equal(ours[key], theirs[key]), key
    assert torch.equal(trained.log_ent_coef, source.log_ent_coef)
    shipped_sha = prior_manifest("pendulum_sac")["files"]["model.zip"]["sha256"]
    assert manifest["init_from"]["from"] == "pendulum_sac" and manifest["init_from"]["sha256"] == shipped_sha
    obs = np.array([0.3, -0.9, 1.5], dtype=np.float32)
    assert np.array_equal(trained.predict(obs, deterministic=True)[0], source.predict(obs, deterministic=True)[0])


def test_resumed_warm_start_keeps_its_record(tmp_path):
    base = {"env_id": "Pendulum-v1", "checkpoint_every": 20, "eval_episodes": 1, "algo_kwargs": NO_UPDATES}
    train_prior(PriorTrainingConfig(total_steps=20, init_from="pendulum_sac", **base), tmp_path / "run")
    first = json.loads((tmp_path / "run" / "checkpoints" / "init_from.json").read_text())["record"]  # sealed, wrapped
    manifest = train_prior(PriorTrainingConfig(total_steps=40, init_from="pendulum_sac", **base), tmp_path / "run")
    assert manifest["train_steps_last_run"] == 20  # resumed at 20, not started again from the source
    assert manifest["init_from"] == first


def test_critic_warmup_holds_the_actor_and_trains_the_critic(tmp_path):
    kwargs = {"learning_starts": 10, "batch_size": 16}
    config = PriorTrainingConfig(
        env_id="Pendulum-v1", total_steps=60, checkpoint_every=60, eval_episodes=1, algo_kwargs=kwargs,
        init_from="pendulum_sac", critic_warmup=60,
    )  # fmt: skip
    train_prior(config, tmp_path / "run")
    source, _ = read_prior_folder(source_path("pendulum_sac").parent)
    trained, _ = read_prior_folder(tmp_path / "run", trusted=True)
    for key, value in _params(source.actor).items():
        assert torch.equal(_params(trained.actor)[key], value), key
    moved = [k for k, v in _params(source.critic).items() if not torch.equal(_params(trained.critic)[k], v)]
    assert moved  # 50 critic updates changed it


def test_warm_start_refuses_another_env(tmp_path):
    config = PriorTrainingConfig(env_id="Pendulum-v1", total_steps=20, eval_episodes=1, init_from="hopper_sac")
    with pytest.raises(ValueError, match=r"observation_space is Box.*11.*the new run's env has Box.*3"):
        train_prior(config, tmp_path / "run")


def test_warm_start_refuses_another_algorithm(tmp_path):
    config = PriorTrainingConfig(env_id="Pendulum-v1", algo="TD3", total_steps=20, eval_episodes=1, init_from="pendulum_sac")
    with pytest.raises(ValueError, match="is a SAC model, expected one of the new run's algorithm TD3"):
        train_prior(config, tmp_path / "run")


def test_warm_start_refuses_other_network_sizes(tmp_path):
    kwargs = {"policy_kwargs": {"net_arch": [8, 8]}, **NO_UPDATES}
    config = PriorTrainingConfig(
        env_id="Pendulum-v1", total_steps=20, eval_episodes=1, algo_kwargs=kwargs, init_from="pendulum_sac"
    )
    with pytest.raises(ValueError, match="networks do not fit the new run's"):
        train_prior(config, tmp_path / "run")


def test_warm_start_refuses_to_drop_normalization(tmp_path):
    config = PriorTrainingConfig(
        env_id="Ant-v5", algo="PPO", total_steps=20, eval_episodes=1, env_kwargs=dict(get_task("ant").env_kwargs),
        init_from="ant_ppo",
    )  # fmt: skip
    with pytest.raises(ValueError, match=r"was trained on normalized observations: continue it with normalize=True"):
        train_prior(config, tmp_path / "run")


def test_unknown_source_names_the_shipped_priors(tmp_path):
    config = PriorTrainingConfig(env_id="Pendulum-v1", total_steps=20, eval_episodes=1, init_from="no_such_prior")
    with pytest.raises(FileNotFoundError, match=r"expected a shipped prior \(one of \[.*'pendulum_sac'"):
        train_prior(config, tmp_path / "run")


def test_critic_warmup_needs_an_off_policy_algorithm():
    with pytest.raises(ValueError, match="critic_warmup must be 0 or"):
        PriorTrainingConfig(env_id="Pendulum-v1", algo="PPO", critic_warmup=10)


def test_warm_start_from_a_checkpoint_file_loads_that_checkpoint(tmp_path):
    """A checkpoint zip of a run (not its final model.zip) is what starts the next run; it needs trusted=True."""
    from residual_mppi_gym.errors import UntrustedFileError

    base = {"env_id": "Pendulum-v1", "eval_episodes": 1, "algo_kwargs": {"learning_starts": 10, "batch_size": 16}}
    train_prior(PriorTrainingConfig(total_steps=40, checkpoint_every=20, init_from="pendulum_sac", **base), tmp_path / "a")
    checkpoint = tmp_path / "a" / "checkpoints" / "model_20_steps.zip"
    config = PriorTrainingConfig(
        total_steps=10, checkpoint_every=10, init_from=str(checkpoint), **{**base, "algo_kwargs": NO_UPDATES}
    )
    with pytest.raises(UntrustedFileError):
        train_prior(config, tmp_path / "b")
    train_prior(config, tmp_path / "b", trusted=True)
    ours, _ = read_prior_folder(tmp_path / "b", trusted=True)
    at_20, _ = read_prior_folder(checkpoint, algo="SAC", trusted=True)
    final, _ = read_prior_folder(tmp_path / "a", trusted=True)
    assert all(torch.equal(v, _params(at_20.policy)[k]) for k, v in _params(ours.policy).items())
    assert not all(torch.equal(v, _params(final.policy)[k]) for k, v in _params(ours.policy).items())
