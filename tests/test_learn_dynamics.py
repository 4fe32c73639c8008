"""``learn_dynamics`` and ``residual-mppi learn-dynamics``: Pendulum vs the zero-change model, a Dict env, files, bad input."""

from __future__ import annotations

import dataclasses
import json

import gymnasium as gym
import numpy as np
import pytest
import torch

from residual_mppi_gym.cli import main as cli_main
from residual_mppi_gym.dynamics import MLPDynamics, open_loop_error
from residual_mppi_gym.dynamics.ranking import spearman, window_ranking
from residual_mppi_gym.errors import SpaceMismatchError, UnsupportedSpaceError
from residual_mppi_gym.pipelines.learn_checks import split_sizes
from residual_mppi_gym.pipelines.learn_dynamics import (
    LEARN_TRAINING,
    DynamicsReport,
    LearnConfig,
    collect_transitions,
    learn_dynamics,
    zero_model_error,
)
from residual_mppi_gym.rewards.pendulum import pendulum_reward, torque_penalty
from residual_mppi_gym.utils.integrity import sha256_file

pytestmark = pytest.mark.usefixtures("one_thread")

SMALL = LearnConfig(dataclasses.replace(LEARN_TRAINING, max_steps=300, eval_every=100), hidden=(64, 64))
TINY = LearnConfig(dataclasses.replace(LEARN_TRAINING, max_steps=20, eval_every=10), hidden=(32, 32))


@pytest.fixture(scope="module")
def pendulum_run(pendulum_sac):
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # module-scoped: before the one_thread fixture of each test
    try:
        env = gym.make("Pendulum-v1")
        model, report = learn_dynamics(env, pendulum_sac, 2000, config=SMALL, addon=pendulum_reward, seed=0)
        env.close()
    finally:
        torch.set_num_threads(threads)
    return model, report


def test_pendulum_model_is_far_better_than_predicting_no_change(pendulum_run):
    model, report = pendulum_run
    assert isinstance(model, MLPDynamics) and not model.training
    assert (report.train_transitions, report.heldout_transitions) == (1600, 400)  # held_out=0.2 of the steps
    assert (report.train_episodes, report.heldout_episodes) == (8, 2)  # Pendulum's 200-step episodes
    assert report.heldout_windows == 2 * (200 - 8 + 1)
    error, zero = np.array(report.open_loop_error), np.array(report.zero_model_error)
    assert error.shape == zero.shape == (8,) and np.all(np.isfinite(error))
    # The known answer: obs_{t+1} = obs_t is the model that learned nothing; a trained one is ~10x better.
    assert error[0] < 0.2 * zero[0]
    assert np.all(error < 0.5 * zero)
    assert error[-1] > error[0]  # open-loop errors compound
    assert np.all(np.array(report.open_loop_error_median) <= error)
    assert report.gradient_steps == 300 and report.best_step > 0 and report.best_val_loss is not None
    assert report.noise == "actions sampled from the prior's own distribution"


def test_the_report_is_frozen_summarised_and_json_able(pendulum_run):
    _, report = pendulum_run
    with pytest.raises(dataclasses.FrozenInstanceError):
        report.horizon = 3
    text = report.summary()
    assert (
        "1,600 training transitions (8 episodes, 0 ended by termination)" in text and "zero-change" in text and "Spearman" in text
    )
    data = json.loads(json.dumps(report.to_dict()))
    assert data["open_loop_error"] == list(report.open_loop_error) and data["ranking"]["windows"] == report.heldout_windows


def test_ranking_on_held_out_windows_beats_the_zero_change_model(pendulum_run):
    _, report = pendulum_run
    ranking = report.ranking
    assert ranking is not None and ranking.horizon == 8
    assert ranking.spearman > 0.95 and ranking.spearman > ranking.zero_model_spearman
    assert ranking.change_spearman > 0.5 and ranking.top_k_gain_share > 0.5


def test_window_ranking_known_answers(pendulum_sac):
    env = gym.make("Pendulum-v1")
    data = collect_transitions(env, pendulum_sac, 120, seed=5)

    def exact(obs, action):  # a "model" that knows every stored transition: the real next observation
        rows = {tuple(np.round(o, 5)): n for o, n in zip(data.arrays()["obs"], data.arrays()["next_obs"])}
        return torch.as_tensor(np.stack([rows[tuple(np.round(o, 5))] for o in obs.numpy()]))

    perfect = window_ranking(exact, data, pendulum_reward, 4)
    assert perfect.spearman == pytest.approx(1.0) and perfect.abs_bias < 1e-5
    assert perfect.change_spearman == pytest.approx(1.0) and perfect.top_k_gain_share == pytest.approx(1.0)
    # An add-on of the actions alone: every model ranks the windows as the data do, and the change is nothing.
    still = window_ranking(lambda obs, action: obs, data, torque_penalty(1.0), 4)
    assert still.spearman == pytest.approx(1.0) and np.isnan(still.change_spearman)
    assert spearman(np.array([3.0, 1.0, 2.0]), np.array([30.0, 10.0, 20.0])) == pytest.approx(1.0)


