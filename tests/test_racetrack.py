"""The racetrack env (issue 5, parts 1 and 3): map features, lap timing, add-on, Gymnasium checks."""

import math

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env

from residual_mppi_gym.envs import RACETRACK_ID
from residual_mppi_gym.racing import LapStats, RacetrackConfig, RacetrackEnv, lap_stats, layout
from residual_mppi_gym.racing.rewards import OFF_COURSE_PENALTY, OffCoursePenalty
from residual_mppi_gym.rewards.base import transition_reward

ENV_ID = f"residual_mppi_gym.envs:{RACETRACK_ID}"


@pytest.fixture(scope="module")
def env():
    e = RacetrackEnv()
    yield e
    e.close()


def follow(obs, speed, offset=0.0, gain=2.5):
    """Scripted driver: hold ``speed`` and the line ``offset`` m left of the centre, from the observation alone.

    The kinematic bicycle's velocity points ``β`` off its heading and turns at ``v·sin β/(L/2)``; ``β`` is
    chosen so the velocity at mid-step points along the line, corrected by ``−atan(gain·lateral error/v)``.
    """
    d, kappa = float(obs[layout.D_CENTER]), float(obs[layout.OBS_COLUMNS.index("curvature")])
    err = math.atan2(obs[layout.OBS_COLUMNS.index("sin_heading_err")], obs[layout.OBS_COLUMNS.index("cos_heading_err")])
    v = max(float(obs[layout.SPEED]), 1.0)
    kappa = kappa / (1.0 - kappa * offset)  # curvature of the offset line
    beta = (-err + 0.1 * kappa * v - math.atan(gain * (d - offset) / v)) / (1.0 + 0.04 * v)
    steering = math.atan(2.0 * math.tan(np.clip(beta, -0.6, 0.6))) / (math.pi / 4)
    throttle = np.clip((speed - obs[layout.SPEED]) / 5.0, -1.0, 1.0)
    return np.array([throttle, np.clip(steering, -1.0, 1.0)], dtype=np.float32)


def drive(env, policy, seed=0, steps=10_000):
    obs, info = env.reset(seed=seed)
    infos, observations, states = [info], [obs], [env.unwrapped.car_state()]
    for _ in range(steps):
        obs, _, terminated, truncated, info = env.step(policy(obs))
        infos.append(info)
        observations.append(obs)
        states.append(env.unwrapped.car_state())
        if terminated or truncated:
            break
    return infos, np.array(observations), np.array(states), (terminated, truncated)


# ---------------------------------------------------------------------- the map against highway-env's lanes
def test_centre_line_matches_highway_lane_geometry(env):
    """Points at known lateral offsets from each lane's centre: d_center = lane lateral + lane offset."""
    track, graph = env.track, env.road.network.graph
    interior, everywhere, heading_err = [], [], []
    for u, v in track.edge_names:
        lanes = graph[u][v]
        for lane_id, lane in enumerate(lanes):
            for fraction in np.linspace(0.0, 1.0, 21):
                s = fraction * lane.length
                for lateral in (-2.5, -1.0, 0.0, 1.0, 2.5):
                    segment, t, d = track.locate(lane.position(s, lateral))
                    expected = lateral + (lane_id - (len(lanes) - 1) / 2) * track.lane_width * track.lane_sign[segment]
                    everywhere.append(abs(d - expected))
                    if 0.1 <= fraction <= 0.9:
                        interior.append(abs(d - expected))
                        psi = track.heading[segment] + t * (track.heading_next[segment] - track.heading[segment])
                        heading_err.append(abs((psi - lane.heading_at(s) + math.pi) % (2 * math.pi) - math.pi))
                    assert track.half_width[segment] == pytest.approx(5.0)
    for u, v in track.edge_names:  # curvature mid-edge: ±1/(centre radius) on arcs, 0 on straights
        first, last = graph[u][v][0], graph[u][v][-1]
        middle = 0.5 * (first.position(0.5 * first.length, 0.0) + last.position(0.5 * last.length, 0.0))
        kappa = track.curvature[track.locate(middle)[0]]
        if hasattr(first, "radius"):
            turn = math.copysign(1.0, first.heading_at(0.5 * first.length + 0.1) - first.heading_at(0.5 * first.length))
            assert kappa == pytest.approx(turn / (0.5 * (first.radius + last.radius)), rel=0.01)
        else:
            assert abs(kappa) < 2e-3
    assert max(interior) < 0.1  # the smoothing's σ²/2R and the ~1 m overlap of the last arc
    assert max(everywhere) < 0.25  # lane joints: highway-env's lanes do not meet (gaps up to 2.6 m)
    assert max(heading_err) < 0.06
    assert track.winding == pytest.approx(-2 * math.pi)
    assert track.points[0] == pytest.approx([42.0, 2.5], abs=0.02)  # the lap line: start of edge a→b
    assert 355.0 < track.length < 365.0


