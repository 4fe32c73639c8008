"""Transition data, the MLP model, multi-step training, collection with noise, online fine-tuning."""

import gymnasium as gym
import numpy as np
import pytest
import torch

from residual_mppi_gym import MPPIConfig, ResidualMPPIWrapper
from residual_mppi_gym.dynamics import (
    DynamicsTrainingConfig,
    MLPDynamics,
    TransitionDataset,
    open_loop_error,
    train_dynamics,
)
from residual_mppi_gym.errors import CorruptFileError, SpaceMismatchError
from residual_mppi_gym.rewards.pendulum import torque_penalty
from residual_mppi_gym.wrappers import ExplorationNoiseCollector, OnlineDynamicsFinetuner, collect

BOX2 = gym.spaces.Box(-np.inf, np.inf, (2,), dtype=np.float32)
BOX1 = gym.spaces.Box(-1.0, 1.0, (1,), dtype=np.float32)


def fill(data, lengths, terminal="terminated"):
    """Episodes of the given lengths; obs encode (episode, step)."""
    for ep, length in enumerate(lengths):
        for t in range(length):
            last = t == length - 1
            data.add([ep, t], [0.0], [ep, t + 1], 1.0, terminated=last and terminal == "terminated",
                     truncated=last and terminal == "truncated")  # fmt: skip
        if terminal == "reset":
            data.end_episode()


# -- dataset ------------------------------------------------------------------------------------
@pytest.mark.parametrize("terminal", ["terminated", "truncated", "reset"])
def test_windows_never_cross_an_episode_boundary(terminal):
    data = TransitionDataset(BOX2, BOX1, capacity=100)
    fill(data, [5, 3, 1, 4], terminal)
    for horizon, expected in [(1, 13), (2, 4 + 2 + 0 + 3), (3, 3 + 1 + 0 + 2), (4, 2 + 0 + 0 + 1), (5, 1), (6, 0)]:
        assert data.num_windows(horizon) == expected
    batch = data.windows(data.window_starts(3), 3)
    ep, step = batch.obs[:, 0], batch.obs[:, 1]
    assert torch.all(batch.next_obs[:, :, 0] == ep[:, None])  # same episode throughout
    assert torch.all(batch.next_obs[:, :, 1] == step[:, None] + torch.arange(1, 4))  # consecutive


def test_ring_buffer_overwrites_the_oldest_and_keeps_windows_clean():
    data = TransitionDataset(BOX2, BOX1, capacity=7)
    fill(data, [5, 5])  # 10 transitions into 7 slots: episode 0 keeps steps 3-4
    assert len(data) == 7
    arrays = data.arrays()
    np.testing.assert_array_equal(arrays["episode"], [0, 0, 1, 1, 1, 1, 1])
    assert data.num_windows(2) == 1 + 4 and data.num_windows(5) == 1
    batch = data.windows(data.window_starts(5), 5)
    np.testing.assert_array_equal(batch.next_obs[0, :, 1].numpy(), [1, 2, 3, 4, 5])


def test_sample_windows_without_data_says_so():
    data = TransitionDataset(BOX2, BOX1)
    fill(data, [2])
    with pytest.raises(ValueError, match="no window of 3"):
        data.sample_windows(4, 3, np.random.default_rng(0))


def test_save_load_round_trip_and_appending_loses_nothing(tmp_path):
    path = tmp_path / "data.npz"
    data = TransitionDataset(BOX2, BOX1, capacity=50)
    fill(data, [4, 3])
    data.save(path)
    loaded = TransitionDataset.load(path, BOX2, BOX1)
    for key, value in data.arrays().items():
        np.testing.assert_array_equal(loaded.arrays()[key], value)
    fill(loaded, [2])  # continue collecting after a restart
    loaded.save(path)
    again = TransitionDataset.load(path)
    assert len(again) == 9 and again.num_windows(2) == 3 + 2 + 1
    assert sorted(again.episode_ids()) == [0, 1, 2]


def test_a_failed_save_leaves_the_previous_file_intact(tmp_path, monkeypatch):
    path = tmp_path / "data.npz"
    data = TransitionDataset(BOX2, BOX1)
    fill(data, [3])
    data.save(path)
    fill(data, [3])
    import residual_mppi_gym.utils.io as io_module

    def crash(fd):  # the bytes are written to the temporary file, then the disk fails
        raise OSError("disk full")

    monkeypatch.setattr(io_module.os, "fsync", crash)
    with pytest.raises(OSError, match="disk full"):
        data.save(path)
    monkeypatch.undo()
    assert len(TransitionDataset.load(path)) == 3
    assert [p.name for p in tmp_path.iterdir()] == ["data.npz"]  # no temporary file left behind


