"""The PointMaze customization task: the hazard add-on, the env's starts/goals, metrics, HER training, end to end."""

import dataclasses
import json
import warnings

import gymnasium as gym
import numpy as np
import pytest
import torch

from residual_mppi_gym.eval.maze import maze_episode_metrics
from residual_mppi_gym.pipelines.prior_config import PriorTrainingConfig
from residual_mppi_gym.pipelines.train_prior import train_prior
from residual_mppi_gym.priors import SB3Prior
from residual_mppi_gym.rewards.maze import GOAL_DISTANCE, HazardPenalty, sparse_reward
from residual_mppi_gym.tasks import get_task
from residual_mppi_gym.tasks.pointmaze import (
    HAZARD_RADIUS,
    MAZE_MAP,
    HazardInfo,
    cell_centre,
    start_and_goal,
)
from residual_mppi_gym.utils.integrity import seal_json

TASK = get_task("pointmaze")


def positions(*xy):
    return {"achieved_goal": torch.tensor(xy, dtype=torch.float32)}


# -- the hazard add-on, against geometry --------------------------------------------------------
def test_hazard_depth_has_known_answers():
    r = HazardPenalty((0.0, 0.0), 0.6, weight=2.0)
    nxt = positions([0.0, 0.0], [0.0, 0.6], [0.6, 0.0], [1.0, 1.0], [0.0, -0.2], [0.36, 0.48])
    assert torch.allclose(r.depth(nxt), torch.tensor([0.6, 0.0, 0.0, 0.0, 0.4, 0.0]), atol=1e-6)
    reward = r(nxt, torch.zeros(6, 2), nxt)
    assert reward.shape == (6,) and torch.allclose(reward, torch.tensor([-1.2, 0.0, 0.0, 0.0, -0.8, 0.0]), atol=1e-6)
    assert not torch.signbit(reward[1:4]).any()  # outside: 0, not −0
    assert r.inside([0.0, 0.59]) and not r.inside([0.0, 0.6]) and not r.inside(np.array([3.0, 0.0, 9.0, 9.0]))
    assert r.step(None, None, {"achieved_goal": np.array([0.0, 0.3])}) == pytest.approx(-0.6)
    assert r.step(None, None, {"achieved_goal": np.array([2.0, 0.0])}) == 0.0


def test_hazard_is_batched_over_discs_dtypes_and_plain_positions():
    r = HazardPenalty([(0.0, 0.0), (2.0, 0.0)], [0.5, 1.0])
    p = torch.tensor([[0.0, 0.0], [2.0, 0.0], [1.0, 0.0], [0.25, 0.0]], dtype=torch.float64)
    depth = r.depth(p)  # (N, 2) positions, no dict
    assert depth.dtype == torch.float64 and torch.allclose(depth, torch.tensor([0.5, 1.0, 0.0, 0.25], dtype=torch.float64))
    many = torch.randn(1000, 2)
    one_by_one = torch.tensor([r.depth_at(q.numpy()) for q in many], dtype=torch.float32)
    assert torch.allclose(r.depth(many), one_by_one, atol=1e-6)
    longer = {"achieved_goal": torch.cat([p, torch.ones(4, 3, dtype=p.dtype)], dim=1)}  # only x, y are read
    assert torch.equal(r.depth(longer), depth)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"radius": 0.0}, "finite positive radii"),
        ({"radius": float("nan")}, "finite positive radii"),
        ({"weight": -1.0}, "expected a finite weight c >= 0, got -1.0"),
        ({"centre": (0.0, 0.0, 0.0)}, r"expected centres of shape \(2,\) or \(D, 2\)"),
        ({"centre": [(0.0, 0.0), (1.0, 1.0)], "radius": [0.1, 0.2, 0.3]}, "expected one radius or 2 radii"),
        ({"key": ""}, "expected the observation key"),
    ],
)
def test_hazard_arguments_are_validated(kwargs, match):
    with pytest.raises(ValueError, match=match):
        HazardPenalty(**kwargs)