def test_env_d_center_matches_highway_local_coordinates(env):
    """Along a lap, the env's d_center equals highway-env's lane.local_coordinates lateral of the closest lane."""
    infos, *_ = drive(env, lambda o: follow(o, 20.0, offset=1.5))
    network, track = env.road.network, env.track
    errors = []
    for info in infos[::3]:
        u, v, lane_id = network.get_closest_lane_index(info["position"])
        lanes = network.graph[u][v]
        _, lateral = lanes[lane_id].local_coordinates(info["position"])
        expected = lateral + (lane_id - (len(lanes) - 1) / 2) * track.lane_width
        errors.append(abs(info["d_center"] - expected))
    assert np.median(errors) < 0.05 and max(errors) < 0.25


# ---------------------------------------------------------------------- batched torch features
def test_torch_features_equal_env_observation():
    """track.observe(car_state) rebuilds the env's observation, with and without a station hint."""
    env = RacetrackEnv(start="random", start_speed=(5.0, 35.0), runoff=3.0)
    rng = np.random.default_rng(0)
    observations, states, stations = [], [], []
    obs, info = env.reset(seed=3)
    offset = 0.0
    for k in range(400):
        observations.append(obs)
        states.append(env.car_state())
        stations.append(info["station"])
        offset = float(rng.choice([-1, 1]) * rng.uniform(4.0, 7.5)) if k % 10 == 0 else offset
        action = follow(obs, 30.0, offset=offset) + rng.normal(0.0, 0.2, 2).astype(np.float32)
        obs, _, terminated, truncated, info = env.step(np.clip(action, -1, 1))
        if terminated or truncated:
            obs, info = env.reset()
    obs64, state = np.array(observations, dtype=np.float64), torch.tensor(np.array(states))
    d = np.abs(obs64[:, layout.D_CENTER])
    assert (d > 5.0).mean() > 0.25  # the run-off strip is exercised
    hint = torch.tensor(stations)
    np.testing.assert_allclose(env.track.observe(state, station_hint=hint).numpy(), obs64, atol=1e-4)
    f32 = env.track.observe(state.float(), station_hint=hint.float()).numpy()
    np.testing.assert_allclose(f32, obs64, atol=2e-3)
    near = d < env.track.clearance - 0.5
    np.testing.assert_allclose(env.track.observe(state).numpy()[near], obs64[near], atol=1e-4)
    features, station = env.track.features_and_station(state, hint)
    assert features.shape == (len(states), layout.FEATURE_DIM)
    np.testing.assert_allclose(station.numpy(), stations, atol=1e-6)


def test_torch_features_reject_bad_shapes(env):
    with pytest.raises(ValueError, match="expected car states of shape"):
        env.track.features(torch.zeros(4, 3))


# ---------------------------------------------------------------------- the add-on reward
def test_addon_reward_zero_on_course_quadratic_beyond():
    r = OffCoursePenalty(weight=2.0)
    next_obs = torch.zeros(5, layout.OBS_DIM)
    next_obs[:, layout.HALF_WIDTH] = 5.0
    next_obs[:, layout.D_CENTER] = torch.tensor([0.0, 4.9, -5.0, 6.0, -8.0])
    out = r(torch.zeros_like(next_obs), torch.zeros(5, 2), next_obs)
    torch.testing.assert_close(out, torch.tensor([0.0, 0.0, 0.0, -2.0 * 11.0, -2.0 * 39.0]))
    assert OFF_COURSE_PENALTY.weight == 100.0
    assert (layout.D_CENTER, layout.HALF_WIDTH) == (9, 10)
    with pytest.raises(ValueError, match="weight must be non-negative"):
        OffCoursePenalty(weight=-1.0)


