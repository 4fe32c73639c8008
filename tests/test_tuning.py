"""``tune_config`` / ``residual-mppi tune``: on Pendulum with its exact model, at tiny K, on short episodes."""

import dataclasses
import math
import re

import gymnasium as gym
import numpy as np
import pytest
import torch

pytest.importorskip("optuna")

from residual_mppi_gym import MPPIConfig
from residual_mppi_gym.cli import main
from residual_mppi_gym.dynamics import PendulumDynamics
from residual_mppi_gym.rewards.pendulum import torque_penalty
from residual_mppi_gym.tasks import get_task
from residual_mppi_gym.tuning import (
    BudgetError,
    PlanTimer,
    SearchSpace,
    TuningProblem,
    compare_configs,
    config_line,
    parse_config_line,
    tune_config,
)
from residual_mppi_gym.tuning.objective import parse_seeds

#: The README's planning row at a tiny K and a short horizon (its control cost pinned): the hand-picked row of these tests.
TINY = MPPIConfig(horizon=5, samples=32, noise_std=0.5, temperature=1.0, prior_weight=1.0, control_cost="none")
FAST = {"base_config": TINY, "episode_steps": 50, "seeds": (0,)}


@pytest.fixture(autouse=True)
def _one_thread(one_thread):
    """Small plans run fastest on one thread (and the budget timings are per thread count)."""


@pytest.fixture(scope="module")
def pendulum():
    return get_task("pendulum")


def completed(result):
    return [row for row in result.trials if row.state == "complete"]


def test_tune_finds_a_config_whose_addon_beats_the_prior(pendulum):
    """Known answer: the torque penalty is reducible, so the best of a few trials pays less of it than the prior."""
    result = tune_config(pendulum, trials=5, **FAST)
    rows = completed(result)
    assert len(rows) == 5 and rows[0].hand_picked and not any(r.hand_picked for r in rows[1:])
    best = max(rows, key=lambda r: r.value)
    assert result.value == best.value and result.config == parse_config_line(config_line(result.config))
    comparison = compare_configs(pendulum, {"tuned": result.config}, seeds=(0,), episode_steps=50)
    prior, tuned = comparison.episodes["prior"][0], comparison.episodes["tuned"][0]
    assert tuned.addon > prior.addon + 5  # measured: -27.7 against -80.1
    assert tuned.total > prior.total and tuned.deviation > 0.1  # the behaviour changed
    assert math.isclose(comparison.scores["tuned"][0], result.value)  # the same episode as in the tuning
    assert result.value > result.prior_value and result.value >= result.hand_picked_value


def test_tradeoff_objective_without_the_basic_reward(pendulum_sac):
    """An env factory and no basic reward: the stated trade-off, the prior scoring 0."""
    result = tune_config(
        TuningProblem(lambda: gym.make("Pendulum-v1"), pendulum_sac, torque_penalty(2.0), PendulumDynamics()),
        loglik_weight=0.01,
        trials=3,
        **FAST,
    )
    assert result.objective.startswith("tradeoff") and result.prior_value == 0.0
    assert result.value > 0  # more add-on per step than the prior at a log-likelihood cost worth less
    with pytest.raises(ValueError, match="needs the basic reward"):
        problem = TuningProblem(lambda: gym.make("Pendulum-v1"), pendulum_sac, torque_penalty(2.0), PendulumDynamics())
        tune_config(problem, objective="total")
    with pytest.raises(ValueError, match="needs prior, dynamics"):
        tune_config(lambda: gym.make("Pendulum-v1"))


def test_seeded_runs_repeat(pendulum):
    first, second = (tune_config(pendulum, trials=3, seed=7, **FAST) for _ in range(2))
    assert first.trials == second.trials and first.config == second.config


def test_resuming_a_sqlite_study_continues_its_trial_count(pendulum, tmp_path):
    import optuna

    storage = f"sqlite:///{tmp_path / 'runs' / 'pendulum.db'}"
    first = tune_config(pendulum, trials=2, storage=storage, **FAST)
    assert [r.number for r in first.trials] == [0, 1]
    # a run killed mid-trial leaves it RUNNING: the next run marks it failed and asks again
    optuna.load_study(study_name=first.study_name, storage=storage).ask().set_user_attr("config", config_line(TINY))
    resumed = tune_config(pendulum, trials=4, storage=storage, **FAST)
    assert [(r.number, r.state) for r in resumed.trials] == [
        (0, "complete"),
        (1, "complete"),
        (2, "failed"),
        (3, "complete"),
        (4, "complete"),
    ]
    assert resumed.trials[:2] == first.trials  # the finished trials were kept, not rerun
    again = tune_config(pendulum, trials=4, storage=storage, **FAST)  # nothing left to do
    assert again.trials == resumed.trials and again.config == resumed.config
    with pytest.raises(ValueError, match=r"made with other settings \(seeds: \[0\] there, \[1\] here"):
        tune_config(pendulum, trials=4, storage=storage, study_name=first.study_name, **{**FAST, "seeds": (1,)})


