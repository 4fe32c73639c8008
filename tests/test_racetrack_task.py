"""The racing task preset: basic reward against the env, the shipped normalizing prior, laps in the harness."""

import json
import pickle

import numpy as np
import pytest
import torch

from residual_mppi_gym.assets import ASSETS, NormalizedSB3Model, load_prior, load_vec_normalize, prior_manifest
from residual_mppi_gym.eval.harness import EvalConfig, episode_path, evaluate, read_episode
from residual_mppi_gym.eval.jobs import EvalSpec
from residual_mppi_gym.eval.racetrack import lap_metrics
from residual_mppi_gym.pipelines.prior_config import PriorTrainingConfig
from residual_mppi_gym.pipelines.train_prior import train_prior
from residual_mppi_gym.racing import layout
from residual_mppi_gym.racing.model import KinematicCarModel
from residual_mppi_gym.racing.rewards import ProgressReward
from residual_mppi_gym.tasks import get_task
from residual_mppi_gym.tasks.racetrack import LEARNED_MODEL


@pytest.fixture(scope="module")
def task():
    return get_task("racetrack")


@pytest.fixture(scope="module")
def prior():
    return load_prior("racetrack_ppo")


def test_the_task_builds_with_the_papers_gts_planning_row(task):
    cfg = task.config
    assert (cfg.horizon, cfg.samples, cfg.temperature, cfg.prior_weight, cfg.discount) == (15, 500, 0.5, 3.0, 0.8)
    assert cfg.top_ratio == 0.048 and cfg.noise_std == pytest.approx((0.035**0.5,))  # the column read as σ²
    env = task.make_env()
    obs, _ = env.reset(seed=0)
    assert obs.shape == (layout.OBS_DIM,) and task.prior == "racetrack_ppo"
    model = task.simulator(env)
    assert isinstance(model, KinematicCarModel)
    x = torch.as_tensor(obs[None])
    state = model.initial_state(x, env)
    assert model.observe(model.step(state, torch.zeros(1, 2))).shape == (1, layout.OBS_DIM)
    assert task.addon_reward(x, torch.zeros(1, 2), x).shape == (1,)
    if not (ASSETS / "dynamics" / LEARNED_MODEL / "model.pt").exists():
        with pytest.raises(FileNotFoundError, match="--dynamics simulator"):
            task.dynamics()
    with pytest.raises(TypeError, match="kinematic"):
        task.simulator(task.make_env(vehicle="dynamical"))
    env.close()


def test_basic_reward_matches_the_env_reward_on_real_transitions(task, prior):
    """Prior actions with noise, random starts: lap-line crossings and off-course steps included."""
    env = task.make_env(start="random", start_speed=(5.0, 40.0))
    rng = np.random.default_rng(0)
    rows, rewards, off = [], [], 0
    for seed in range(3):
        obs, _ = env.reset(seed=seed)
        for _ in range(60):
            action = np.clip(prior.predict(obs, deterministic=True)[0] + rng.normal(0.0, 0.3, 2), -1.0, 1.0)
            nxt, reward, terminated, truncated, info = env.step(action)
            rows.append((obs, action, nxt))
            rewards.append(reward)
            off += info["off_course"]
            obs = nxt
            if terminated or truncated:
                break
    obs, act, nxt = (torch.as_tensor(np.array(c), dtype=torch.float32) for c in zip(*rows))
    predicted = task.basic_reward(obs, act, nxt)
    np.testing.assert_allclose(predicted.numpy(), np.array(rewards), atol=5e-4)  # measured: 4e-5
    assert off > 0 and float(np.max(rewards)) > 5.0
    with pytest.raises(ValueError, match="expected obs and next_obs"):
        ProgressReward()(obs[:, :5], act, nxt[:, :5])
    env.close()