def test_addon_reward_on_env_transitions():
    """The add-on on real transitions: zero exactly on the steps the env calls on course."""
    infos, observations, _, _ = drive(RacetrackEnv(laps=1, start_speed=20.0), lambda o: follow(o, 20.0, offset=6.0))
    for k in range(1, len(infos)):
        value = transition_reward(OFF_COURSE_PENALTY, observations[k - 1], np.zeros(2), observations[k])
        d, w = infos[k]["d_center"], infos[k]["half_width"]
        assert value == pytest.approx(-100.0 * max(d * d - w * w, 0.0), rel=1e-4, abs=1e-3)
        assert (value < 0) == infos[k]["off_course"]


# ---------------------------------------------------------------------- laps and off-course steps
def test_scripted_lap_time_is_length_over_speed():
    env = gym.make(ENV_ID, laps=1, start_speed=20.0)
    infos, _, _, (terminated, truncated) = drive(env, lambda o: follow(o, 20.0))
    final, length = infos[-1], env.unwrapped.track.length
    assert truncated and not terminated and final["laps_completed"] == 1  # the race is over: truncation
    assert final["lap_time"] == pytest.approx(length / 20.0, rel=1e-2)  # the driver runs ≤ 0.4 m wide
    assert max(abs(i["d_center"]) for i in infos) < 0.4
    # the crossing is interpolated within the last step: lap time = length / mean progress rate
    before = infos[-2]
    rate = (final["progress"] - before["progress"]) / (final["time"] - before["time"])
    assert final["lap_time"] == pytest.approx(before["time"] + (length - before["progress"]) / rate, abs=1e-9)
    assert final["lap_time"] % 0.2 > 1e-6
    assert final["lap_off_course_steps"] == 0 and not any(i["off_course"] for i in infos)
    assert final["lap_progress"] == pytest.approx(0.0, abs=0.02)
    stats = lap_stats(infos)
    assert stats.laps == 1 and stats.mean_lap_time == final["lap_time"] and stats.mean_off_course_steps == 0
    assert env.unwrapped.lap_times == [final["lap_time"]]


def test_off_course_steps_are_counted_per_lap():
    """A lap driven 1 m beyond the left edge (inside the run-off): almost every step counts."""
    infos, *_ = drive(RacetrackEnv(laps=2, start_speed=20.0), lambda o: follow(o, 20.0, offset=6.0))
    ends = [k for k, info in enumerate(infos) if "lap_time" in info]
    assert len(ends) == 2
    for start, end in zip([0, *ends[:-1]], ends):
        off = sum(info["off_course"] for info in infos[start + 1 : end + 1])
        assert infos[end]["lap_off_course_steps"] == off
        assert off > 0.8 * (end - start)
    stats = lap_stats(infos, skip_first=True)
    assert stats.laps == 1 and stats.off_course_steps == (infos[ends[1]]["lap_off_course_steps"],)


def test_run_off_strip_terminates():
    """Full left lock leaves the track: off-course steps, then termination beyond half_width + runoff."""
    env = RacetrackEnv(runoff=3.0)
    infos, _, _, (terminated, _) = drive(env, lambda o: np.array([0.0, 1.0], dtype=np.float32))
    assert terminated
    assert abs(infos[-1]["d_center"]) > 8.0
    assert all(abs(i["d_center"]) <= 8.0 for i in infos[:-1])
    assert any(i["off_course"] for i in infos[:-1])
    _, _, _, ended = drive(RacetrackEnv(runoff=math.inf), lambda o: np.array([0.0, 1.0], dtype=np.float32), steps=50)
    assert ended == (False, False)


def test_lap_stats_validation():
    with pytest.raises(ValueError, match="one off-course count per lap"):
        LapStats((1.0,), ())
    assert math.isnan(LapStats((), ()).mean_lap_time)