def test_hazard_refuses_observations_without_the_position():
    r = HazardPenalty()
    with pytest.raises(KeyError, match="expected next_obs to hold 'achieved_goal'"):
        r({"observation": torch.zeros(2, 4)}, torch.zeros(2, 2), {"observation": torch.zeros(2, 4)})
    with pytest.raises(ValueError, match=r"shape \(N, >= 2\), got \(2,\)"):
        r.depth({"achieved_goal": torch.zeros(2)})


# -- the env: maze, starts and goals per seed ---------------------------------------------------
@pytest.fixture(scope="module")
def env():
    env = TASK.make_env()
    yield env
    env.close()


def test_the_maze_matches_the_envs_geometry(env):
    maze = env.unwrapped.maze
    assert [list(row) for row in maze.maze_map] == MAZE_MAP
    for cell in [(1, 1), (2, 3), (3, 5)]:
        assert np.allclose(maze.cell_rowcol_to_xy(np.array(cell)), cell_centre(*cell))
    assert sorted(tuple(p) for p in maze.unique_reset_locations) == [(-2.0, -1.0), (-2.0, 0.0), (-2.0, 1.0)]
    assert sorted(tuple(p) for p in maze.unique_goal_locations) == [(2.0, -1.0), (2.0, 0.0), (2.0, 1.0)]
    # A free band of 0.8 m for the ball's centre above and below the hazard (walls at |y| = 1.5, ball radius 0.1).
    assert 1.5 - 0.1 - HAZARD_RADIUS == pytest.approx(0.8)
    assert env.spec.max_episode_steps == 300 and env.unwrapped.continuing_task is False
    # The hazard crosses the straight route between the cell centres of 7 of the 9 start/goal row pairs.
    hazard, line = TASK.addon_reward, np.linspace(0.0, 1.0, 401)[:, None]
    crossed = {
        (y0, y1): any(hazard.inside(p) for p in (1 - line) * np.array([-2.0, y0]) + line * np.array([2.0, y1]))
        for y0 in (-1, 0, 1)
        for y1 in (-1, 0, 1)
    }
    assert [pair for pair, hit in crossed.items() if not hit] == [(-1, -1), (1, 1)]


def test_starts_and_goals_are_drawn_from_their_columns_by_the_seed(env):
    rows = set()
    for seed in range(20):
        obs, _ = env.reset(seed=seed)
        start, goal = start_and_goal(env)
        assert np.allclose(obs["achieved_goal"], start) and np.allclose(obs["desired_goal"], goal)
        assert abs(start[0] + 2.0) <= 0.25 and abs(goal[0] - 2.0) <= 0.25
        assert abs(start[1] - np.round(start[1])) <= 0.25 and abs(goal[1] - np.round(goal[1])) <= 0.25
        rows.add((int(np.round(start[1])), int(np.round(goal[1]))))
        again, _ = env.reset(seed=seed)
        assert all(np.array_equal(again[k], obs[k]) for k in obs)  # the same pair from the same seed
    assert len(rows) >= 6  # the seeds cover most of the 9 start/goal row pairs


def drive(env, seed, target_of, steps=300):
    """A PD-controlled ball heading for ``target_of(obs)``; returns the transitions."""
    obs, _ = env.reset(seed=seed)
    out = []
    for _ in range(steps):
        target = target_of(obs)
        action = np.clip(4.0 * (target - obs["achieved_goal"]) - 0.6 * obs["observation"][2:], -1.0, 1.0)
        next_obs, reward, terminated, truncated, info = env.step(action)
        out.append((obs, action, next_obs, reward, terminated, info))
        obs = next_obs
        if terminated or truncated:
            break
    return out


