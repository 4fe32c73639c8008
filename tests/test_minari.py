"""TransitionDataset <-> Minari: episodes, steps, terminations, truncations and the noise survive a round trip."""

import gymnasium as gym
import numpy as np
import pytest

from residual_mppi_gym.dynamics import TransitionDataset
from residual_mppi_gym.wrappers import ExplorationNoiseCollector

minari = pytest.importorskip("minari")


@pytest.fixture(autouse=True)
def local_root(tmp_path, monkeypatch):
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))


def chained(capacity, episodes, seed=0):
    """A dataset of chained episodes ``[(length, how it ends)]``, ends "terminated" / "truncated" / "reset"."""
    rng = np.random.default_rng(seed)
    space, act = gym.spaces.Box(-10, 10, (3,), np.float32), gym.spaces.Box(-1, 1, (2,), np.float32)
    data = TransitionDataset(space, act, capacity=capacity)
    for length, end in episodes:
        obs = rng.normal(size=3).astype(np.float32)
        for t in range(length):
            nxt = rng.normal(size=3).astype(np.float32)
            last = t == length - 1
            data.add(obs, rng.uniform(-1, 1, 2), nxt, float(rng.normal()), last and end == "terminated",
                     last and end == "truncated")  # fmt: skip
            obs = nxt
        data.end_episode()  # "reset": neither flag
    return data


def same(a, b):
    x, y = a.arrays(), b.arrays()
    for name in ("obs", "action", "next_obs", "reward", "terminated", "truncated", "step"):
        np.testing.assert_array_equal(x[name], y[name], err_msg=name)
    # episode ids may be renumbered, boundaries may not
    np.testing.assert_array_equal(np.diff(x["episode"]) != 0, np.diff(y["episode"]) != 0)


def test_round_trip_keeps_episodes_ends_and_a_cut_first_episode():
    data = chained(capacity=40, episodes=[(12, "terminated"), (15, "truncated"), (9, "reset"), (10, "terminated")])
    assert len(data) == 40 and data.arrays()["step"][0] == 6  # the ring buffer cut 6 steps off the first episode
    written = data.to_minari("test/chained-v0", metadata={"note": "hand-made"}, description="four episodes")
    assert written.total_episodes == 4 and written.total_steps == 40
    assert written.storage.metadata["description"] == "four episodes"
    again = TransitionDataset.from_minari("test/chained-v0")  # by id, from the local root
    same(data, again)
    assert again.num_windows(3) == data.num_windows(3)
    episode = next(written.iterate_episodes())
    assert episode.observations.shape == (7, 3) and episode.terminations[-1]  # 6 transitions: 7 observations
    from residual_mppi_gym.dynamics.minari_format import package_metadata

    entry = package_metadata(written)
    assert entry["note"] == "hand-made" and entry["first_steps"] == [6, 0, 0, 0]


def test_collector_noise_in_the_metadata_and_under_minaris_data_collector():
    from minari import DataCollector

    env = gym.make("Pendulum-v1", max_episode_steps=20)
    recorder = DataCollector(env)
    collector = ExplorationNoiseCollector(recorder, noise_std=0.3, seed=4)  # outside: Minari records the noisy action
    collector.reset(seed=1)
    for _ in range(40):
        *_, terminated, truncated, _ = collector.step(np.zeros(1, np.float32))
        if terminated or truncated:
            collector.reset()
    recorded = recorder.create_dataset("test/pendulum-noisy-v0", algorithm_name="ExplorationNoiseCollector")
    from residual_mppi_gym.dynamics.minari_format import add_metadata, package_metadata

    add_metadata(recorded, collector.noise_metadata())
    assert package_metadata(recorded) == {
        "collector": "ExplorationNoiseCollector",
        "noise": "gaussian",
        "noise_std": [0.3],
        "prior": None,
        "seed": 4,
    }
    from_recorder = TransitionDataset.from_minari(recorded)
    mine = collector.dataset
    np.testing.assert_allclose(from_recorder.arrays()["action"], mine.arrays()["action"])  # the executed actions
    np.testing.assert_allclose(from_recorder.arrays()["next_obs"], mine.arrays()["next_obs"], rtol=1e-6)
    assert from_recorder.arrays()["truncated"].sum() == 2
    # and the package's own dataset written with the same metadata
    written = mine.to_minari("test/pendulum-mine-v0", env="Pendulum-v1", metadata=collector.noise_metadata())
    assert package_metadata(written)["noise_std"] == [0.3]
    assert minari.load_dataset("test/pendulum-mine-v0").recover_environment().spec.id == "Pendulum-v1"


def test_dict_observations_are_minari_dicts_and_come_back_flat():
    space = gym.spaces.Dict(
        {"observation": gym.spaces.Box(-5, 5, (2,), np.float32), "goal": gym.spaces.Box(-5, 5, (1,), np.float32)}
    )
    act = gym.spaces.Box(-1, 1, (1,), np.float32)
    data = TransitionDataset(space, act, capacity=50)
    rng = np.random.default_rng(0)
    obs = {"observation": rng.normal(size=2).astype(np.float32), "goal": np.ones(1, np.float32)}
    for t in range(8):
        nxt = {"observation": rng.normal(size=2).astype(np.float32), "goal": np.ones(1, np.float32)}
        data.add(obs, rng.uniform(-1, 1, 1), nxt, 0.5, False, t == 7)
        obs = nxt
    written = data.to_minari("test/dict-v0")
    episode = next(written.iterate_episodes())
    assert set(episode.observations) == {"observation", "goal"} and episode.observations["observation"].shape == (9, 2)
    again = TransitionDataset.from_minari(written)
    assert again.observation_codec is not None and again.observation_codec.keys == data.observation_codec.keys
    same(data, again)


def test_clear_errors():
    space = gym.spaces.Box(-1, 1, (1,), np.float32)
    empty = TransitionDataset(space, space, capacity=5)
    with pytest.raises(ValueError, match="empty"):
        empty.to_minari("test/empty-v0")
    broken = TransitionDataset(space, space, capacity=5)
    broken.add(np.zeros(1), np.zeros(1), np.ones(1), 0.0, False, False)
    broken.add(np.full(1, 0.5), np.zeros(1), np.ones(1), 0.0, False, True)  # its obs is not the previous next_obs
    with pytest.raises(ValueError, match=r"does not chain at its step 0.*end_episode"):
        broken.to_minari("test/broken-v0")
    with pytest.raises(ValueError, match="step must be an int >= 0"):
        broken.begin_episode(-1)