# ---------------------------------------------------------------------- Gymnasium API
@pytest.mark.parametrize(
    "kwargs",
    [{}, {"start": "random", "start_speed": (5.0, 30.0)}, {"opponent": True}, {"vehicle": "dynamical"}],
    ids=["grid", "random", "opponent", "dynamical"],
)
def test_check_env(kwargs):
    env = gym.make(ENV_ID, **kwargs)
    check_env(env.unwrapped, skip_render_check=True)
    assert env.spec.max_episode_steps == 1000
    assert env.observation_space.shape == (layout.OBS_DIM + (3 if kwargs.get("opponent") else 0),)
    assert env.action_space.shape == (2,)


def test_seeded_resets_repeat():
    env_a = gym.make(ENV_ID, start="random", start_speed=(5.0, 30.0))
    env_b = gym.make(ENV_ID, start="random", start_speed=(5.0, 30.0))
    obs_a, _ = env_a.reset(seed=7)
    obs_b, _ = env_b.reset(seed=7)
    np.testing.assert_array_equal(obs_a, obs_b)
    for _ in range(20):
        action = follow(obs_a, 30.0)
        obs_a, *_ = env_a.step(action)
        obs_b, *_ = env_b.step(action)
    np.testing.assert_array_equal(obs_a, obs_b)
    assert not np.array_equal(env_a.reset(seed=8)[0], env_b.reset(seed=7)[0])


def test_opponent_is_observed_and_collisions_terminate():
    env = RacetrackEnv(opponent=True, opponent_speed=0.0, opponent_gap=25.0)
    obs, _ = env.reset(seed=0)
    gap, d_opponent, speed = obs[layout.OBS_DIM :]
    assert gap == pytest.approx(25.0, abs=0.5) and abs(d_opponent) == pytest.approx(2.5, abs=0.1) and speed == 0.0
    infos, _, _, (terminated, _) = drive(env, lambda o: follow(o, 10.0, offset=float(d_opponent)))
    assert terminated and infos[-1]["crashed"] and infos[-1]["progress"] < 25.0


def test_dynamical_car_has_body_rates():
    env = RacetrackEnv(vehicle="dynamical")
    obs, _ = env.reset(seed=0)
    for _ in range(5):
        obs, *_ = env.step(np.array([0.5, 0.5], dtype=np.float32))
    assert abs(obs[layout.LATERAL_SPEED]) > 0.01 and obs[layout.YAW_RATE] > 0.1
    assert obs[layout.PREV_STEERING] == 0.5


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"track": "monza"}, "track must be one of"),
        ({"laps": 0}, "laps must be an integer"),
        ({"runoff": -1.0}, "runoff must be a non-negative"),
        ({"policy_frequency": 4.0}, "whole multiple"),
        ({"start_speed": (30.0, 10.0)}, "start_speed must be"),
        ({"search_window": 5.0}, "search_window must be at least"),
    ],
)
def test_config_validation(kwargs, match):
    with pytest.raises(ValueError, match=match):
        RacetrackConfig(**kwargs)


def test_step_rejects_bad_actions(env):
    env.reset(seed=0)
    with pytest.raises(ValueError, match="expected a finite action of shape"):
        env.step(np.zeros(3))


def test_render_rgb_array():
    env = gym.make(ENV_ID, render_mode="rgb_array", opponent=True)
    env.reset(seed=0)
    env.step(np.array([1.0, 0.0], dtype=np.float32))
    frame = env.render()
    assert frame.shape == (600, 600, 3) and frame.dtype == np.uint8
    assert env.unwrapped.car.lane_index[:2] == ("a", "b")  # set from the projection, read by the opponent and viewer
    env.close()