def test_a_dict_env_works_at_a_tiny_budget():
    from residual_mppi_gym.tasks import get_task

    task = get_task("pointmaze")
    env = task.make_env()
    model, report = learn_dynamics(env, task.load_prior(), 500, held_out=0.4, config=TINY, addon=task.addon_reward)
    assert model.observation_codec is not None and model.observation_codec.static_keys == ("desired_goal",)
    assert report.heldout_transitions == 200 and np.all(np.isfinite(report.open_loop_error))
    assert report.ranking is not None and report.ranking.windows > 0
    obs, _ = env.reset(seed=0)
    flat = torch.as_tensor(model.observation_codec.flatten(obs))[None]
    assert model(flat, torch.zeros(1, 2)).shape == flat.shape
    env.close()


def test_the_command_writes_a_model_and_manifest_like_the_shipped_ones(tmp_path):
    out = tmp_path / "pendulum_mlp"
    argv = ["learn-dynamics", "--env-id", "Pendulum-v1", "--prior", "pendulum_sac", "--steps", "600", "--held-out", "200",
            "--train-steps", "20", "--eval-every", "10", "--hidden", "32", "32", "--addon", "pendulum",
            "--out", str(out)]  # fmt: skip
    assert cli_main(argv) == 0
    assert sorted(p.name for p in out.iterdir()) == ["manifest.json", "model.pt"]
    env = gym.make("Pendulum-v1")
    model = MLPDynamics.load(out / "model.pt", env=env)
    assert model.hidden == (32, 32)
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["files"]["model.pt"]["sha256"] == sha256_file(out / "model.pt")
    assert manifest["reproduce"] == "residual-mppi " + " ".join(argv)
    assert manifest["env_id"] == "Pendulum-v1" and manifest["prior"]["name"] == "pendulum_sac"
    assert manifest["heldout"] == {"transitions": 200, "episodes": 1}
    assert len(manifest["open_loop_error_per_step"]) == 8 and manifest["report"]["ranking"]["horizon"] == 8
    assert set(manifest["versions"]) >= {"residual_mppi_gym", "torch", "gymnasium", "stable_baselines3", "numpy"}
    assert manifest["config"]["hidden"] == [32, 32] and manifest["config"]["train_steps"] == 20
    with pytest.raises(SpaceMismatchError):
        MLPDynamics.load(out / "model.pt", env=gym.make("MountainCarContinuous-v0"))


def test_zero_model_error_is_the_error_of_predicting_no_change(pendulum_sac):
    env = gym.make("Pendulum-v1")
    data = collect_transitions(env, pendulum_sac, 50, noise=0.0, seed=1)
    model = MLPDynamics(env.observation_space, env.action_space, hidden=(8,))
    model.fit_normalization(data)
    starts = data.window_starts(3)
    with torch.no_grad():  # a network whose output is -mean(Δ): x + Δ_pred = x, the zero-change model itself
        model.net[-1].weight.zero_()
        model.net[-1].bias.copy_(-model.delta_mean / model.delta_std)
    np.testing.assert_allclose(zero_model_error(model, data, 3, starts), open_loop_error(model, data, 3, starts), rtol=1e-5)


def test_on_a_mujoco_env_the_model_is_also_ranked_against_the_simulator():
    from residual_mppi_gym.assets import load_prior
    from residual_mppi_gym.tasks import get_task

    env = gym.make("HalfCheetah-v5", max_episode_steps=120)
    config = dataclasses.replace(TINY, simulator_samples=32, simulator_episodes=1)
    addon = get_task("halfcheetah").addon_reward
    _, report = learn_dynamics(env, load_prior("halfcheetah_sac"), 480, held_out=0.5, config=config, addon=addon, simulator=True)
    assert report.simulator is not None and report.simulator["states"] == 2  # kept at steps 25 and 75 of 120
    row = report.simulator["models"]["model"]
    assert -1 <= row["correlation"] <= 1 and np.isfinite(row["top_k_gain_share"])
    assert "against the simulator, 2 states" in report.summary()


# -- bad input -----------------------------------------------------------------------------------
def test_a_discrete_env_is_refused_saying_why(pendulum_sac):
    with pytest.raises(UnsupportedSpaceError, match=r"action space must be a gymnasium\.spaces\.Box, got Discrete\(2\)"):
        learn_dynamics(gym.make("CartPole-v1"), pendulum_sac, 1000)


def test_a_prior_of_other_spaces_is_refused_saying_what_to_change(pendulum_sac):
    with pytest.raises(SpaceMismatchError, match=r"prior was made for observations Box\(3,\), the env has Box\(2,\).*--prior"):
        learn_dynamics(gym.make("MountainCarContinuous-v0"), pendulum_sac, 1000)