def test_corrupt_or_foreign_files_are_refused(tmp_path):
    data = TransitionDataset(BOX2, BOX1)
    fill(data, [3])
    good = tmp_path / "good.npz"
    data.save(good)
    truncated = tmp_path / "truncated.npz"
    truncated.write_bytes(good.read_bytes()[:200])
    with pytest.raises(CorruptFileError, match="not a readable TransitionDataset"):
        TransitionDataset.load(truncated)
    foreign = tmp_path / "foreign.npz"
    np.savez(foreign, x=np.zeros(3))
    with pytest.raises(CorruptFileError):
        TransitionDataset.load(foreign)
    with pytest.raises(SpaceMismatchError, match=r"observations of shape \(2,\), got one of shape \(3,\)"):
        TransitionDataset.load(good, observation_space=gym.spaces.Box(-1, 1, (3,)))


# -- model ----------------------------------------------------------------------------------------
def linear_data(steps=3000, seed=0, noise=1.0):
    rng = np.random.default_rng(seed)
    A, B = np.array([[0.9, 0.2], [-0.1, 0.95]]), np.array([[0.0], [0.5]])
    data = TransitionDataset(BOX2, BOX1)
    x = rng.normal(size=2)
    for t in range(steps):
        u = np.clip(rng.normal(0, noise, 1), -1, 1)
        x1 = A @ x + B @ u
        done = t % 100 == 99
        data.add(x, u, x1, 0.0, False, done)
        x = rng.normal(size=2) if done else x1
    return data, A, B


def test_tiny_model_recovers_a_linear_system():
    data, A, B = linear_data()
    torch.manual_seed(0)
    model = MLPDynamics(BOX2, BOX1, hidden=(32, 32), activation="relu")
    history = train_dynamics(model, data, DynamicsTrainingConfig(horizon=4, max_steps=1500, eval_every=250, progress=False))
    assert history.val[-1][1] < history.val[0][1]
    x = torch.tensor([[0.5, -0.3], [-1.0, 0.8]])
    u = torch.tensor([[0.4], [-0.7]])
    expected = x @ torch.as_tensor(A, dtype=torch.float32).T + u @ torch.as_tensor(B, dtype=torch.float32).T
    with torch.no_grad():
        np.testing.assert_allclose(model(x, u).numpy(), expected.numpy(), atol=0.05)
    assert open_loop_error(model, data, 8)[-1] < 0.05


def test_save_load_is_bit_identical_and_checks_spaces(tmp_path):
    data, *_ = linear_data(500)
    model = MLPDynamics(BOX2, BOX1, hidden=(16,))
    train_dynamics(model, data, DynamicsTrainingConfig(horizon=2, max_steps=20, eval_every=10, progress=False))
    path = tmp_path / "model.pt"
    model.save(path, note="test")
    loaded = MLPDynamics.load(path, BOX2, BOX1)
    x, u = torch.randn(64, 2), torch.rand(64, 1) * 2 - 1
    with torch.no_grad():
        assert torch.equal(model(x, u), loaded(x, u))
    assert loaded.hidden == (16,) and loaded.extra == {"note": "test"}
    with pytest.raises(SpaceMismatchError, match="observations of shape"):
        MLPDynamics.load(path, env=gym.make("Pendulum-v1"))
    bad = tmp_path / "bad.pt"
    bad.write_bytes(path.read_bytes()[:100])
    with pytest.raises(CorruptFileError, match="not a readable MLPDynamics"):
        MLPDynamics.load(bad)


def test_model_follows_the_planners_dtype():
    model = MLPDynamics(BOX2, BOX1, hidden=(8,))
    assert model(torch.zeros(3, 2, dtype=torch.float64), torch.zeros(3, 1, dtype=torch.float64)).dtype == torch.float64


def test_multi_step_training_beats_one_step_training_open_loop():
    # A system the one-step loss fits locally but whose errors compound; the same budget for both.
    data, *_ = linear_data(3000, seed=1)
    errors = {}
    for horizon in (1, 8):
        torch.manual_seed(0)
        model = MLPDynamics(BOX2, BOX1, hidden=(32, 32), activation="relu")
        train_dynamics(model, data, DynamicsTrainingConfig(horizon=horizon, max_steps=400, eval_every=100, progress=False))
        errors[horizon] = open_loop_error(model, data, 8)[-1]
    assert errors[8] < errors[1]


