"""The MuJoCo task presets against the simulator's own state and the env's own reward."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from residual_mppi_gym.eval.task_reports import task_report
from residual_mppi_gym.tasks import ANT, HALFCHEETAH, HOPPER, MUJOCO_TASKS, SWIMMER, get_task

pytest.importorskip("mujoco")


def _t(x: np.ndarray) -> torch.Tensor:
    return torch.as_tensor(np.asarray(x, dtype=np.float64))[None]


def _rollout(task, steps: int, seed: int = 0, scale: float = 1.0):
    """Random-action transitions ``(obs, action, next_obs, reward, terminated, info, data_before, data_after)``."""
    env = task.make_env()
    rng = np.random.default_rng(seed)
    obs, _ = env.reset(seed=seed)
    data = env.unwrapped.data
    rows = []
    for _ in range(steps):
        action = (scale * rng.uniform(-1, 1, env.action_space.shape)).astype(np.float32)
        before = {"qpos": data.qpos.copy(), "xpos": data.body(1).xpos.copy()}
        next_obs, reward, terminated, truncated, info = env.step(action)
        after = {"qpos": data.qpos.copy(), "xpos": data.body(1).xpos.copy()}
        rows.append((obs, action, next_obs, float(reward), terminated, info, before, after))
        obs = next_obs
        if terminated or truncated:
            obs, _ = env.reset()
    env.close()
    return rows


def _joint_qpos(task, name: str) -> int:
    env = task.make_env()
    address = int(env.unwrapped.model.joint(name).qposadr[0])
    env.close()
    return address


@pytest.mark.parametrize(
    ("task", "joint", "weight"),
    [(HALFCHEETAH, "bthigh", 10.0), (SWIMMER, "motor1_rot", 1.0)],
    ids=["halfcheetah", "swimmer"],
)
def test_joint_angle_addon_and_metric_match_mujoco_state(task, joint, weight):
    address = _joint_qpos(task, joint)
    for obs, action, next_obs, _, _, info, _, after in _rollout(task, 60):
        angle = after["qpos"][address]
        addon = task.addon_reward(_t(obs), _t(action), _t(next_obs)).item()
        assert addon == pytest.approx(-weight * abs(angle), abs=1e-9)
        assert task.metric[1](obs, action, next_obs, info) == pytest.approx(abs(angle), abs=1e-9)
        assert task.step_addon is None  # the batched add-on is exact


def test_hopper_height_addon_and_metric_match_mujoco_state():
    address = _joint_qpos(HOPPER, "rootz")
    for obs, action, next_obs, _, _, info, _, after in _rollout(HOPPER, 60, scale=0.3):
        z = after["qpos"][address]
        assert HOPPER.addon_reward(_t(obs), _t(action), _t(next_obs)).item() == pytest.approx(10 * (z - 1), abs=1e-9)
        assert HOPPER.metric[1](obs, action, next_obs, info) == pytest.approx(z, abs=1e-9)


def test_ant_addon_is_torso_y_displacement_over_dt():
    env = ANT.make_env()
    dt = env.unwrapped.dt
    env.close()
    planned, exact = [], []
    for obs, action, next_obs, _, _, info, before, after in _rollout(ANT, 100, scale=0.5):
        vy = (after["xpos"][1] - before["xpos"][1]) / dt
        assert ANT.step_addon(obs, action, next_obs, info) == pytest.approx(vy, abs=1e-9)
        assert ANT.metric[1](obs, action, next_obs, info) == pytest.approx(vy, abs=1e-9)
        planned.append(ANT.addon_reward(_t(obs), _t(action), _t(next_obs)).item())
        exact.append(vy)
    # The planner's estimate from observed velocities tracks the exact displacement rate.
    error = np.abs(np.subtract(planned, exact)).mean() / np.std(exact)
    assert error < 0.15


def test_ant_preset_is_the_papers_27_dim_ant_with_unbounded_height():
    env = ANT.make_env()
    assert env.observation_space.shape == (27,)
    assert env.unwrapped._healthy_z_range == (0.2, float("inf"))
    env.close()


@pytest.mark.parametrize("task", MUJOCO_TASKS, ids=lambda t: t.name)
def test_basic_reward_matches_env_reward(task):
    """Control cost and healthy bonus are exact; only the forward term is the velocity trapezoid."""
    rows = _rollout(task, 200, scale=0.5 if task is not HALFCHEETAH else 1.0)
    forward_error, rewards = [], []
    for obs, action, next_obs, reward, _, info, _, _ in rows:
        basic = task.basic_reward(_t(obs), _t(action), _t(next_obs)).item()
        trapezoid = (
            task.basic_reward.forward_weight
            * 0.5
            * (obs[task.basic_reward.velocity_index] + next_obs[task.basic_reward.velocity_index])
        )
        contact = info.get("reward_contact", 0.0)  # Ant's contact cost is not in the 27-dim obs
        # Everything but the forward term is exact.
        assert basic - trapezoid == pytest.approx(reward - info["x_velocity"] - contact, abs=1e-6)
        forward_error.append(abs(trapezoid - info["x_velocity"]))
        rewards.append(reward)
    bound = {"halfcheetah": 0.25, "hopper": 0.02, "swimmer": 0.02, "ant": 0.12}[task.name]
    assert np.mean(forward_error) / np.std(rewards) < bound


def test_hopper_health_check_matches_termination():
    healthy, terminated = [], []
    for _, _, next_obs, _, term, _, _, _ in _rollout(HOPPER, 400, seed=3):
        healthy.append(bool(HOPPER.basic_reward.healthy(_t(next_obs)).item()))
        terminated.append(term)
    assert any(terminated), "random actions should make the hopper fall at least once"
    assert healthy == [not t for t in terminated]


@pytest.mark.parametrize("task", MUJOCO_TASKS, ids=lambda t: t.name)
def test_presets_are_complete_and_follow_the_papers_planning_table(task):
    paper = {  # T, K, noise "std" column (a variance in the release), ω′, λ
        "halfcheetah": (2, 10000, 0.017, 1e-7, 5e-5),
        "ant": (5, 5000, 0.005, 1e-2, 5e-3),
        "swimmer": (5, 5000, 0.02, 1e-4, 1e-4),
        "hopper": (8, 10000, 0.005, 2e-7, 1e-5),
    }[task.name]
    c = task.config
    assert (c.horizon, c.samples, c.prior_weight, c.temperature, c.discount) == (paper[0], paper[1], paper[3], paper[4], 0.9)
    assert c.noise_std[0] ** 2 == pytest.approx(paper[2])
    assert get_task(task.name) is task and task.basic_weight == 1.0
    assert task.metric is not None and task_report(task.name).trace is not None and task.basic_note
    planners = {"prior", "greedy", "full", "guided", "valued", "residual"}
    assert set(task_report(task.name).paper) == planners | {"residual_sac_200k", "residual_sac_4m", "fulltask_sac"}
    for key, row in task_report(task.name).paper.items():  # the paper's totals are basic + add-on (ω = 1)
        if (task.name, key) == ("swimmer", "residual_sac_200k"):  # printed: −209.0 = 2.1 − 221.1 is off by 10
            assert row["total"][0] - (row["basic"][0] + row["addon"][0]) == pytest.approx(10.0)
            continue
        assert row["total"][0] == pytest.approx(row["basic"][0] + row["addon"][0], abs=0.25), key


def test_traces_record_what_the_papers_figure_plots():
    rows = _rollout(HOPPER, 3, scale=0.1)
    _, _, next_obs, _, _, info, _, after = rows[-1]
    values = task_report(HOPPER.name).trace.values(next_obs, info)
    assert values == pytest.approx({"x": after["qpos"][0], "z": after["qpos"][1], "angle": after["qpos"][2]})
    assert {task_report(HOPPER.name).trace.x, task_report(HOPPER.name).trace.y} <= set(values)
    rows = _rollout(ANT, 3, scale=0.1)
    _, _, next_obs, _, _, info, _, after = rows[-1]
    # info's positions are the free joint's qpos (the torso xpos lags one physics substep).
    qx, qy = after["qpos"][4], after["qpos"][5]  # the torso quaternion (w, x, y, z) = qpos[3:7]
    expected = {"x": after["qpos"][0], "y": after["qpos"][1], "up_z": 1.0 - 2.0 * (qx * qx + qy * qy)}
    assert task_report(ANT.name).trace.values(next_obs, info) == pytest.approx(expected)


def test_imitation_prior_task_refuses_the_valued_baseline():
    from residual_mppi_gym.eval.harness import EvalConfig, check_components
    from residual_mppi_gym.eval.jobs import EvalSpec
    from residual_mppi_gym.tasks import HALFCHEETAH_BC

    assert HALFCHEETAH_BC.prior == "halfcheetah_bc" and HALFCHEETAH_BC.addon_reward is HALFCHEETAH.addon_reward
    for method, row in task_report(HALFCHEETAH_BC.name).paper.items():  # the paper's IL table, ω = 1
        # Its Full-MPPI row does not add up in the paper itself (−1164.4 − 2415.2 = −3579.6, printed −3569.7).
        tolerance = 10.0 if method == "full" else 0.25
        assert row["total"][0] == pytest.approx(row["basic"][0] + row["addon"][0], abs=tolerance)
    config = EvalConfig(EvalSpec("halfcheetah-bc", samples=8, max_steps=2), ("prior", "valued"), 1)
    with pytest.raises(ValueError, match="'halfcheetah_bc' has none trained"):
        check_components(config, HALFCHEETAH_BC)


def test_train_prior_takes_a_task_presets_env(tmp_path):
    import json

    from residual_mppi_gym.pipelines.train_prior import main as train_main

    argv = ["--task", "ant", "--algo", "PPO", "--steps", "64", "--checkpoint-every", "64", "--eval-episodes", "1"]
    train_main([*argv, "--algo-kwargs", '{"n_steps": 64, "batch_size": 64}', "--out", str(tmp_path)])
    manifest = json.loads((tmp_path / "manifest.json").read_text())
    assert manifest["env_id"] == "Ant-v5"
    assert manifest["config"]["env_kwargs"]["include_cfrc_ext_in_observation"] is False
    assert manifest["config"]["env_kwargs"]["healthy_z_range"] == [0.2, float("inf")]
    assert "--task ant" in manifest["reproduce"]


def test_ant_trace_records_the_up_axis_the_simulator_has():
    """The Ant episode files' ``up_z`` (from the observation) equals ``root_up_z`` (from ``qpos``), on its back too."""
    import gymnasium as gym

    from residual_mppi_gym.eval.mujoco import REPORTS, ant_up_z
    from residual_mppi_gym.wrappers.termination import root_up_z

    env = gym.make("Ant-v5")
    obs, _ = env.reset(seed=0)
    for _ in range(5):
        obs, _, _, _, info = env.step(env.action_space.sample())
        assert ant_up_z(obs) == pytest.approx(root_up_z(env), abs=1e-12)
    values = REPORTS["ant"].trace.values(obs, info)
    assert set(values) == {"x", "y", "up_z"} and values["up_z"] == ant_up_z(obs)
    base = env.unwrapped
    base.data.qpos[3:7] = [0.0, 1.0, 0.0, 0.0]  # half a turn about x: on its back
    assert ant_up_z(base._get_obs()) == pytest.approx(-1.0) == root_up_z(env)
    base.data.qpos[3:7] = [np.cos(0.3), 0.0, np.sin(0.3), 0.0]  # tilted 0.6 rad about y
    assert ant_up_z(base._get_obs()) == pytest.approx(np.cos(0.6))
