"""Data where the plan goes (issue 41): learn_dynamics(..., plan=PlanRounds(...)) and its coverage report."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
import torch

from residual_mppi_gym.dynamics import DynamicsTrainingConfig, MLPDynamics, TransitionDataset
from residual_mppi_gym.errors import ResidualMPPIWarning
from residual_mppi_gym.pipelines.learn_dynamics import LearnConfig, learn_dynamics
from residual_mppi_gym.pipelines.plan_data import OUTSIDE_WARNING, PlanRounds, nearest_distance, plan_coverage
from residual_mppi_gym.planner.config import MPPIConfig
from residual_mppi_gym.priors import TorchPrior

GOAL = 2.0


class Line(gym.Env):
    """``x' = x + 0.2 u`` on a line, ``u`` in [-1, 1], starting near 0; the env's reward is ``-x²``."""

    observation_space = gym.spaces.Box(-10.0, 10.0, (1,), dtype=np.float32)
    action_space = gym.spaces.Box(-1.0, 1.0, (1,), dtype=np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.x = self.np_random.uniform(-0.2, 0.2, (1,)).astype(np.float32)
        return self.x.copy(), {}

    def step(self, action):
        self.x = np.clip(self.x + 0.2 * np.clip(action, -1, 1), -10, 10).astype(np.float32)
        return self.x.copy(), float(-(self.x[0] ** 2)), False, False, {}


class HoldZero(TorchPrior):
    """``π(u|x) = N(-2x, 0.3²)``: keeps x at 0; ``predict`` gives its mode, as SB3's does."""

    def __init__(self) -> None:
        super().__init__(lambda x: torch.distributions.Normal(-2.0 * x, 0.3), action_space=Line.action_space)

    def predict(self, obs, state=None, episode_start=None, deterministic=True):
        return np.clip(-2.0 * np.asarray(obs, dtype=np.float32), -1, 1), state


def go_to_goal(obs, action, next_obs):
    """The add-on: be at x = 2, ``(N, 1), (N, 1), (N, 1) -> (N,)``."""
    return -((next_obs[:, 0] - GOAL) ** 2)


def _line_env() -> gym.Env:
    return gym.wrappers.TimeLimit(Line(), max_episode_steps=40)


CONFIG = LearnConfig(DynamicsTrainingConfig(max_steps=300, eval_every=100, patience=8, horizon=4), hidden=(32, 32),
                     progress=False)  # fmt: skip
PLANNER = MPPIConfig(horizon=5, samples=128, noise_std=0.5, temperature=0.1, prior_weight=0.01, seed=0)


def test_nearest_distance_known_answer():
    data = np.array([[0.0, 0.0], [1.0, 0.0]])
    queries = np.array([[0.0, 0.0], [3.0, 0.0], [1.0, 4.0]])
    got = nearest_distance(queries, data, np.array([1.0, 2.0]))
    np.testing.assert_allclose(got, [0.0, 2.0 / np.sqrt(2), 2.0 / np.sqrt(2)], rtol=1e-6)


def _dataset(rows: np.ndarray) -> TransitionDataset:
    data = TransitionDataset(Line.observation_space, Line.action_space, capacity=len(rows))
    for i, x in enumerate(rows):
        data.add(np.array([x], np.float32), np.array([0.0], np.float32), np.array([x], np.float32), 0.0,
                 False, i % 50 == 49)  # fmt: skip
    return data


def test_coverage_counts_rows_outside_the_training_data():
    rng = np.random.default_rng(0)
    train, prior = _dataset(rng.normal(0, 1, 2000)), _dataset(rng.normal(0, 1, 1000))
    model = MLPDynamics(Line.observation_space, Line.action_space, hidden=(8,))
    near, far = rng.normal(0, 1, 1000), rng.normal(6, 1, 1000)
    inside = plan_coverage(model, train, prior, _dataset(near), go_to_goal, round=1, horizon=4)
    outside = plan_coverage(model, train, prior, _dataset(far), go_to_goal, round=1, horizon=4)
    assert inside.outside_share < OUTSIDE_WARNING  # about 1 %: rows like the prior's own
    assert outside.outside_share > 0.9
    assert outside.distance_median > 10 * inside.distance_median
    assert inside.addon_per_step == pytest.approx(-np.mean((near - GOAL) ** 2), rel=1e-5)
    assert outside.addon_per_step == pytest.approx(-np.mean((far - GOAL) ** 2), rel=1e-5)
    assert (inside.episodes, inside.transitions, inside.terminated_episodes) == (20, 1000, 0)


def test_a_second_round_trains_where_the_plan_goes_and_the_warning_says_so():
    plan = PlanRounds(PLANNER, rounds=1, steps=600, held_out=200)
    with pytest.warns(ResidualMPPIWarning, match="outside the model's training data"):
        _, one = learn_dynamics(_line_env(), HoldZero(), 1200, noise=0.1, config=CONFIG, addon=go_to_goal, plan=plan)
    (first,) = one.coverage
    assert first.outside_share > 0.5  # the prior's data stay near 0, the plan leads towards 2
    assert first.addon_per_step > first.prior_addon_per_step
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        _, two = learn_dynamics(_line_env(), HoldZero(), 1200, noise=0.1, config=CONFIG, addon=go_to_goal,
                                plan=PlanRounds(PLANNER, rounds=2, steps=600, held_out=200))  # fmt: skip
    assert [c.round for c in two.coverage] == [1, 2]
    assert two.coverage[0] == first  # the same first round, seeded
    assert two.train_transitions == one.train_transitions + 600
    assert two.coverage[1].outside_share < OUTSIDE_WARNING < first.outside_share
    assert two.coverage[1].open_loop_error[-1] < first.open_loop_error[-1]
    assert not [w for w in caught if issubclass(w.category, ResidualMPPIWarning)]
    assert len(two.to_dict()["coverage"]) == 2 and "round 2 model" in two.summary()


