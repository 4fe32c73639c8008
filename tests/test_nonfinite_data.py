"""Non-finite data never trains a model, and a non-finite model is never returned or saved (issue 37).

Every way into a :class:`TransitionDataset` (``add``, ``extend``, ``load``, ``from_minari``) refuses a row
holding NaN, inf or a value beyond float32's range with an error naming the row and the field, or with
``nonfinite="skip"`` leaves it out and counts it. Training refuses such data and never hands back a model
whose weights or statistics are not finite; ``save`` refuses to write one.
"""

from __future__ import annotations

import dataclasses
import json

import gymnasium as gym
import numpy as np
import pytest
import torch

from residual_mppi_gym.dynamics import DynamicsTrainingConfig, MLPDynamics, TransitionDataset, train_dynamics
from residual_mppi_gym.errors import CorruptFileError, NonFiniteDataError, NonFiniteFileError, NonFiniteModelError
from residual_mppi_gym.utils.finite import nonfinite_tensors
from residual_mppi_gym.utils.torch_files import save_payload

OBS = gym.spaces.Box(-10.0, 10.0, (3,), np.float32)
ACT = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
DICT_OBS = gym.spaces.Dict(
    {"observation": gym.spaces.Box(-5, 5, (2,), np.float32), "goal": gym.spaces.Box(-5, 5, (1,), np.float32)}
)
BAD = {"nan": np.nan, "inf": np.inf, "-inf": -np.inf, "float32-overflow": 1e39}
FIELDS = ("obs", "action", "next_obs", "reward")
ROW = 3
FAST = DynamicsTrainingConfig(horizon=2, max_steps=20, eval_every=10, batch_size=8, val_fraction=0.0, progress=False)


def transition(t: int, rng: np.random.Generator) -> dict:
    return {
        "obs": rng.normal(size=3).astype(np.float32),
        "action": rng.uniform(-1, 1, 2).astype(np.float32),
        "next_obs": rng.normal(size=3).astype(np.float32),
        "reward": float(rng.normal()),
    }


def filled(rows: int = 20, episode: int = 10) -> TransitionDataset:
    """``rows`` finite transitions in episodes of ``episode`` steps."""
    rng = np.random.default_rng(0)
    data = TransitionDataset(OBS, ACT, capacity=100)
    for t in range(rows):
        data.add(**transition(t, rng), terminated=False, truncated=t % episode == episode - 1)
    return data


def poisoned(field: str, value: float, row: int = ROW, rows: int = 20) -> TransitionDataset:
    """A finite dataset whose stored ``field`` at ``row`` is set to ``value`` by hand (what no add lets through)."""
    data = filled(rows)
    array = data._data[field]
    if array.ndim == 1:
        array[row] = value
    else:
        array[row, 1] = value
    return data


# -- add ------------------------------------------------------------------------------------------
@pytest.mark.parametrize("value", BAD.values(), ids=BAD.keys())
@pytest.mark.parametrize("field", FIELDS)
def test_add_refuses_a_nonfinite_field_naming_the_row_and_the_field(field, value):
    data = filled(ROW)
    rng = np.random.default_rng(1)
    bad = transition(ROW, rng)
    if field == "reward":
        bad["reward"] = value
    else:
        bad[field] = bad[field].astype(np.float64)
        bad[field][1] = value
    with pytest.raises(NonFiniteDataError, match=rf"row {ROW} \(episode 0, step {ROW}\)") as caught:
        data.add(**bad, terminated=False, truncated=False)
    message = str(caught.value)
    assert ("reward = " if field == "reward" else f" {field}[1] = ") in message, message
    assert "nonfinite=" in message  # says what to do
    assert len(data) == ROW  # nothing was stored
    data.add(**bad, terminated=False, truncated=False, nonfinite="skip")
    assert len(data) == ROW and data.skipped_nonfinite == 1


def test_add_names_the_key_of_a_dict_observation():
    data = TransitionDataset(DICT_OBS, ACT)
    good = {"observation": np.zeros(2, np.float32), "goal": np.ones(1, np.float32)}
    bad = {"observation": np.array([0.0, np.inf], np.float32), "goal": np.ones(1, np.float32)}
    with pytest.raises(NonFiniteDataError, match=r"next_obs\['observation'\]\[1\] = inf"):
        data.add(good, np.zeros(2), bad, 0.0, False, False)
    with pytest.raises(NonFiniteDataError, match=r"obs\['goal'\]\[0\] = nan"):
        data.add({**good, "goal": np.full(1, np.nan, np.float32)}, np.zeros(2), good, 0.0, False, False)


