"""The dynamics builder: a tiny Swimmer build, its manifest, loading with space checks, resuming."""

import json

import gymnasium as gym
import numpy as np
import pytest
import torch

from residual_mppi_gym.assets import ASSETS, load_dynamics
from residual_mppi_gym.dynamics import MLPDynamics, TransitionDataset, open_loop_error
from residual_mppi_gym.errors import SpaceMismatchError
from residual_mppi_gym.pipelines.build_dynamics import DynamicsBuildConfig, build_dynamics, collect_dataset, main
from residual_mppi_gym.tasks import get_task

TINY = ["--task", "swimmer", "--steps", "100", "--heldout-steps", "50", "--episode-steps", "50", "--train-steps", "20",
        "--eval-every", "10", "--no-progress"]  # fmt: skip


pytestmark = pytest.mark.usefixtures("one_thread")


@pytest.fixture(scope="module")
def tiny_build(tmp_path_factory):
    """A model folder and its data folder, apart (as for a shipped model)."""
    out, data = tmp_path_factory.mktemp("swimmer_model"), tmp_path_factory.mktemp("swimmer_data")
    main([*TINY, "--out", str(out), "--data", str(data)])
    return out, data


def test_tiny_build_writes_the_shipped_manifest_format(tiny_build):
    tiny_build, data = tiny_build
    assert sorted(p.name for p in tiny_build.iterdir()) == ["manifest.json", "model.pt"]
    assert sorted(p.name for p in data.iterdir()) == ["data.json", "heldout.npz", "train.npz"]
    manifest = json.loads((tiny_build / "manifest.json").read_text())
    shipped = json.loads((ASSETS / "dynamics" / "halfcheetah_mlp" / "manifest.json").read_text())
    assert set(manifest) >= set(shipped)  # data, env_id, machine, model, open_loop_error_heldout, reproduce, training
    assert set(manifest["training"]) >= set(shipped["training"])
    assert manifest["env_id"] == "Swimmer-v5" and manifest["prior"] == "swimmer_ppo"
    assert manifest["data"].startswith("100 transitions (2 episodes) of the shipped swimmer_ppo prior")
    assert manifest["training"]["loss"] == "multi-step, H=8, gamma=0.9" and manifest["training"]["gradient_steps"] == 20
    assert manifest["heldout"] == {"transitions": 50, "episodes": 1, "seed": 3}
    assert manifest["model"].startswith("MLPDynamics, 4x256 Mish")
    argv = [*TINY, "--out", str(tiny_build), "--data", str(data)]
    assert manifest["reproduce"] == "python -m residual_mppi_gym.pipelines.build_dynamics " + " ".join(argv)
    error = np.array(manifest["open_loop_error_per_step"])
    assert error.shape == (8,) and np.all(np.isfinite(error)) and error[-1] > error[0]  # open-loop errors compound
    median = np.array(manifest["open_loop_error_median_per_step"])
    assert median.shape == (8,) and np.all(median <= error)  # squared errors are skewed: median below mean


def test_the_reported_error_is_the_saved_models_on_the_heldout_episodes(tiny_build):
    tiny_build, data = tiny_build
    task = get_task("swimmer")
    env = task.make_env()
    model = MLPDynamics.load(tiny_build / "model.pt", env=env)
    assert model.hidden == (256, 256, 256, 256) and model.activation == "mish"
    heldout = TransitionDataset.load(data / "heldout.npz", env.observation_space, env.action_space)
    expected = json.loads((tiny_build / "manifest.json").read_text())["open_loop_error_per_step"]
    np.testing.assert_allclose(open_loop_error(model, heldout, 8), expected, rtol=1e-5)
    train = TransitionDataset.load(data / "train.npz", env.observation_space, env.action_space)
    assert len(train) == 100 and list(train.episode_ids()) == [0, 1]
    assert not np.allclose(train.arrays()["obs"][:50], heldout.arrays()["obs"])  # other seeds


def test_loading_checks_the_envs_spaces(tiny_build):
    with pytest.raises(SpaceMismatchError, match="observations"):
        MLPDynamics.load(tiny_build[0] / "model.pt", env=gym.make("HalfCheetah-v5"))


def test_rerun_reuses_the_data_and_refuses_other_data(tiny_build):
    out, data = tiny_build
    before = (data / "train.npz").stat().st_mtime_ns, (data / "heldout.npz").stat().st_mtime_ns
    main([*TINY, "--out", str(out), "--data", str(data)])
    assert ((data / "train.npz").stat().st_mtime_ns, (data / "heldout.npz").stat().st_mtime_ns) == before
    other = DynamicsBuildConfig(task="swimmer", steps=200, heldout_steps=50, episode_steps=50)
    with pytest.raises(ValueError, match="Use another --data/--out"):
        build_dynamics(other, out, data_dir=data)