# ---------------------------------------------------------------------- the split-state reference model
@pytest.mark.parametrize(("vehicle", "target"), [("kinematic", 38.0), ("grip", 24.0)])
def test_kinematic_model_reproduces_env_observations(vehicle, target):
    """Car state stepped by the batched kinematic bicycle + the known map = the env's observations.

    The grip car follows the track at 24 m/s (at 38 it cannot corner and leaves the track by tens of metres, where
    the nearest part of the track is ambiguous); its friction circle is reached on the way.
    """
    from residual_mppi_gym.racing.model import KinematicCarModel
    from residual_mppi_gym.types import StatefulDynamics

    env = gym.make(ENV_ID, start="random", start_speed=(10.0, 35.0), runoff=math.inf, vehicle=vehicle)
    model = KinematicCarModel.from_env(env)
    assert model.grip == (30.0 if vehicle == "grip" else None)
    assert isinstance(model, StatefulDynamics)
    rng = np.random.default_rng(1)
    obs, _ = env.reset(seed=5)
    state = model.initial_state(torch.tensor(obs[None], dtype=torch.float64), env)
    first = torch.tensor(obs[None], dtype=torch.float64)
    torch.testing.assert_close(model.initial_state(first)[:, -1], state[:, -1], atol=1e-3, rtol=0)  # global search
    errors, state_errors, rates = [], [], []
    for k in range(80):
        action = np.clip(follow(obs, target, offset=6.0 * math.sin(k / 6)) + rng.normal(0, 0.1, 2), -1, 1).astype(np.float32)
        obs, _, terminated, truncated, _ = env.step(action)
        state = model.step(state, torch.tensor(action[None], dtype=torch.float64))
        error = np.abs(model.observe(state)[0].numpy() - obs)
        errors.append(error.max())
        state_errors.append(error[: layout.STATE_DIM].max())
        rates.append(float(obs[layout.SPEED]) * float(obs[layout.YAW_RATE]))
        if terminated or truncated:
            break
    assert k > 40 and max(state_errors) < 1e-3  # float32 observations; the model itself is float64
    assert max(errors) < 1e-3
    if vehicle == "grip":  # the friction circle was reached on the way: |v·ω| up to the grip, never above
        lateral = np.abs(np.array(rates))
        assert lateral.max() == pytest.approx(30.0, rel=1e-3) and (lateral > 29.9).sum() >= 3
    batch = model.step(state.repeat(4, 1), torch.zeros(4, 2, dtype=torch.float64))
    assert batch.shape == (4, layout.STATE_DIM + 1) and model.observe(batch).shape == (4, layout.OBS_DIM)


def test_grip_car_understeers_and_brakes_less_in_a_corner():
    """At 30 m/s full lock asks for ~190 m/s² sideways: the grip car gets 30 (it turns less) and loses braking to it."""
    from residual_mppi_gym.racing.vehicles import friction_circle

    beta, accel = friction_circle(30.0, math.pi / 4, -5.0, 30.0, 5.0)
    asked = math.atan(0.5 * math.tan(math.pi / 4))
    assert 2 * 30.0**2 * math.sin(beta) / 5.0 == pytest.approx(30.0 * math.cos(math.atan2(5.0, 2 * 900 * math.sin(asked) / 5)))
    assert math.hypot(2 * 900 * math.sin(beta) / 5.0, accel) == pytest.approx(30.0) and -5.0 < accel < 0.0
    assert friction_circle(5.0, 0.1, 2.0, 30.0, 5.0) == (math.atan(0.5 * math.tan(0.1)), 2.0)  # inside: untouched
    headings = {}
    for vehicle in ("kinematic", "grip"):
        env = RacetrackEnv(vehicle=vehicle, start_speed=30.0, runoff=math.inf)
        env.reset(seed=0)
        start = env.car.heading
        for _ in range(5):
            env.step(np.array([0.0, 1.0], dtype=np.float32))
        headings[vehicle] = abs(env.car.heading - start)
    assert headings["grip"] < 0.3 * headings["kinematic"]


def test_opponent_lane_search_matches_highway_global_search():
    env = RacetrackEnv(opponent=True, opponent_speed=30.0, opponent_gap=20.0)
    env.reset(seed=2)
    for _ in range(150):
        env.step(np.array([-0.2, 0.0], dtype=np.float32))
        opponent = env.opponent
        assert opponent.lane_index == env.road.network.get_closest_lane_index(opponent.position, opponent.heading)