def test_the_shipped_prior_normalizes_everywhere_and_completes_laps(task, prior):
    manifest = prior_manifest("racetrack_ppo")
    assert manifest["vec_normalize"] == "vecnormalize.npz" and manifest["reproduce"]
    assert isinstance(prior, NormalizedSB3Model)
    env = task.make_env()
    obs, _ = env.reset(seed=0)
    raw = np.asarray(obs, dtype=np.float32)
    normalized = prior.vec_normalize.normalize_obs(raw).astype(np.float32)
    np.testing.assert_allclose(prior.predict(raw, deterministic=True)[0], prior.model.predict(normalized, deterministic=True)[0])
    # the planner's batched path normalizes too: its mode is predict's action
    mode = prior.mode(torch.as_tensor(raw[None]))[0].numpy()
    np.testing.assert_allclose(mode, prior.predict(raw, deterministic=True)[0], atol=1e-5)
    infos, done = [], False
    while not done:
        obs, _, terminated, truncated, info = env.step(prior.predict(obs, deterministic=True)[0])
        infos.append(info)
        done = terminated or truncated
    laps = lap_metrics(infos)
    assert truncated and laps["laps"] == [3.0] and len(laps["lap_time"]) == 2
    assert all(5.0 < t < 15.0 for t in laps["lap_time"])
    env.close()


def test_the_harness_reports_laps_beside_table_2(tmp_path):
    spec = EvalSpec("racetrack", samples=8, horizon=3, max_steps=100, dynamics="simulator")
    outcome = evaluate(EvalConfig(spec, ("prior", "residual"), episodes=1), tmp_path, progress=False)
    assert not outcome.failed and sorted(outcome.ran) == [("prior", 0), ("residual", 0)]
    record = read_episode(episode_path(tmp_path, "prior", 0), "prior", 0)
    assert record["episode_metrics"]["laps"][0] >= 2 and len(record["episode_metrics"]["lap_time"]) >= 1
    assert len(record["trace"]["x"]) == record["result"]["steps"]
    laps = outcome.summary["prior"]["episode_metrics"]
    assert laps["lap_time"]["n"] >= 1 and 5.0 < laps["lap_time"]["mean"] < 15.0
    table = (tmp_path / "results.md").read_text()
    assert "## Per lap" in table and "| Lap time (s) | Off-course steps/lap |" in table
    assert "117.77 ± 0.08" in table and "123.34 ± 0.22" in table  # the paper's Table 2 beside
    identity = json.loads((tmp_path / "run.json").read_text())["identity"]
    assert identity["prior"]["vec_normalize_sha256"]


def test_prior_training_normalizes_checkpoints_and_resumes(tmp_path):
    cfg = PriorTrainingConfig(
        env_id="Pendulum-v1",
        algo="PPO",
        total_steps=128,
        checkpoint_every=64,
        eval_episodes=1,
        algo_kwargs={"n_steps": 64, "batch_size": 64},
        normalize=True,
    )
    manifest = train_prior(cfg, tmp_path)
    assert manifest["vec_normalize"] == "vecnormalize.npz" and (tmp_path / "vecnormalize.npz").exists()
    assert (tmp_path / "checkpoints" / "vecnormalize_128_steps.npz").exists()
    train_prior(PriorTrainingConfig(**{**cfg.__dict__, "total_steps": 192}), tmp_path)  # resumes at 128
    stats = load_vec_normalize(tmp_path / "vecnormalize.npz")  # arrays: no pickle needed
    assert stats.obs_rms.count > 192 and not stats.training  # restored, then 64 more steps
    with pytest.raises(ValueError, match="normalize_reward needs normalize"):
        PriorTrainingConfig(env_id="Pendulum-v1", normalize_reward=True)