def test_an_interrupted_collection_resumes(tmp_path):
    task, prior = get_task("swimmer"), get_task("swimmer").load_prior()
    path = tmp_path / "train.npz"
    first = collect_dataset(task, prior, path, 60, seed=1, episode_steps=50, progress=False)
    assert len(TransitionDataset.load(path)) == 60
    resumed = collect_dataset(task, prior, path, 100, seed=1, episode_steps=50, progress=False)
    assert len(resumed) == 100 and len(TransitionDataset.load(path)) == 100
    np.testing.assert_array_equal(resumed.arrays()["obs"][:60], first.arrays()["obs"])
    assert list(resumed.episode_ids()) == [0, 1, 2]  # 50 + 10 (cut short) + 40
    with pytest.raises(ValueError, match="more than the 80"):
        collect_dataset(task, prior, path, 80, seed=1, episode_steps=50, progress=False)


def test_config_errors_say_what_is_wrong(tmp_path):
    with pytest.raises(ValueError, match="must differ"):
        DynamicsBuildConfig(task="swimmer", collect_seed=3, heldout_seed=3)
    with pytest.raises(ValueError, match="episode_steps"):
        DynamicsBuildConfig(task="swimmer", episode_steps=4)
    with pytest.raises(ValueError, match="steps"):
        DynamicsBuildConfig(task="swimmer", steps=0)
    with pytest.raises(KeyError, match="unknown task"):
        build_dynamics(DynamicsBuildConfig(task="nope"), tmp_path / "nope")


def test_a_task_without_a_shipped_prior_stops_before_writing(tmp_path, monkeypatch):
    import residual_mppi_gym.assets as assets

    (tmp_path / "empty" / "priors").mkdir(parents=True)
    monkeypatch.setattr(assets, "ASSETS", tmp_path / "empty")
    with pytest.raises(FileNotFoundError, match="no shipped prior called 'ant_ppo'"):
        build_dynamics(DynamicsBuildConfig(task="ant"), tmp_path / "ant")
    assert not (tmp_path / "ant").exists()


def test_shipped_swimmer_model_loads_for_the_task():
    task = get_task("swimmer")
    env = task.make_env()
    model = load_dynamics("swimmer_mlp", env=env)
    assert isinstance(task.dynamics(), MLPDynamics)  # the task preset's default model
    obs, _ = env.reset(seed=0)
    action = env.action_space.sample()
    pred = model(torch.as_tensor(obs[None]), torch.as_tensor(action[None]))
    assert pred.shape == (1, 8) and torch.isfinite(pred).all()
    manifest = json.loads((ASSETS / "dynamics" / "swimmer_mlp" / "manifest.json").read_text())
    assert manifest["env_id"] == "Swimmer-v5" and len(manifest["open_loop_error_per_step"]) == 8


def test_another_shipped_prior_collects_the_data_and_is_recorded(tmp_path):
    """``--prior``: a model for a prior the task does not use yet (hopper_sac, the hopper task's earlier prior)."""
    argv = ["--task", "hopper", "--prior", "hopper_sac", "--steps", "60", "--heldout-steps", "30", "--episode-steps", "30",
            "--train-steps", "2", "--eval-every", "1", "--no-progress", "--out", str(tmp_path / "m")]  # fmt: skip
    main(argv)
    manifest = json.loads((tmp_path / "m" / "manifest.json").read_text())
    assert manifest["prior"] == "hopper_sac" and get_task("hopper").prior != "hopper_sac"
    assert manifest["data"].startswith("60 transitions") and "of the shipped hopper_sac prior" in manifest["data"]
    assert json.loads((tmp_path / "m" / "data.json").read_text())["prior"] == "hopper_sac"
    # the data are that prior's: its first sampled episode, replayed with the same seed, gives the same actions
    data = TransitionDataset.load(tmp_path / "m" / "train.npz")
    task = get_task("hopper")
    from residual_mppi_gym.assets import load_prior

    again = collect_dataset(task, load_prior("hopper_sac"), tmp_path / "again.npz", 60, seed=1, episode_steps=30,
                            progress=False)  # fmt: skip
    np.testing.assert_array_equal(again.arrays()["action"], data.arrays()["action"])
    with pytest.raises(FileNotFoundError, match="no shipped prior called 'nope'"):
        build_dynamics(DynamicsBuildConfig(task="hopper", prior="nope"), tmp_path / "nope")
    assert not (tmp_path / "nope").exists()


def test_an_ensemble_builds_from_the_same_data(tiny_build, tmp_path):
    """``--members 2`` with ``--data`` of a single model's build: the same datasets, an EnsembleDynamics of 2 MLPs."""
    from residual_mppi_gym.dynamics import EnsembleDynamics

    _, data = tiny_build
    before = (data / "train.npz").stat().st_mtime_ns
    main([*TINY, "--members", "2", "--out", str(tmp_path), "--data", str(data)])
    assert (data / "train.npz").stat().st_mtime_ns == before  # no new collection
    manifest = json.loads((tmp_path / "manifest.json").read_text())
    assert manifest["model"].startswith("EnsembleDynamics of 2 MLPs") and manifest["config"]["members"] == 2
    env = get_task("swimmer").make_env()
    model = EnsembleDynamics.load(tmp_path / "model.pt", env=env)
    heldout = TransitionDataset.load(data / "heldout.npz", env.observation_space, env.action_space)
    assert model.size == 2
    np.testing.assert_allclose(open_loop_error(model, heldout, 8), manifest["open_loop_error_per_step"], rtol=1e-5)