def test_a_budget_nothing_meets_is_a_clear_error(pendulum, capsys):
    with pytest.raises(BudgetError, match=r"the cheapest in the search space, K=16 samples and horizon T=2, takes .* ms") as err:
        tune_config(pendulum, budget_ms=1e-6, search_space=SearchSpace(samples=(16, 64), horizons=(2, 5)), **FAST)
    assert "to at least" in str(err.value) and "--samples, --horizons" in str(err.value)
    argv = ["tune", "--task", "pendulum", "--budget-ms", "1e-6", "--storage", "sqlite:///:memory:", "--no-progress"]
    assert main(argv) == 2
    assert "no planner configuration meets the per-step budget of 1e-06 ms" in capsys.readouterr().err
    for bad in (0, -1.0, math.inf, True):
        with pytest.raises(ValueError, match="budget_ms must be a positive"):
            tune_config(pendulum, budget_ms=bad, **FAST)


def test_budget_searches_k_and_t_and_prunes_what_is_over(pendulum, monkeypatch):
    """With fake timings (ms = K·T/100) only K=16, T=2 of the 9 pairs fits 0.5 ms: every finished trial has it."""

    def fake_ms(self, samples, horizon):
        return self.cache.setdefault(self.key(samples, horizon), samples * horizon / 100)

    monkeypatch.setattr(PlanTimer, "ms", fake_ms)
    space = SearchSpace(samples=(16, 64, 256), horizons=(2, 5, 10))
    base = MPPIConfig(horizon=10, samples=256, noise_std=0.5, temperature=1.0, prior_weight=1.0)  # 25.6 "ms"
    result = tune_config(pendulum, budget_ms=0.5, search_space=space, trials=3, **{**FAST, "base_config": base})
    rows = completed(result)
    assert len(rows) == 3 and {(r.samples, r.horizon) for r in rows} == {(16, 2)}
    over = [r for r in result.trials if r.state == "over budget"]
    assert over and all(r.plan_ms > 0.5 for r in over) and all(r.plan_ms <= 0.5 for r in rows)
    assert result.config.samples == 16 and result.config.horizon == 2
    # the hand-picked row over budget: scored as the reference, never chosen
    hand = result.trials[0]
    assert hand.hand_picked and hand.state == "over budget" and hand.plan_ms == 25.6
    assert math.isfinite(hand.value) and result.hand_picked_value == hand.value
    assert all(math.isnan(r.value) for r in over if not r.hand_picked)


def test_plan_timer_caches_and_infers_from_a_cheaper_pair():
    calls = []

    def plan_call(samples, horizon):
        calls.append((samples, horizon))
        return lambda: None

    timer = PlanTimer(plan_call, {"64x2": 50.0}, repeats=1)
    assert timer.within(128, 3, 10.0) == (False, 50.0) and calls == []  # dominates an over-budget pair
    ok, ms = timer.within(16, 2, 10.0)
    assert ok and ms < 10.0 and calls == [(16, 2)]
    timer.within(16, 2, 10.0)
    assert calls == [(16, 2)]  # cached


@pytest.mark.parametrize(
    "config",
    [
        TINY,
        MPPIConfig(),
        MPPIConfig(horizon=2, samples=10_000, noise_std=0.13038404810405296, temperature=5e-5, prior_weight=1e-7),
        MPPIConfig(noise_std=(0.1, 0.2, 0.3), dtype="float64", top_ratio=0.05, objective="guided", seed=None, discount=1.0),
        MPPIConfig(control_cost="abs", include_nominal=False, precision="bf16", basic_weight=2.5, device="cpu"),
    ],
    ids=["tiny", "default", "halfcheetah", "per-dimension", "other-fields"],
)
def test_the_printed_line_evaluates_to_an_equal_config(config):
    line = config_line(config)
    assert line.startswith("MPPIConfig(horizon=") and eval(line, {"MPPIConfig": MPPIConfig}) == config
    assert parse_config_line(line) == config


