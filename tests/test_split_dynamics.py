"""SplitStateDynamics (issue 5, part 3): learned car motion + the known map, trained, fine-tuned, planned with."""

import json
import math

import gymnasium as gym
import numpy as np
import pytest
import torch

from residual_mppi_gym.dynamics import DynamicsTrainingConfig, TransitionDataset, open_loop_error, train_dynamics
from residual_mppi_gym.envs import RACETRACK_ID
from residual_mppi_gym.errors import CorruptFileError, SpaceMismatchError
from residual_mppi_gym.racing import layout
from residual_mppi_gym.racing.split import FORMAT, SplitStateDynamics
from residual_mppi_gym.types import StatefulDynamics
from residual_mppi_gym.utils.integrity import seal

ENV_ID = f"residual_mppi_gym.envs:{RACETRACK_ID}"
S = layout.STATE_DIM


def make_env(**kwargs):
    return gym.make(ENV_ID, start="random", start_speed=(8.0, 35.0), max_episode_steps=60, **kwargs)


def driver(rng):
    """The scripted follower of the shipped model's build, with a fresh target every few steps."""
    from residual_mppi_gym.pipelines.build_split import centreline_driver

    return centreline_driver(rng)


@pytest.fixture(autouse=True)
def _one_thread(one_thread):
    """Small nets train fastest on one thread."""


@pytest.fixture(scope="module")
def env():
    e = make_env()
    yield e
    e.close()


@pytest.fixture(scope="module")
def dataset(env):
    """~2,400 noisy transitions of the scripted follower (episodes of at most 60 steps), with car states and stations."""
    rng = np.random.default_rng(0)
    act = driver(rng)
    data = TransitionDataset(env.observation_space, env.action_space, capacity=5000)
    states, stations, observations = [], [], []
    obs, info = env.reset(seed=1)
    for _ in range(2400):
        action = np.clip(act(obs) + rng.normal(0.0, 0.3, 2), -1, 1).astype(np.float32)
        states.append(env.unwrapped.car_state())
        stations.append(info["station"])
        observations.append(obs)
        next_obs, reward, terminated, truncated, info = env.step(action)
        data.add(obs, action, next_obs, reward, terminated, truncated)
        obs = next_obs
        if terminated or truncated:
            obs, info = env.reset()
    data.extra = (np.array(states), np.array(stations), np.array(observations, dtype=np.float64))
    return data


def fitted(env, dataset, **kwargs):
    torch.manual_seed(0)
    model = SplitStateDynamics.for_env(env, hidden=(32, 32), **kwargs)
    model.fit_normalization(dataset)
    return model


# ---------------------------------------------------------------------- the known map and the copied columns
def test_map_part_equals_env_observations(env, dataset):
    """observe([car state, station]) is the env's observation, run-off strip included; initial_state takes the env's station."""
    states, stations, observations = dataset.extra
    model = SplitStateDynamics.for_env(env, hidden=(8,))
    assert isinstance(model, StatefulDynamics)
    assert (np.abs(observations[:, layout.D_CENTER]) > observations[:, layout.HALF_WIDTH]).mean() > 0.05  # off course too
    state = torch.cat([torch.tensor(states), torch.tensor(stations)[:, None]], dim=1)
    np.testing.assert_allclose(model.observe(state).numpy(), observations, atol=1e-4)
    obs, info = env.reset(seed=4)
    first = model.initial_state(torch.tensor(obs[None]), env)
    assert first.shape == (1, model.state_dim) and first[0, S].item() == pytest.approx(info["station"], abs=1e-4)
    np.testing.assert_allclose(model.observe(first)[0].numpy(), obs, atol=1e-5)
    found = model.initial_state(torch.tensor(obs[None]))  # no env: a search of the whole loop
    assert found[0, S].item() == pytest.approx(info["station"], abs=1e-3)


def test_step_copies_the_action_and_keeps_the_heading_a_unit_vector(env, dataset):
    model = fitted(env, dataset)
    obs = torch.tensor(dataset.extra[2][:64], dtype=torch.float32)
    state = model.initial_state(obs)
    action = torch.rand(64, 2) * 3.0 - 1.5  # beyond the bounds: clipped like the env does
    for _ in range(3):
        state = model.step(state, action)
        torch.testing.assert_close(state[:, layout.PREV_THROTTLE : layout.PREV_STEERING + 1], action.clamp(-1, 1), rtol=0, atol=0)
    unit = state[:, layout.COS_HEADING] ** 2 + state[:, layout.SIN_HEADING] ** 2
    torch.testing.assert_close(unit, torch.ones(64), atol=1e-5, rtol=0)
    assert model.observe(state).shape == (64, layout.OBS_DIM) and torch.isfinite(model.observe(state)).all()


