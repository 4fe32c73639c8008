"""The prior report: falls, forward speed and flips agree with the env stepped by hand; upside down is detected."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

from residual_mppi_gym.eval.prior_quality import checkpoints, format_table, main, measure
from residual_mppi_gym.wrappers.termination import root_up_z


class _Constant:
    """A "policy" with SB3's predict: one fixed action."""

    def __init__(self, action: np.ndarray) -> None:
        self.action = action

    def predict(self, obs, deterministic=True):
        return self.action, None


def test_measure_matches_a_loop_by_hand():
    action = np.array([0.2, -0.5, 0.8], dtype=np.float32)  # Hopper falls with it
    quality = measure(_Constant(action), "Hopper-v5", {}, episodes=3, seed_base=7)
    env = gym.make("Hopper-v5")
    returns, falls, lengths, speeds = [], 0, [], []
    for i in range(3):
        env.reset(seed=7 + i)
        total, done, n = 0.0, False, 0
        while not done:
            _, r, term, trunc, info = env.step(action)
            total, n, done = total + r, n + 1, term or trunc
            speeds.append(info["x_velocity"])
        returns.append(total)
        lengths.append(n)
        falls += int(term)
    assert quality.return_mean == pytest.approx(np.mean(returns)) and quality.return_std == pytest.approx(np.std(returns))
    assert quality.falls == falls == 3 and quality.mean_length == pytest.approx(np.mean(lengths))
    assert quality.forward_speed == pytest.approx(np.mean(speeds))
    assert quality.flips is None  # Hopper's root is not a free joint


def test_up_axis_of_a_free_root_body():
    env = gym.make("Ant-v5")
    env.reset(seed=0)
    data = env.unwrapped.data
    assert 0.9 < root_up_z(env) <= 1.0  # reset noise tilts it a little
    data.qpos[3:7] = [1.0, 0.0, 0.0, 0.0]
    assert root_up_z(env) == pytest.approx(1.0)
    data.qpos[3:7] = [0.0, 1.0, 0.0, 0.0]  # half a turn about x: on its back
    assert root_up_z(env) == pytest.approx(-1.0)
    data.qpos[3:7] = [np.cos(np.pi / 4), 0.0, np.sin(np.pi / 4), 0.0]  # a quarter turn about y: on its side
    assert root_up_z(env) == pytest.approx(0.0, abs=1e-9)
    assert root_up_z(gym.make("Hopper-v5")) is None


def test_flips_counted_on_the_shipped_ant(capsys):
    main(["--task", "ant", "--episodes", "1", "--seed-base", "0"])
    table = capsys.readouterr().out
    assert "| ant_ppo | 1 |" in table and table.count("\n") >= 3
    row = table.strip().splitlines()[-1].split("|")
    assert row[-2].strip() in {"0", "1"} and float(row[-3]) > 0  # flips 0/1 of 1; it walks forward


def test_checkpoints_need_a_run_folder(tmp_path):
    with pytest.raises(FileNotFoundError, match=r"expected model_<steps>_steps\.zip files"):
        checkpoints(tmp_path)


def test_table_marks_what_was_not_measured():
    from residual_mppi_gym.eval.prior_quality import PriorQuality

    row = PriorQuality("x", 2, 1.0, 0.5, 1, 10.0, None, None)
    assert format_table([row]).splitlines()[-1] == "| x | 2 | 1.0 ± 0.5 | 1 | 10 | — | — |"


def test_as_evaluated_reproduces_the_harness_prior_episode():
    """``--as-evaluated`` acts as ``residual-mppi evaluate``'s prior: the same seed gives the same return."""
    from residual_mppi_gym.eval.episodes import run_episode
    from residual_mppi_gym.eval.jobs import load_task_prior
    from residual_mppi_gym.eval.methods import METHODS, actor
    from residual_mppi_gym.eval.prior_quality import as_evaluated
    from residual_mppi_gym.priors.loading import read_prior_folder
    from residual_mppi_gym.priors.warm_start import source_path
    from residual_mppi_gym.tasks import get_task

    task = get_task("ant")
    env = task.make_env(max_episode_steps=150)
    harness = run_episode(env, actor(METHODS["prior"], env, load_task_prior(task)), task.addon_reward, seed=3)
    model, vec = read_prior_folder(source_path(task.prior).parent)  # what the CLI loads
    assert vec is not None and as_evaluated(model, None) == (model, None)
    evaluated, _ = as_evaluated(model, vec)
    quality = measure(evaluated, task.env_id, {**task.env_kwargs, "max_episode_steps": 150}, episodes=1, seed_base=3)
    assert quality.return_mean == harness.basic and quality.mean_length == harness.steps == 150