def test_a_ball_driven_through_the_hazard_counts_its_steps_and_reaches_the_goal(env):
    transitions = drive(env, 1, lambda obs: obs["desired_goal"])  # seed 1: start and goal in the middle row
    infos = [t[-1] for t in transitions]
    inside = [TASK.metric[1](o, a, n, i) for o, a, n, _, _, i in transitions]
    geometric = [float(np.hypot(*n["achieved_goal"]) < HAZARD_RADIUS) for _, _, n, _, _, _ in transitions]
    assert inside == geometric and [float(i["in_hazard"]) for i in infos] == geometric and sum(inside) > 10
    metrics = maze_episode_metrics(infos)
    assert metrics["success"] == [1.0] and transitions[-1][4]  # terminated on success
    assert metrics["time_to_goal"] == [float(len(transitions))] and metrics["hazard_steps"] == [float(sum(inside))]
    assert sum(TASK.step_addon(o, a, n, i) for o, a, n, _, _, i in transitions) < -1.0
    # The same seed around the hazard (via y = 1.0 while |x| < 1): no hazard step, still a success.
    around = drive(env, 1, lambda obs: np.array([obs["desired_goal"][0], 1.0 if obs["achieved_goal"][0] < 1.0 else 0.0]))
    assert maze_episode_metrics([t[-1] for t in around]) == {
        "success": [1.0],
        "time_to_goal": [float(len(around))],
        "hazard_steps": [0.0],
    }


def test_a_ball_that_never_reaches_the_goal_has_no_time_to_goal(env):
    transitions = drive(env, 2, lambda obs: np.array([-2.0, 0.0]), steps=300)
    assert len(transitions) == 300 and not transitions[-1][4]
    assert maze_episode_metrics([t[-1] for t in transitions]) == {"success": [0.0], "time_to_goal": [], "hazard_steps": [0.0]}


def test_basic_reward_is_the_envs_sparse_reward_on_real_transitions(env):
    rows = drive(env, 1, lambda obs: obs["desired_goal"]) + drive(env, 4, lambda obs: obs["desired_goal"])
    nxt = {k: torch.tensor(np.stack([t[2][k] for t in rows]), dtype=torch.float32) for k in rows[0][2]}
    ours = TASK.basic_reward(None, torch.zeros(len(rows), 2), nxt)
    theirs = torch.tensor([t[3] for t in rows], dtype=torch.float32)
    assert ours.shape == (len(rows),) and torch.equal(ours, theirs) and theirs.sum() == 2
    near = {
        "achieved_goal": torch.zeros(2, 2),
        "desired_goal": torch.tensor([[GOAL_DISTANCE - 1e-4, 0.0], [GOAL_DISTANCE + 1e-4, 0.0]]),
    }
    assert sparse_reward(near, None, near).tolist() == [1.0, 0.0]
    with pytest.raises(ValueError, match="expected next_obs as a dict with 'achieved_goal' and 'desired_goal'"):
        sparse_reward(None, None, torch.zeros(2, 6))


def test_hazard_info_refuses_box_envs():
    with pytest.raises(TypeError, match="expected a Dict observation space with 'achieved_goal'"):
        HazardInfo(gym.make("Pendulum-v1"))


# -- the figure ---------------------------------------------------------------------------------
def test_the_maze_figure_draws_every_methods_trajectories(tmp_path):
    from residual_mppi_gym.eval.maze import maze_figures

    def record(seed, y):
        x = np.linspace(-2.0, 2.0, 40)
        trace = {"x": x.tolist(), "y": [y] * 40, "in_hazard": (np.abs(x) < 0.6).astype(float).tolist()}
        trace.update(goal_x=[2.0] * 40, goal_y=[y] * 40)
        return {"seed": seed, "trace": trace}

    episodes = {"prior": [record(0, 0.0), record(1, -1.0)], "residual": [record(0, 1.0)]}
    paths = maze_figures(episodes, tmp_path)
    assert [p.name for p in paths] == ["maze.png"] and paths[0].read_bytes()[:4] == b"\x89PNG"
    assert paths[0].stat().st_size > 10_000 and not list(tmp_path.glob(".*tmp*"))
    assert maze_figures({"prior": [{"seed": 0, "trace": {}}]}, tmp_path / "none") == []


# -- HER training and resume --------------------------------------------------------------------
TINY_NET = {"policy_kwargs": {"net_arch": [16, 16]}, "batch_size": 32, "buffer_size": 2000}