def test_parse_config_line_refuses_what_is_not_a_literal_line():
    for bad, match in (
        ("MPPIConfig(samples=__import__('os'))", "must be a literal"),
        ("MPPIConfig(64)", "keyword arguments only"),
        ("dict(samples=3)", "keyword arguments only"),
        ("MPPIConfig(sample=3)", "has no field 'sample'"),
        ("MPPIConfig(samples=0)", "samples must be an integer >= 1"),
        ("MPPIConfig(", "expected a line"),
    ):
        with pytest.raises(ValueError, match=re.escape(match)):
            parse_config_line(bad)


def test_cli_prints_a_ready_line_and_the_trials_table(tmp_path, capsys, pendulum):
    storage = f"sqlite:///{tmp_path / 'p.db'}"
    argv = ["tune", "--task", "pendulum", "--trials", "3", "--episode-steps", "50", "--seeds", "0"]
    argv += ["--base", config_line(TINY), "--storage", storage, "--no-progress", "--holdout-seeds", "5-6"]
    assert main(argv) == 0
    out = capsys.readouterr().out
    lines = out.splitlines()
    line = lines[lines.index("best config:") + 1]
    printed = eval(line, {"MPPIConfig": MPPIConfig})
    resumed = tune_config(pendulum, trials=3, storage=storage, **FAST)  # the same study: nothing new to run
    assert printed == resumed.config
    assert "| # | state | value | σ | λ | ω′ | K | T |" in out and "| 0* | complete |" in out
    assert "held-out seeds [5, 6]" in out and "| tuned − hand-picked |" in out


def test_compare_is_paired(pendulum):
    comparison = compare_configs(pendulum, {"a": TINY, "b": TINY}, seeds=(3, 4), episode_steps=20)
    mean, se, wins = comparison.paired("b", "a")
    assert (mean, se, wins) == (0.0, 0.0, 0)  # the same config on the same seeds: the same episodes
    assert comparison.values("a", "total") == comparison.values("b", "total")
    diff = np.subtract(comparison.values("a", "score"), comparison.values("prior", "score"))
    assert comparison.paired("a", "prior")[0] == pytest.approx(diff.mean())
    assert comparison.paired("a", "prior")[1] == pytest.approx(diff.std(ddof=1) / np.sqrt(2))
    with pytest.raises(ValueError, match="names other than 'prior'"):
        compare_configs(pendulum, {"prior": TINY}, seeds=(0,))


def test_bad_settings_are_refused(pendulum):
    assert parse_seeds("0,2-4") == (0, 2, 3, 4)
    with pytest.raises(ValueError, match="expected seeds like"):
        parse_seeds("0,x")
    with pytest.raises(ValueError, match="must not repeat"):
        tune_config(pendulum, seeds=(1, 1))
    with pytest.raises(ValueError, match="trials must be an integer >= 1"):
        tune_config(pendulum, trials=0)
    with pytest.raises(ValueError, match="episode_steps must be an integer >= 1"):
        tune_config(pendulum, episode_steps=0)
    with pytest.raises(ValueError, match=r"SearchSpace.samples must be a non-empty sequence"):
        SearchSpace(samples=())
    with pytest.raises(ValueError, match="objective must be one of"):
        tune_config(pendulum, objective="best")
    assert SearchSpace().resolve(gym.spaces.Box(-2.0, 2.0, (1,))).noise_std == pytest.approx((0.02, 2.0))
    with pytest.raises(ValueError, match="unbounded"):
        SearchSpace().resolve(gym.spaces.Box(-np.inf, np.inf, (1,)))
    assert torch.get_num_threads() == 1


def test_a_termination_the_prior_does_not_have_ranks_below_the_prior_on_that_seed():
    from residual_mppi_gym.tuning.objective import EpisodeScore, TuneObjective

    def episode(total, steps=200, terminated=False, addon=10.0):
        return EpisodeScore(0, steps, total - addon, addon, total, 0.0, 0.1, 1.0, terminated)

    prior = episode(100.0)
    goal = TuneObjective("total")
    assert goal.score(episode(150.0), prior) == 150.0
    assert goal.score(episode(150.0, steps=90, terminated=True), prior) == 100.0 - 100.0  # min(150, 100) − |100|
    assert goal.score(episode(40.0, steps=90, terminated=True), prior) == 40.0 - 100.0
    ended_prior = episode(100.0, steps=120, terminated=True)
    assert goal.score(episode(150.0, steps=90, terminated=True), ended_prior) == 150.0  # the prior fell too: no rule
    trade = TuneObjective("tradeoff", loglik_weight=0.0)
    assert trade.score(episode(150.0, addon=20.0, steps=100, terminated=True), prior) < trade.score(prior, prior)