def test_skip_mode_counts_and_no_window_spans_a_skipped_step():
    rng = np.random.default_rng(0)
    data = TransitionDataset(OBS, ACT)
    for t in range(10):
        step = transition(t, rng)
        if t in (3, 7):
            step["obs"][0] = np.nan
        data.add(**step, terminated=False, truncated=t == 9, nonfinite="skip")
    assert len(data) == 8 and data.skipped_nonfinite == 2
    np.testing.assert_array_equal(data.arrays()["step"], [0, 1, 2, 4, 5, 6, 8, 9])
    assert data.num_windows(3) == 2  # 0-2 and 4-6: none across a gap
    assert not data.nonfinite_rows().any()
    with pytest.raises(ValueError, match='"raise" or "skip"'):
        data.add(**transition(0, rng), terminated=False, truncated=False, nonfinite="ignore")


# -- extend, load -------------------------------------------------------------------------------
@pytest.mark.parametrize("field", FIELDS)
def test_extend_refuses_nonfinite_rows_of_the_other_dataset_or_skips_them(field):
    other = poisoned(field, np.nan)
    data = filled(5)
    with pytest.raises(NonFiniteDataError, match=rf"the other dataset: row {ROW} \(episode 0, step {ROW}\).*{field}"):
        data.extend(other)
    assert len(data) == 5  # nothing was added
    assert data.extend(other, nonfinite="skip") == 1
    assert len(data) == 5 + 19 and data.skipped_nonfinite == 1 and not data.nonfinite_rows().any()


@pytest.mark.parametrize("value", [np.nan, np.inf], ids=["nan", "inf"])
@pytest.mark.parametrize("field", FIELDS)
def test_a_file_with_a_nonfinite_row_and_an_intact_checksum_is_refused_at_load(field, value, tmp_path):
    path = tmp_path / "data.npz"
    poisoned(field, value).save(path)  # the dataset's own save: the checksum is valid, only the finiteness check refuses
    with pytest.raises(NonFiniteFileError, match=rf"data.npz: row {ROW} \(episode 0, step {ROW}\)") as caught:
        TransitionDataset.load(path)
    assert isinstance(caught.value, CorruptFileError) and isinstance(caught.value, NonFiniteDataError)
    assert f"{field}" in str(caught.value) and 'nonfinite="skip"' in str(caught.value)
    loaded = TransitionDataset.load(path, nonfinite="skip")
    assert len(loaded) == 19 and loaded.skipped_nonfinite == 1 and not loaded.nonfinite_rows().any()
    assert loaded.num_windows(2) == filled().num_windows(2) - 2  # the windows through row 3 are gone


# -- training and saving ------------------------------------------------------------------------
@pytest.mark.parametrize("field", FIELDS)
def test_train_dynamics_refuses_a_dataset_with_a_nonfinite_row(field):
    model = MLPDynamics(OBS, ACT, hidden=(8,))
    before = {k: v.clone() for k, v in model.state_dict().items()}
    with pytest.raises(NonFiniteDataError, match=rf"row {ROW} \(episode 0, step {ROW}\).*{field}"):
        train_dynamics(model, poisoned(field, np.nan), FAST)
    for key, value in model.state_dict().items():
        assert torch.equal(value, before[key]), key  # normalisation was not fitted on it


def test_train_dynamics_skip_mode_trains_on_the_rest_and_counts():
    model = MLPDynamics(OBS, ACT, hidden=(8,))
    history = train_dynamics(model, poisoned("next_obs", np.nan), FAST, nonfinite="skip")
    assert history.skipped_nonfinite == 1 and history.steps == FAST.max_steps
    assert not nonfinite_tensors(dict(model.state_dict()))


def test_training_that_diverges_raises_and_gives_back_the_weights():
    torch.manual_seed(0)
    model = MLPDynamics(OBS, ACT, hidden=(8,))
    model.fit_normalization(filled())
    before = {k: v.clone() for k, v in model.state_dict().items()}
    config = DynamicsTrainingConfig(
        horizon=1, max_steps=3, eval_every=3, batch_size=8, val_fraction=0.0, learning_rate=1e30, progress=False
    )
    data = filled()
    data._data["next_obs"][5] = 3e38  # finite, but the loss and the update overflow
    with pytest.raises(NonFiniteModelError, match="the trained MLPDynamics has non-finite") as caught:
        train_dynamics(model, data, dataclasses.replace(config, fit_normalization=False))
    assert caught.value.history is not None and caught.value.history.steps == 3
    for key, value in model.state_dict().items():
        assert torch.equal(value, before[key]), key