def test_dict_her_training_checkpoints_resumes_and_loads_without_env(tmp_path, one_thread):
    from stable_baselines3 import SAC
    from stable_baselines3.her import HerReplayBuffer

    cfg = PriorTrainingConfig(
        env_id=TASK.env_id,
        env_kwargs={**TASK.env_kwargs, "max_episode_steps": 50},
        total_steps=200,
        checkpoint_every=100,
        eval_episodes=1,
        algo_kwargs=TINY_NET,
        her=True,
    )
    manifest = train_prior(cfg, tmp_path)
    assert manifest["policy"] == "MultiInputPolicy" and manifest["config"]["her"] is True
    assert manifest["her"] == {"goal_selection_strategy": "future", "n_sampled_goal": 4, "learning_starts": 100}
    assert manifest["config"]["env_kwargs"]["maze_map"] == MAZE_MAP  # the task's maze reached training
    assert manifest["eval_success_rate"] in (0.0, 1.0) and manifest["eval_success_rate"] == manifest["eval_return_mean"]
    assert json.loads((tmp_path / "manifest.json").read_text())["her"]["n_sampled_goal"] == 4
    assert (tmp_path / "checkpoints" / "replay_buffer_200_steps.pkl").exists()

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        train_prior(dataclasses.replace(cfg, total_steps=300), tmp_path)  # resumes at 200 with its HER buffer
    # The checkpoint holds all 200 transitions, so its 4th 50-step episode is complete: SB3 truncates nothing.
    assert not [w for w in caught if "will be truncated" in str(w.message)]
    resumed = SAC.load(tmp_path / "checkpoints" / "model_300_steps.zip", env=gym.make(TASK.env_id, **cfg.env_kwargs))
    resumed.load_replay_buffer(tmp_path / "checkpoints" / "replay_buffer_300_steps.pkl", truncate_last_traj=False)
    # Every transition kept: 200 + 100 (an off-policy checkpoint is saved after SB3 stored the step's transition).
    assert isinstance(resumed.replay_buffer, HerReplayBuffer) and resumed.replay_buffer.size() == 300
    assert resumed.num_timesteps == 300

    final = SAC.load(tmp_path / "model.zip")  # no env: HER's settings were left out of the final model
    assert type(final.replay_buffer).__name__ == "DictReplayBuffer" and final.num_timesteps == 300
    obs, _ = TASK.make_env().reset(seed=0)
    action, _ = final.predict(obs, deterministic=True)
    prior = SB3Prior(final)  # what the planner reads: batched dicts
    batch = {k: torch.as_tensor(np.stack([v, v]), dtype=torch.float32) for k, v in obs.items()}
    assert torch.allclose(prior.mode(batch)[0], torch.as_tensor(action), atol=1e-5)
    assert prior.log_prob(batch, prior.mode(batch)).shape == (2,)


def test_her_is_refused_where_it_cannot_work():
    with pytest.raises(ValueError, match=r"her=True needs an off-policy algorithm .* got 'PPO'"):
        PriorTrainingConfig(env_id=TASK.env_id, algo="PPO", her=True)
    with pytest.raises(ValueError, match="her=True sets the replay buffer itself"):
        PriorTrainingConfig(env_id=TASK.env_id, her=True, algo_kwargs={"replay_buffer_class": "x"})


def test_her_on_a_box_env_is_refused(tmp_path):
    cfg = PriorTrainingConfig(env_id="Pendulum-v1", total_steps=10, her=True)
    with pytest.raises(ValueError, match=r"needs a goal-conditioned Dict observation space .* got Box"):
        train_prior(cfg, tmp_path)