def test_body_frame_model_is_invariant_to_translation_and_rotation(env, dataset):
    """The body-frame network sees no pose: moving and turning the car moves and turns its prediction alike."""
    model = fitted(env, dataset, history=1)
    current = torch.tensor(dataset.extra[0][100:132], dtype=torch.float32)
    past = torch.tensor(dataset.extra[0][99:131], dtype=torch.float32)[:, None]
    action = torch.rand(32, 2) * 2 - 1
    angle, shift = 0.7, torch.tensor([30.0, -12.0])

    def move(s):
        c, sn = math.cos(angle), math.sin(angle)
        out = s.clone()
        out[..., 0] = c * s[..., 0] - sn * s[..., 1] + shift[0]
        out[..., 1] = sn * s[..., 0] + c * s[..., 1] + shift[1]
        out[..., 2] = c * s[..., 2] - sn * s[..., 3]
        out[..., 3] = sn * s[..., 2] + c * s[..., 3]
        return out

    torch.testing.assert_close(model(move(current), action, move(past)), move(model(current, action, past)), atol=1e-3, rtol=0)


# ---------------------------------------------------------------------- history
def test_history_option_shapes_and_memory(env, dataset):
    model = fitted(env, dataset, history=2)
    assert model.context == 2 and model.state_dim == S + 1 + 2 * S
    obs = torch.tensor(dataset.extra[2][:5], dtype=torch.float32)
    state = model.initial_state(obs)
    assert state.shape == (5, model.state_dim)
    torch.testing.assert_close(state[:, S + 1 : 2 * S + 1], obs[:, :S])  # padded at an episode's start
    following = model.step(state, torch.zeros(5, 2))
    assert following.shape == state.shape
    torch.testing.assert_close(following[:, S + 1 : 2 * S + 1], state[:, :S])  # the past shifts, newest first
    torch.testing.assert_close(following[:, 2 * S + 1 :], state[:, S + 1 : 2 * S + 1])
    # one call per env step: the model remembers the observations it was given
    env_obs, _ = env.reset(seed=7)
    model.initial_state(torch.tensor(env_obs[None]), env)
    seen = [env_obs]
    for _ in range(3):
        env_obs, *_ = env.step(np.array([0.3, 0.1], dtype=np.float32))
        seen.append(env_obs)
        state = model.initial_state(torch.tensor(env_obs[None]), env)
    torch.testing.assert_close(state[0, S + 1 :].view(2, S), torch.tensor(np.array(seen[-2:-4:-1]))[:, :S])
    batch = dataset.windows(dataset.window_starts(2 + 4)[:7], 2 + 4)
    assert model.rollout_errors(batch).shape == (7, 4, 6)
    with pytest.raises(ValueError, match="past states of shape"):
        model(obs[:, :S], torch.zeros(5, 2))


# ---------------------------------------------------------------------- training and fine-tuning
def test_fitting_lowers_the_multi_step_error(env, dataset):
    model = fitted(env, dataset)
    before = open_loop_error(model, dataset, 5)
    config = DynamicsTrainingConfig(horizon=4, max_steps=120, eval_every=40, batch_size=64, val_windows=256, progress=False)
    history = train_dynamics(model, dataset, config)
    after = open_loop_error(model, dataset, 5)
    assert history.steps == 120 and history.val
    assert after[-1] < 0.5 * before[-1] and after.mean() < 0.5 * before.mean()


def test_training_with_history_draws_longer_windows(env, dataset):
    model = fitted(env, dataset, history=3, frame="world")
    config = DynamicsTrainingConfig(horizon=2, max_steps=5, eval_every=5, batch_size=16, progress=False)
    assert train_dynamics(model, dataset, config).steps == 5
    assert open_loop_error(model, dataset, 2).shape == (2,)


def test_online_finetuner_accepts_the_split_model(env, dataset):
    from residual_mppi_gym.wrappers.finetune import OnlineDynamicsFinetuner

    model = fitted(env, dataset, history=1)
    offline = TransitionDataset(env.observation_space, env.action_space, capacity=4000)
    offline.extend(dataset)
    config = DynamicsTrainingConfig(
        horizon=3, max_steps=4, eval_every=2, val_windows=64, batch_size=32, fit_normalization=False, progress=False
    )
    wrapped = OnlineDynamicsFinetuner(make_env(), model, offline, every=10, config=config)
    before = [p.clone() for p in model.parameters()]
    wrapped.reset(seed=2)
    for _ in range(20):
        *_, terminated, truncated, _ = wrapped.step(np.array([0.5, 0.0], dtype=np.float32))
        if terminated or truncated:
            wrapped.reset()
    assert len(wrapped.histories) == 2 and len(offline) == len(dataset) + 20
    assert any(not torch.equal(a, b) for a, b in zip(before, model.parameters()))