@pytest.mark.filterwarnings("ignore::RuntimeWarning")  # numpy: overflow and invalid value in float32
def test_normalisation_beyond_float32_is_refused():
    data = filled()
    data._data["obs"][:] = -3e38  # every value finite; Δ = next_obs − obs is not, in float32
    data._data["next_obs"][:] = 3e38
    model = MLPDynamics(OBS, ACT, hidden=(8,))
    before = {k: v.clone() for k, v in model.state_dict().items()}
    with pytest.raises(NonFiniteModelError, match=r"normalisation fitted on the data .*delta_mean"):
        train_dynamics(model, data, FAST)
    for key, value in model.state_dict().items():
        assert torch.equal(value, before[key]), key


@pytest.mark.parametrize("tensor", ["net.0.weight", "obs_std"])
def test_a_model_with_a_nan_weight_or_statistic_cannot_be_saved(tensor, tmp_path):
    model = MLPDynamics(OBS, ACT, hidden=(8,))
    with torch.no_grad():
        model.state_dict()[tensor].view(-1)[0] = float("nan")
    path = tmp_path / "model.pt"
    with pytest.raises(NonFiniteModelError, match=rf"state_dict\['{tensor}'\]"):
        model.save(path)
    assert not path.exists()


def test_save_payload_refuses_any_nonfinite_tensor_or_array(tmp_path):
    with pytest.raises(NonFiniteModelError, match=r"extra\['curve'\]\[1\]"):
        save_payload(tmp_path / "x.pt", {"extra": {"curve": [np.zeros(2), np.array([np.inf])]}, "ok": torch.zeros(2)})
    save_payload(tmp_path / "y.pt", {"steps": torch.arange(3), "low": [-float("inf")]})  # ints and plain floats are data
    assert (tmp_path / "y.pt").exists()


def test_the_split_model_with_a_nan_weight_cannot_be_saved(tmp_path):
    from residual_mppi_gym.envs import RACETRACK_ID
    from residual_mppi_gym.racing.split import SplitStateDynamics

    env = gym.make(RACETRACK_ID)
    model = SplitStateDynamics.for_env(env, hidden=(8,))
    env.close()
    with torch.no_grad():
        next(model.parameters()).view(-1)[0] = float("inf")
    with pytest.raises(NonFiniteModelError, match="state_dict"):
        model.save(tmp_path / "split.pt")
    assert not (tmp_path / "split.pt").exists()


def test_behaviour_cloning_refuses_nonfinite_demonstrations():
    from stable_baselines3 import SAC

    from residual_mppi_gym.pipelines.cloning import BehaviourCloningConfig, behaviour_cloning

    env = gym.make("Pendulum-v1")
    data = TransitionDataset(env.observation_space, env.action_space)
    rng = np.random.default_rng(0)
    for t in range(40):
        x = rng.normal(size=3).astype(np.float32)
        data.add(x, np.tanh(x[:1]), x, 0.0, False, t % 10 == 9)
    data._data["action"][12] = np.nan
    with pytest.raises(NonFiniteDataError, match=r"demonstrations: row 12 \(episode 1, step 2\).*action\[0\] = nan"):
        behaviour_cloning(SAC("MlpPolicy", env, seed=0), data, BehaviourCloningConfig(max_steps=2, eval_every=1, progress=False))


def test_the_collector_skips_a_reward_beyond_float32_instead_of_storing_inf():
    from residual_mppi_gym.wrappers import ExplorationNoiseCollector

    class HugeReward(gym.Wrapper):
        def step(self, action):
            obs, _, terminated, truncated, info = self.env.step(action)
            return obs, 1e39, terminated, truncated, info

    collector = ExplorationNoiseCollector(HugeReward(gym.make("Pendulum-v1")), noise_std=0.0)
    collector.reset(seed=0)
    *_, info = collector.step(np.zeros(1, np.float32))
    assert info["transition_skipped"] and collector.skipped_nonfinite == 1 and len(collector.dataset) == 0


# -- Minari -------------------------------------------------------------------------------------
@pytest.fixture
def minari_root(tmp_path, monkeypatch):
    pytest.importorskip("minari")
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    return tmp_path / "minari"


def minari_dataset(dataset_id: str, nan: tuple[str, int] | None = None, steps: int = 5, episodes: int = 2):
    """A Minari dataset of ``episodes`` finite episodes; ``nan=(array, flat index)`` poisons episode 1's array."""
    import minari
    from minari.data_collector import EpisodeBuffer

    buffers = []
    for i in range(episodes):
        rng = np.random.default_rng(i)
        arrays = {
            "observations": rng.normal(size=(steps + 1, 3)).astype(np.float32),
            "actions": rng.uniform(-1, 1, (steps, 2)).astype(np.float32),
            "rewards": rng.normal(size=steps),
        }
        if nan is not None and i == 1:
            arrays[nan[0]].flat[nan[1]] = np.nan
        ends = np.zeros(steps, bool)
        ends[-1] = True
        buffers.append(EpisodeBuffer(id=i, **arrays, terminations=np.zeros(steps, bool), truncations=ends, infos={}))
    return minari.create_dataset_from_buffers(dataset_id, buffers, observation_space=OBS, action_space=ACT, algorithm_name="test")