def test_too_few_steps_for_the_held_out_split_are_refused(pendulum_sac):
    env = gym.make("Pendulum-v1")
    with pytest.raises(ValueError, match=r"steps=20 is too small for the held-out split.*give steps >= 38"):
        learn_dynamics(env, pendulum_sac, 20)
    with pytest.raises(ValueError, match=r"give held_out >= 8"):
        learn_dynamics(env, pendulum_sac, 100, held_out=3)
    with pytest.raises(ValueError, match=r"share of steps must lie in \(0, 1\)"):
        split_sizes(100, 1.5, 8)
    with pytest.raises(ValueError, match="noise must be a finite std >= 0"):
        learn_dynamics(env, pendulum_sac, 100, noise=-1.0)
    with pytest.raises(ValueError, match="give addon="):
        learn_dynamics(env, pendulum_sac, 100, simulator=True)
    with pytest.raises(ValueError, match="PendulumEnv is not a Gymnasium MujocoEnv"):
        learn_dynamics(env, pendulum_sac, 100, addon=pendulum_reward, simulator=True)


def test_simulator_true_on_a_mujoco_env_it_cannot_observe_is_refused_before_collecting(monkeypatch):
    """InvertedDoublePendulum is a MujocoEnv whose observation the simulator does not build: refused up front, not
    after the transitions were collected and the model trained (a newcomer lost 245 s so)."""
    from stable_baselines3 import SAC

    from residual_mppi_gym.pipelines import learn_dynamics as module

    def collected(*args, **kwargs):
        raise AssertionError("collected before refusing")

    monkeypatch.setattr(module, "collect_transitions", collected)
    env = gym.make("InvertedDoublePendulum-v5")
    prior = SAC("MlpPolicy", env, policy_kwargs={"net_arch": [8]}, seed=0)
    with pytest.raises(ValueError, match=r"builds the observations of HalfCheetah, .* not InvertedDoublePendulumEnv's"):
        learn_dynamics(env, prior, 100, addon=lambda o, a, n: n[:, 0], simulator=True)


def test_the_command_says_what_to_change(tmp_path, capsys):
    base = ["learn-dynamics", "--steps", "600", "--out", str(tmp_path / "out")]
    assert cli_main([*base, "--env-id", "CartPole-v1", "--prior", "pendulum_sac"]) == 2
    assert "must be a gymnasium.spaces.Box" in capsys.readouterr().err
    zip_file = tmp_path / "mine" / "model.zip"
    zip_file.parent.mkdir()
    zip_file.write_bytes(b"not read without --trusted")
    assert cli_main([*base, "--env-id", "Pendulum-v1", "--prior", str(zip_file)]) == 2
    assert "--trusted" in capsys.readouterr().err
    assert cli_main([*base, "--env-id", "Pendulum-v1", "--prior", "no_such_prior"]) == 2
    assert "neither a shipped prior" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


def test_report_fields_are_documented():
    documented = DynamicsReport.__doc__ or ""
    for field in dataclasses.fields(DynamicsReport):
        assert f"{field.name}:" in documented


def test_the_command_trains_an_ensemble_with_members(tmp_path):
    from residual_mppi_gym.dynamics import EnsembleDynamics
    from residual_mppi_gym.trust import load_model_file

    out = tmp_path / "pendulum_ensemble"
    argv = ["learn-dynamics", "--env-id", "Pendulum-v1", "--prior", "pendulum_sac", "--steps", "600", "--held-out", "200",
            "--train-steps", "20", "--eval-every", "10", "--hidden", "32", "32", "--members", "3", "--addon", "pendulum",
            "--out", str(out)]  # fmt: skip
    assert cli_main(argv) == 0
    env = gym.make("Pendulum-v1")
    model = load_model_file(out / "model.pt", env=env)
    assert isinstance(model, EnsembleDynamics) and model.size == 3 and model.hidden == (32, 32)
    assert model.in_data_disagreement is not None and model.in_data_disagreement > 0
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["model"].startswith("EnsembleDynamics of 3 MLPs") and manifest["config"]["members"] == 3
    assert len(manifest["open_loop_error_per_step"]) == 8  # measured on the ensemble, as for one model
    env.close()


def test_the_report_counts_the_episodes_that_ended_by_termination():
    """Known answer: of three episodes one terminates, one is truncated, one is cut by the data's end."""
    from residual_mppi_gym.dynamics import TransitionDataset

    data = TransitionDataset(gym.spaces.Box(-1, 1, (1,)), gym.spaces.Box(-1, 1, (1,)))
    z = np.zeros(1)
    for end in ("terminated", "truncated", None):
        for t in range(3):
            last = t == 2
            data.add(z, z, z, 0.0, terminated=last and end == "terminated", truncated=last and end == "truncated")
    assert len(data.episode_ids()) == 3 and data.terminated_episodes() == 1