# ---------------------------------------------------------------------- files
def test_save_load_round_trip(env, dataset, tmp_path):
    model = fitted(env, dataset, history=1, frame="world")
    path = tmp_path / "split.pt"
    model.save(path, note="test")
    loaded = SplitStateDynamics.load(path, env=env)
    assert (loaded.history, loaded.frame, loaded.hidden, loaded.extra) == (1, "world", (32, 32), {"note": "test"})
    state = model.initial_state(torch.tensor(dataset.extra[2][:9], dtype=torch.float32))
    torch.testing.assert_close(loaded.step(state, torch.full((9, 2), 0.2)), model.step(state, torch.full((9, 2), 0.2)))


def test_map_compared_by_geometry_within_tolerance(env, dataset, tmp_path):
    """A map rebuilt with other floating-point rounding (another CPU) loads; one moved by 2 cm does not."""
    from residual_mppi_gym.racing.map_record import MAP_TOLERANCE, map_difference, track_geometry

    model = fitted(env, dataset)
    geometry = track_geometry(model.track)
    assert map_difference(model.track, geometry) <= 0.0
    noisy = {**geometry, "points": geometry["points"] * (1 + 1e-12)}  # last-bits noise: another fingerprint
    path = tmp_path / "split.pt"
    model.save(path)
    payload = torch.load(path, weights_only=True)
    torch.save(seal({**payload, "track_fingerprint": "0123456789abcdef", "track_geometry": noisy}), tmp_path / "noisy.pt")
    assert SplitStateDynamics.load(tmp_path / "noisy.pt", env=env).track_name == "racetrack"
    resampled = {"points": geometry["points"][::2], "half_width": geometry["half_width"][::2]}  # every other vertex
    assert map_difference(model.track, resampled) <= MAP_TOLERANCE
    moved = {**geometry, "points": geometry["points"] + torch.tensor([0.02, 0.0])}
    assert 0.015 < map_difference(model.track, moved) < 0.025
    with pytest.raises(CorruptFileError, match="points"):
        map_difference(model.track, {"points": geometry["points"][:, :1], "half_width": geometry["half_width"]})


def test_load_refuses_corrupt_and_mismatched_files(env, dataset, tmp_path):
    model = fitted(env, dataset)
    path = tmp_path / "split.pt"
    model.save(path)
    payload = torch.load(path, weights_only=True)

    def write(name, **changes):  # sealed: a file of that content, not a damaged one
        torch.save(seal({**payload, **changes}), tmp_path / name)
        return tmp_path / name

    (tmp_path / "cut.pt").write_bytes(path.read_bytes()[:500])
    with pytest.raises(CorruptFileError, match="not a readable SplitStateDynamics"):
        SplitStateDynamics.load(tmp_path / "cut.pt")
    with pytest.raises(CorruptFileError, match=r"expected 'residual_mppi_gym\.SplitStateDynamics/1'"):
        SplitStateDynamics.load(write("other.pt", format="residual_mppi_gym.MLPDynamics/1"))
    state_dict = {k: v[..., :3] if k.endswith("weight") else v for k, v in payload["state_dict"].items()}
    with pytest.raises(CorruptFileError, match="weights do not fit"):
        SplitStateDynamics.load(write("weights.pt", state_dict=state_dict))
    columns = list(payload["observation_columns"])
    columns[9], columns[10] = columns[10], columns[9]
    with pytest.raises(SpaceMismatchError, match="observation columns"):
        SplitStateDynamics.load(write("layout.pt", observation_columns=columns))
    moved = {**payload["track_geometry"], "points": payload["track_geometry"]["points"] + torch.tensor([0.0, 0.5])}
    with pytest.raises(SpaceMismatchError, match="another version of track 'racetrack'"):
        SplitStateDynamics.load(write("map.pt", track_fingerprint="0123456789abcdef", track_geometry=moved))
    old_style = {k: v for k, v in payload.items() if k != "track_geometry"}  # files before the geometry: by fingerprint
    torch.save(seal({**old_style, "track_fingerprint": "0123456789abcdef"}), tmp_path / "old_map.pt")
    with pytest.raises(SpaceMismatchError, match="another version of track 'racetrack'"):
        SplitStateDynamics.load(tmp_path / "old_map.pt")
    oval = make_env(track="oval")
    with pytest.raises(SpaceMismatchError, match="made for track 'racetrack', got 'oval'"):
        SplitStateDynamics.load(path, env=oval)
    with pytest.raises(SpaceMismatchError, match="shape"):
        SplitStateDynamics.load(path, observation_space=gym.spaces.Box(-1, 1, (22,)))
    assert FORMAT in repr(payload["format"])