@pytest.mark.parametrize(
    ("array", "index", "fragment"),
    [
        ("observations", 7, r"step 1 is not finite: next_obs\[1\] = nan"),  # observation 2: next_obs of step 1, obs of step 2
        ("observations", 0, r"step 0 is not finite: obs\[0\] = nan"),
        ("actions", 5, r"step 2 is not finite: action\[1\] = nan"),
        ("rewards", 4, r"step 4 is not finite: reward = nan"),
    ],
)
@pytest.mark.filterwarnings("ignore::UserWarning")
def test_from_minari_refuses_a_nonfinite_step_naming_episode_step_and_field(minari_root, array, index, fragment):
    written = minari_dataset("test/nan-v0", nan=(array, index))
    with pytest.raises(NonFiniteFileError, match=rf"'test/nan-v0'.*episode 1 \(id 1\), {fragment}"):
        TransitionDataset.from_minari(written)
    data = TransitionDataset.from_minari(written, nonfinite="skip")
    skipped = 2 if array == "observations" and index == 7 else 1
    assert data.skipped_nonfinite == skipped and len(data) == 10 - skipped and not data.nonfinite_rows().any()


@pytest.mark.filterwarnings("ignore::UserWarning")
def test_from_minari_checks_total_steps_against_the_episodes(minari_root):
    import minari

    written = minari_dataset("test/steps-v0")
    assert len(TransitionDataset.from_minari(written)) == 10
    for claimed, fragment in ((10**15, r"total_steps=1000000000000000, expected an integer in \[0, 1000000000\]"),
                              (11, "claims total_steps=11, but its 2 episodes hold 10 steps")):  # fmt: skip
        written.storage.update_metadata({"total_steps": claimed})
        with pytest.raises(CorruptFileError, match=rf"'test/steps-v0' \(.*steps-v0.*\): (its metadata )?.*{fragment}"):
            TransitionDataset.from_minari(minari.load_dataset("test/steps-v0"))


@pytest.mark.filterwarnings("ignore::UserWarning")
@pytest.mark.parametrize(
    ("key", "space", "fragment"),
    [
        ("observation_space", gym.spaces.Box(-1, 1, (4,), np.float32), r"observations have shape \(6, 3\), expected \(6, 4\)"),
        ("action_space", gym.spaces.Box(-1, 1, (3,), np.float32), r"actions have shape \(5, 2\), expected \(5, 3\)"),
        ("observation_space", gym.spaces.Box(-1, 1, (3,), np.int64), "observations have dtype float32, expected numbers"),
    ],
)
def test_from_minari_checks_the_stored_spaces_against_the_arrays(minari_root, key, space, fragment):
    import minari
    from minari.serialization import serialize_space

    written = minari_dataset("test/spaces-v0")
    path = written.storage.data_path / "metadata.json"
    metadata = json.loads(path.read_text())
    metadata[key] = serialize_space(space)  # what update_metadata refuses to change: edit the file
    path.write_text(json.dumps(metadata))
    with pytest.raises(CorruptFileError, match=rf"'test/spaces-v0'.*episode 0's {fragment}"):
        TransitionDataset.from_minari(minari.load_dataset("test/spaces-v0"))


def test_a_sealed_model_file_with_nan_weights_is_refused_on_load(tmp_path):
    """save_payload never writes NaN; a file of an old version or a crafted one (checksum recomputed) is refused."""
    import torch

    from residual_mppi_gym.dynamics.mlp import MLPDynamics
    from residual_mppi_gym.errors import CorruptFileError
    from residual_mppi_gym.utils.integrity import seal

    box2, box1 = gym.spaces.Box(-1.0, 1.0, (2,)), gym.spaces.Box(-1.0, 1.0, (1,))
    MLPDynamics(box2, box1, hidden=(8,)).save(tmp_path / "model.pt")
    payload = torch.load(tmp_path / "model.pt", weights_only=True)
    payload.pop("sha256")
    payload["state_dict"]["net.0.weight"][0, 0] = float("nan")
    torch.save(seal(payload), tmp_path / "nan.pt")  # a valid checksum over NaN weights
    with pytest.raises(CorruptFileError, match=r"nan\.pt: expected finite tensors .*state_dict\['net\.0\.weight'\]"):
        MLPDynamics.load(tmp_path / "nan.pt")
    assert MLPDynamics.load(tmp_path / "model.pt") is not None