def test_racing_figures_from_traces(tmp_path):
    """Racing lines and additive actions are drawn from the traces the task records."""
    from residual_mppi_gym.eval.racetrack import lap_slice, racing_figures
    from residual_mppi_gym.racing.env import get_track

    track = get_track("racetrack")
    steps = 90
    station = np.linspace(0.0, 2.0 * track.length, steps, endpoint=False)
    xy = np.stack([track.pose_at(s % track.length)[0] for s in station])
    lap = np.floor(station / track.length)

    def record(method, delta):
        trace = {
            "x": xy[:, 0].tolist(),
            "y": xy[:, 1].tolist(),
            "off_course": (np.arange(steps) % 7 == 0).astype(float).tolist(),
            "lap": lap.tolist(),
            "lap_progress": (station / track.length - lap).tolist(),
            "d_throttle": [delta] * steps,
            "d_steering": [-delta] * steps,
        }
        return {"seed": 0, "method": method, "trace": trace}

    episodes = {"prior": [record("prior", 0.0)], "residual": [record("residual", 0.1)]}
    assert lap_slice(episodes["prior"][0]["trace"]).tolist() == np.flatnonzero(lap == 1).tolist()
    paths = racing_figures(episodes, tmp_path)
    assert sorted(p.name for p in paths) == ["additive_action.png", "racing_lines.png"]
    assert all(p.stat().st_size > 10_000 for p in paths)
    # The prior alone has no additive action to draw.
    assert [p.name for p in racing_figures({"prior": episodes["prior"]}, tmp_path / "only")] == ["racing_lines.png"]


def test_a_corrupt_normalizer_file_is_refused(tmp_path):
    from residual_mppi_gym.assets import load_vec_normalize
    from residual_mppi_gym.errors import CorruptFileError

    (tmp_path / "vecnormalize.pkl").write_bytes(b"\x80\x04 truncated")
    with pytest.raises(CorruptFileError, match="not a readable VecNormalize"):
        load_vec_normalize(tmp_path / "vecnormalize.pkl", trusted=True)
    with open(tmp_path / "other.pkl", "wb") as f:
        pickle.dump({"mean": 0.0}, f)
    with pytest.raises(CorruptFileError, match="should hold an SB3 VecNormalize"):
        load_vec_normalize(tmp_path / "other.pkl", trusted=True)


def test_the_grip_variant_brakes_for_corners_at_the_friction_limit():
    """racetrack-grip: the grip car, its exact model, and a prior that finishes 3 laps slower than the kinematic one, braking."""
    from residual_mppi_gym.racing.vehicles import GripCar

    grip = get_task("racetrack-grip")
    assert grip.prior == "racetrack_grip_ppo" and grip.config == get_task("racetrack").config
    assert prior_manifest("racetrack_grip_ppo")["init_from"]["from"] == "racetrack_ppo"
    env = grip.make_env()
    obs, _ = env.reset(seed=0)
    assert isinstance(env.unwrapped.car, GripCar) and grip.simulator(env).grip == 30.0
    from residual_mppi_gym.racing.split import SplitStateDynamics

    learned = grip.dynamics()
    made = json.loads((ASSETS / "dynamics" / "racetrack_grip_split" / "manifest.json").read_text())
    assert isinstance(learned, SplitStateDynamics) and "racetrack_grip_ppo" in made["data"] and "grip" in made["heldout"]
    assert made["heldout_errors"]["15_step"]["position_m"] < 1.0  # on held-out grip-car data (measured 0.35 m)
    prior = grip.load_prior()
    infos, throttle, lateral, done = [], [], [], False
    while not done:
        action = prior.predict(obs, deterministic=True)[0]
        obs, _, terminated, truncated, info = env.step(action)
        infos.append(info)
        throttle.append(float(action[0]))
        lateral.append(abs(float(obs[layout.SPEED] * obs[layout.YAW_RATE])))
        done = terminated or truncated
    laps = lap_metrics(infos)
    assert truncated and laps["laps"] == [3.0] and all(11.0 < t < 15.0 for t in laps["lap_time"])  # measured ~12.6
    assert max(lateral) <= 30.0 + 1e-3 and np.median(lateral) > 25.0  # it drives at the limit
    assert np.mean(np.array(throttle) < 0) > 0.2  # and brakes: 33% of steps measured (seed 0)
    env.close()