def test_plan_rounds_refuses_bad_values():
    with pytest.raises(ValueError, match="rounds must be an integer >= 1"):
        PlanRounds(rounds=0)
    with pytest.raises(ValueError, match="held_out as a share"):
        PlanRounds(held_out=1.5)
    with pytest.raises(ValueError, match="noise"):
        PlanRounds(noise=-0.1)
    with pytest.raises(TypeError, match="must be an MPPIConfig"):
        PlanRounds(planner={"samples": 10})
    with pytest.raises(ValueError, match="needs the add-on"):
        learn_dynamics(_line_env(), HoldZero(), 1200, noise=0.1, config=CONFIG, plan=PlanRounds(PLANNER))


# -- the command line: residual-mppi learn-dynamics --plan-rounds ----------------------------------
PLAN_FLAGS = ["--plan-config", "horizon=4,samples=32,noise_std=0.5,temperature=1.0,prior_weight=0.5,seed=0",
              "--plan-steps", "200", "--plan-held-out", "100"]  # fmt: skip


def _learn_argv(out, *extra):
    return ["learn-dynamics", "--env-id", "Pendulum-v1", "--prior", "pendulum_sac", "--steps", "600", "--held-out", "200",
            "--train-steps", "20", "--eval-every", "10", "--hidden", "32", "32", "--no-progress", "--out", str(out),
            *extra]  # fmt: skip


def test_the_command_runs_two_rounds_and_says_so(tmp_path, capsys):
    import json

    from residual_mppi_gym.cli import main

    out = tmp_path / "rounds"
    assert main(_learn_argv(out, "--addon", "pendulum", "--plan-rounds", "2", *PLAN_FLAGS)) == 0
    printed = capsys.readouterr().out
    assert "round 1 model on its planner's 100 held-out transitions" in printed
    assert "round 2 model on its planner's 100 held-out transitions" in printed
    manifest = json.loads((out / "manifest.json").read_text())
    plan = manifest["plan"]
    assert plan["rounds"] == 2 and (plan["steps"], plan["held_out"], plan["noise"]) == (200, 100, 0.1)
    assert plan["planner"].startswith("MPPIConfig(horizon=4, samples=32, noise_std=0.5, temperature=1.0, prior_weight=0.5")
    first, second = manifest["report"]["coverage"]
    assert (first["round"], second["round"]) == (1, 2)
    assert second["train_transitions"] == first["train_transitions"] + 200 == manifest["report"]["train_transitions"]
    assert "round(s) of the customized planner" in manifest["data"]


def test_without_plan_rounds_the_command_is_as_before(tmp_path, capsys):
    import json

    from residual_mppi_gym.cli import main

    out = tmp_path / "plain"
    assert main(_learn_argv(out, "--addon", "pendulum")) == 0
    assert "planner's" not in capsys.readouterr().out
    manifest = json.loads((out / "manifest.json").read_text())
    assert "plan" not in manifest and manifest["report"]["coverage"] == []


@pytest.mark.parametrize(
    ("extra", "said"),
    [
        (["--addon", "pendulum", "--plan-noise", "0.2"], "--plan-noise: expected it with --plan-rounds N"),
        (["--plan-rounds", "2"], "--plan-rounds runs the customized planner, which needs the add-on: give --addon"),
        (["--addon", "pendulum", "--plan-rounds", "2", "--plan-config", "samples=0"], "--plan-config: expected keywords"),
        (["--addon", "pendulum", "--plan-rounds", "2", "--plan-config", "bogus=1"], "MPPIConfig has no field 'bogus'"),
        (["--addon", "pendulum", "--plan-rounds", "2", "--plan-config", "samples=__import__('os')"], "must be a literal"),
        (["--addon", "pendulum", "--plan-rounds", "2", "--plan-config", "objective='guided'"], "objective='guided' scores"),
        (["--addon", "pendulum", "--plan-rounds", "2", "--plan-config", "do_no_harm=True"], "do_no_harm=True needs"),
    ],
)
def test_the_command_refuses_bad_plan_flags_before_anything_runs(tmp_path, capsys, extra, said):
    from residual_mppi_gym.cli import main

    out = tmp_path / "never"
    assert main(_learn_argv(out, *extra)) == 2
    err = capsys.readouterr().err
    assert err.startswith("residual-mppi learn-dynamics: error: ") and said in err and len(err.strip().splitlines()) == 1
    assert not out.exists()


def test_the_command_bounds_plan_rounds(tmp_path, capsys):
    from residual_mppi_gym.cli import main

    with pytest.raises(SystemExit) as exc:
        main(_learn_argv(tmp_path / "never", "--addon", "pendulum", "--plan-rounds", "0"))
    assert exc.value.code == 2 and "--plan-rounds" in capsys.readouterr().err


def test_the_warning_is_said_in_command_line_words():
    from residual_mppi_gym.cli.learn import in_cli_words
    from residual_mppi_gym.pipelines.plan_data import PlanCoverage, warn_outside

    coverage = PlanCoverage(round=2, train_transitions=10, transitions=10, episodes=1, terminated_episodes=0,
                            open_loop_error=(0.1,), zero_model_error=(0.2,), windows=1, outside_share=0.5, threshold=1.0,
                            distance_median=2.0, prior_distance_median=0.5, addon_per_step=0.0,
                            prior_addon_per_step=0.0)  # fmt: skip
    with pytest.warns(ResidualMPPIWarning) as caught:
        warn_outside(coverage, 2)
    said = in_cli_words(str(caught[0].message))
    assert said.endswith("Collect there: --plan-rounds 3") and "PlanRounds" not in said