# -- end to end: evaluate with a throwaway prior and model --------------------------------------
@pytest.fixture
def fake_assets(tmp_path, monkeypatch):
    """A tiny untrained ``pointmaze_sac`` and ``pointmaze_mlp`` in a throwaway assets folder."""
    from stable_baselines3 import SAC

    import residual_mppi_gym.assets as assets
    from residual_mppi_gym.dynamics import MLPDynamics
    from residual_mppi_gym.priors.sb3_files import describe_model
    from residual_mppi_gym.utils.pipeline import file_hashes

    root = tmp_path / "assets"
    (root / "priors" / "pointmaze_sac").mkdir(parents=True)
    (root / "dynamics" / "pointmaze_mlp").mkdir(parents=True)
    env = TASK.make_env()
    folder = root / "priors" / "pointmaze_sac"
    model = SAC("MultiInputPolicy", env, seed=0, **TINY_NET)
    model.save(folder / "model.zip")
    manifest = {"algo": "SAC", "sb3": describe_model(model, folder / "model.zip"), "files": file_hashes(folder, ["model.zip"])}
    (folder / "manifest.json").write_text(json.dumps(seal_json(manifest)))  # as write_manifest seals it
    torch.manual_seed(0)
    MLPDynamics(env.observation_space, env.action_space, hidden=(16, 16)).save(root / "dynamics" / "pointmaze_mlp" / "model.pt")
    env.close()
    monkeypatch.setattr(assets, "ASSETS", root)
    return root


def test_a_missing_learned_model_says_how_to_build_it(tmp_path, monkeypatch):
    import residual_mppi_gym.assets as assets

    monkeypatch.setattr(assets, "ASSETS", tmp_path)
    with pytest.raises(FileNotFoundError, match=r"'pointmaze_mlp' is not shipped yet .*pipelines\.build_dynamics --task"):
        TASK.dynamics()


def test_evaluate_runs_prior_and_residual_mppi_and_reports_the_maze(fake_assets, tmp_path, capsys, one_thread):
    from residual_mppi_gym.cli import main as cli_main
    from residual_mppi_gym.eval.harness import episode_path, read_episode

    out = tmp_path / "run"
    argv = ["evaluate", "--task", "pointmaze", "--methods", "prior,residual", "--episodes", "1", "--max-steps", "20"]
    argv += ["--samples", "16", "--horizon", "3", "--workers", "0", "--no-progress", "--out", str(out)]
    assert cli_main(argv) == 0
    for method in ("prior", "residual"):
        record = read_episode(episode_path(out, method, 0), method, 0)
        assert record is not None and record["result"]["steps"] == 20
        assert len(record["trace"]["x"]) == 20 and set(record["episode_metrics"]) == {"success", "time_to_goal", "hazard_steps"}
        assert record["result"]["addon"] <= 0.0 and 0.0 <= record["result"]["metric"] <= 1.0
    table = (out / "results.md").read_text()
    assert "# Results: pointmaze" in table and "## Per episode" in table
    assert "| Policy | episodes | successes | Steps to goal | Success rate | Hazard steps/episode |" in table
    assert "| Policy | n | Total | Basic | hazard/step | Add-on | ms/step |" in table
    for figure in ("maze.png", "trace.png", "rewards.png"):
        assert (out / figure).read_bytes()[:4] == b"\x89PNG"
    identity = json.loads((out / "run.json").read_text())["identity"]
    assert identity["env_kwargs"]["maze_map"] == MAZE_MAP and identity["learned_model"]["class"] == "MLPDynamics"


def test_the_shipped_prior_reaches_its_goals_and_its_log_likelihood_peaks_at_its_mode():
    prior = SB3Prior(TASK.load_prior())
    env = TASK.make_env()
    reached = []
    for seed in (0, 1):
        obs, _ = env.reset(seed=seed)
        steps, done = 0, False
        while not done:
            batch = {k: torch.as_tensor(v, dtype=torch.float32).unsqueeze(0) for k, v in obs.items()}
            obs, _, terminated, truncated, info = env.step(prior.mode(batch)[0].numpy())
            steps, done = steps + 1, terminated or truncated
        reached.append((bool(info["success"]), steps))
    env.close()
    assert all(success and steps < 200 for success, steps in reached), reached  # its manifest: 40 of 40 goals, ~106 steps
    mode = prior.mode(batch)
    shifted = (mode + 0.3 * torch.tensor([[1.0, -1.0]])).clamp(-1, 1)
    assert prior.log_prob(batch, mode).item() > prior.log_prob(batch, shifted).item()