def test_compare_tables_show_episode_length_and_terminations(pendulum):
    from residual_mppi_gym.tuning import compare_configs

    result = compare_configs(pendulum, {"plain": pendulum.config}, seeds=[0, 1], episode_steps=5)
    table = result.table()
    assert table.splitlines()[0].endswith("| steps | terminated |")
    assert all(row.rstrip().endswith("0/2 |") for row in table.splitlines()[2:4])  # Pendulum never terminates
    assert all(not e.terminated and e.steps == 5 for eps in result.episodes.values() for e in eps)


def test_a_tuning_problem_passes_the_termination_predicate_to_the_planner():
    """``termination='mask'`` (or ``do_no_harm``) needs the env's predicate: a TuningProblem takes it, a task brings its own."""
    from residual_mppi_gym.errors import MissingComponentError
    from residual_mppi_gym.tasks import get_task
    from residual_mppi_gym.tuning.objective import make_problem

    task = get_task("pendulum")
    done = lambda x, u, x1: x1[:, 2].abs() > 7.0  # noqa: E731 - spinning too fast
    config = dataclasses.replace(task.config, samples=16, horizon=3, termination="mask")
    problem = TuningProblem(task.make_env, task.load_prior(), addon_reward=task.addon_reward, dynamics=task.dynamics(),
                            terminated=done)  # fmt: skip
    comparison = compare_configs(problem, {"masked": config}, seeds=(0,), episode_steps=5, progress=False)
    assert len(comparison.episodes["masked"]) == 1
    without = TuningProblem(task.make_env, task.load_prior(), addon_reward=task.addon_reward, dynamics=task.dynamics())
    with pytest.raises(MissingComponentError, match="needs the env's termination"):
        compare_configs(without, {"masked": config}, seeds=(0,), episode_steps=5, progress=False)
    hopper = get_task("hopper")
    assert make_problem(hopper, episode_steps=5)[0].terminated is hopper.terminated


def test_a_time_limit_starts_no_trial_that_would_end_past_it(pendulum, monkeypatch, capsys):
    """A virtual clock where every episode takes 10 s: a 35 s limit fits three 1-seed trials, and says it stopped."""
    from residual_mppi_gym.tuning import objective, search

    now = [0.0]
    monkeypatch.setattr(search.time, "monotonic", lambda: now[0])
    episode = objective.Problem.planner_episode

    def ten_seconds(self, *args, **kwargs):
        now[0] += 10.0
        return episode(self, *args, **kwargs)

    monkeypatch.setattr(objective.Problem, "planner_episode", ten_seconds)
    result = tune_config(pendulum, trials=6, time_limit_s=35.0, **FAST)
    assert len(result.trials) == 3 and now[0] == 30.0  # at 30 s a fourth would end at 40 s
    assert result.stopped is not None and "stopped by the 35 s time limit after 3 of 6 trials" in result.stopped
    assert tune_config(pendulum, trials=2, time_limit_s=1e6, **FAST).stopped is None  # within it: no note
    # a limit shorter than one trial still runs the first (the hand-picked row): there is always a result
    short = tune_config(pendulum, trials=3, time_limit_s=1.0, **FAST)
    assert [r.hand_picked for r in short.trials] == [True] and short.stopped is not None
    for bad in (0, -1.0, math.nan, True, "600"):
        with pytest.raises(ValueError, match="time_limit_s must be a positive number of seconds"):
            tune_config(pendulum, time_limit_s=bad, **FAST)
    argv = ["tune", "--task", "pendulum", "--trials", "6", "--episode-steps", "50", "--seeds", "0", "--time-limit", "35"]
    assert main([*argv, "--base", config_line(TINY), "--storage", "sqlite:///:memory:", "--no-progress"]) == 0
    assert "stopped by the 35 s time limit after 3 of 6 trials" in capsys.readouterr().out