# -- collection and fine-tuning ------------------------------------------------------------------------
def test_collector_adds_gaussian_noise_of_the_stated_std(tmp_path):
    env = ExplorationNoiseCollector(gym.make("Pendulum-v1"), noise_std=0.3, seed=0, save_path=tmp_path / "d.npz", save_every=100)
    data = collect(env, lambda obs: np.zeros(1, dtype=np.float32), 450, progress=False)
    actions = data.arrays()["action"][:, 0]
    assert len(data) == 450 and abs(actions.mean()) < 0.05 and abs(actions.std() - 0.3) < 0.03
    assert data.arrays()["truncated"].sum() == 2  # two 200-step episodes ended
    assert len(TransitionDataset.load(tmp_path / "d.npz")) == 450  # flushed at the end


def test_collector_samples_the_priors_own_distribution(pendulum_sac):
    env = ExplorationNoiseCollector(gym.make("Pendulum-v1"), noise_std=None, prior=pendulum_sac, seed=0)
    env.reset(seed=0)
    pendulum_sac.set_random_seed(0)
    executed = [env.step(np.zeros(1, dtype=np.float32))[4]["executed_action"][0] for _ in range(30)]
    assert np.std(executed) > 0.05  # stochastic actions, not the given zeros
    with pytest.raises(ValueError, match="either noise_std"):
        ExplorationNoiseCollector(gym.make("Pendulum-v1"), noise_std=0.1, prior=pendulum_sac)


def test_finetuner_changes_the_model_the_planner_uses(pendulum_sac):
    env = gym.make("Pendulum-v1", max_episode_steps=30)
    model = MLPDynamics(env.observation_space, env.action_space, hidden=(32,))
    offline = collect(
        ExplorationNoiseCollector(gym.make("Pendulum-v1"), noise_std=0.5, seed=0), pendulum_sac, 300, progress=False
    )
    train_dynamics(model, offline, DynamicsTrainingConfig(horizon=4, max_steps=100, eval_every=50, progress=False))
    before = [p.detach().clone() for p in model.parameters()]
    planning = ResidualMPPIWrapper(env, pendulum_sac, torque_penalty(), model, config=MPPIConfig(horizon=3, samples=32))
    tuned = OnlineDynamicsFinetuner(planning, model, offline, every="episode")
    obs, _ = tuned.reset(seed=0)
    done = False
    while not done:
        obs, _, terminated, truncated, info = tuned.step(pendulum_sac.predict(obs, deterministic=True)[0])
        done = terminated or truncated
    assert len(tuned.histories) == 1 and len(offline) == 330
    np.testing.assert_allclose(offline.arrays()["action"][-1], info["executed_action"])  # the executed action is recorded
    assert any(not torch.equal(a, b) for a, b in zip(before, model.parameters()))
    assert planning.planner.dynamics.fn is model  # the planner plans with the tuned object


def test_focus_episodes_are_oversampled_in_training_batches(monkeypatch):
    data = TransitionDataset(BOX2, BOX1)
    fill(data, [50, 50, 50, 50, 50, 50, 50, 50, 50, 50])
    seen = []
    import residual_mppi_gym.dynamics.training as training

    real = training.multi_step_loss

    def spy(model, batch, discount):
        seen.append(batch.obs[:, 0].numpy().copy())  # obs[0] is the episode id
        return real(model, batch, discount)

    monkeypatch.setattr(training, "multi_step_loss", spy)
    cfg = DynamicsTrainingConfig(horizon=2, batch_size=100, max_steps=5, eval_every=100, val_fraction=0.0, progress=False)
    train_dynamics(MLPDynamics(BOX2, BOX1, hidden=(8,)), data, cfg, focus_episodes=np.array([9]), focus_fraction=0.5)
    share = np.mean(np.concatenate(seen) == 9)
    assert 0.5 <= share < 0.6  # half the batch, plus ep 9's 1/10 share of the uniform half
    with pytest.raises(ValueError, match="focus_fraction"):
        train_dynamics(MLPDynamics(BOX2, BOX1, hidden=(8,)), data, cfg, focus_episodes=np.array([9]), focus_fraction=1.5)