def test_refuses_an_env_with_an_opponent():
    env = gym.make(ENV_ID, opponent=True)
    with pytest.raises(SpaceMismatchError, match="expected the racetrack observation of 19 columns"):
        SplitStateDynamics.for_env(env)


# ---------------------------------------------------------------------- planning
def test_residual_mppi_wrapper_plans_with_the_split_model(env, dataset):
    from stable_baselines3 import PPO

    from residual_mppi_gym import MPPIConfig, ResidualMPPIWrapper
    from residual_mppi_gym.racing.rewards import OffCoursePenalty

    model = fitted(env, dataset)
    base = make_env()
    prior = PPO("MlpPolicy", base, seed=0, device="cpu")
    planning = ResidualMPPIWrapper(base, prior, OffCoursePenalty(), model, config=MPPIConfig(horizon=4, samples=32))
    obs, _ = planning.reset(seed=3)
    for _ in range(3):
        obs, _, terminated, truncated, info = planning.step(planning.action_space.sample())
        assert np.all(np.isfinite(info["executed_action"])) and not info["plan"].fallback
        if terminated or truncated:
            break
    assert obs.shape == (layout.OBS_DIM,)


def test_shipped_model_loads_and_predicts_the_env(env, dataset):
    """The shipped racetrack_split model: 5 open-loop steps within ~0.5 m on fresh scripted transitions."""
    from residual_mppi_gym.assets import load_dynamics

    model = load_dynamics("racetrack_split", env=env)  # the loader is picked by the file's format
    assert isinstance(model, SplitStateDynamics)
    assert (model.frame, model.history, model.track_name) == ("body", 0, "racetrack")
    batch = dataset.windows(dataset.window_starts(5), 5)
    position = (model.rollout_errors(batch) * model.error_std)[..., :2].norm(dim=-1)
    assert position[:, 0].mean() < 0.1 and position[:, -1].mean() < 0.5


def test_load_dynamics_refuses_an_unreadable_file(tmp_path, monkeypatch):
    import residual_mppi_gym.assets as assets
    from residual_mppi_gym.errors import CorruptFileError

    (tmp_path / "dynamics" / "broken").mkdir(parents=True)
    (tmp_path / "dynamics" / "broken" / "model.pt").write_bytes(b"not a torch file")
    monkeypatch.setattr(assets, "ASSETS", tmp_path)
    with pytest.raises(CorruptFileError, match="not a readable dynamics model file"):
        assets.load_dynamics("broken")


def test_a_grip_car_build_collects_on_the_grip_car_and_says_so(tmp_path):
    """``vehicle="grip"``: the training and first held-out data are the friction-circle car's, recorded in the plan."""
    from dataclasses import replace

    from residual_mppi_gym.pipelines.build_split import SPLIT_TRAINING, SplitBuildConfig, build
    from residual_mppi_gym.racing.vehicles import GripCar

    training = replace(SPLIT_TRAINING, max_steps=5, batch_size=8)
    config = SplitBuildConfig(
        policy="scripted", steps=60, heldout_steps=30, episode_steps=30, training=training, hidden=(16, 16),
        vehicle="grip", grip=12.0,
    )  # fmt: skip
    assert config.car_kwargs() == {"vehicle": "grip", "grip": 12.0} and config.car_kwargs("dynamical") == {"vehicle": "dynamical"}
    assert SplitBuildConfig().data_plan().keys() == SplitBuildConfig(vehicle="kinematic").data_plan().keys()
    assert "vehicle" not in SplitBuildConfig().data_plan()  # the kinematic car's plans are the ones made before the field
    manifest = build(config, str(tmp_path / "out"), str(tmp_path / "data"))
    plan = json.loads((tmp_path / "data" / "data.json").read_text())
    assert (plan["vehicle"], plan["grip"]) == ("grip", 12.0)
    assert "vehicle=grip (friction circle 12 m/s²)" in manifest["data"] and "grip (friction circle" in manifest["heldout"]
    env = gym.make(ENV_ID, vehicle="grip", grip=12.0, start="random")
    env.reset(seed=0)
    assert isinstance(env.unwrapped.car, GripCar)
    data = TransitionDataset.load(tmp_path / "data" / "train.npz", env.observation_space, env.action_space)
    rows = data.arrays()["next_obs"]
    speed, yaw = rows[:, layout.SPEED], rows[:, layout.YAW_RATE]
    assert np.abs(speed * yaw).max() <= 12.0 + 1e-3  # every transition inside the friction circle
    with pytest.raises(ValueError, match="vehicle must be 'kinematic' or 'grip'"):
        SplitBuildConfig(vehicle="dynamical")
