"""``tune_config(..., search_space="auto")``: λ and ω′ centred on the problem's own score spreads (issue 41)."""

from __future__ import annotations

import dataclasses
import itertools
import math
import warnings

import gymnasium as gym
import numpy as np
import pytest
import torch

from residual_mppi_gym import MPPIConfig
from residual_mppi_gym.errors import ResidualMPPIWarning
from residual_mppi_gym.priors import TorchPrior
from residual_mppi_gym.tuning import SearchSpace, TuningProblem, tune_config
from residual_mppi_gym.tuning.objective import make_problem
from residual_mppi_gym.tuning.search import compute_neutral_horizons
from residual_mppi_gym.tuning.spreads import (
    LADDER_FACTOR,
    LAMBDA_RATIO,
    RHO,
    SCALED_LAMBDA_RATIO,
    Spreads,
    measure_spreads,
    next_rung,
    rung_sigmas,
    spread_space,
)


class Line(gym.Env):
    """``x' = x + 0.1 u``, ``u`` in [-2, 2]."""

    observation_space = gym.spaces.Box(-10.0, 10.0, (1,), dtype=np.float32)
    action_space = gym.spaces.Box(-2.0, 2.0, (1,), dtype=np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.x = np.zeros(1, np.float32)
        return self.x.copy(), {}

    def step(self, action):
        self.x = (self.x + 0.1 * np.clip(action, -2, 2)).astype(np.float32)
        return self.x.copy(), float(-(self.x[0] ** 2)), False, False, {}


PRIOR = TorchPrior(lambda x: torch.distributions.Normal(-x, 0.5), action_space=Line.action_space)


def model(x, u):
    return x + 0.1 * u


def goal(x, u, x1):
    return -((x1[:, 0] - 1.0) ** 2)


def _problem(prior_weight: float, addon=goal):
    base = MPPIConfig(horizon=4, samples=64, noise_std=0.5, temperature=0.1, prior_weight=prior_weight, seed=0)
    return make_problem(TuningProblem(Line, PRIOR, addon_reward=addon, dynamics=model), base_config=base, episode_steps=20)[0]


def test_the_space_is_centred_on_the_spreads():
    space = spread_space(Spreads(addon=2.0, log_prob=50.0, steps=20), SearchSpace())
    assert space.temperature == pytest.approx(tuple(2.0 * r for r in LAMBDA_RATIO))
    assert space.prior_weight == pytest.approx(tuple(2.0 / 50.0 * r for r in RHO))
    assert space.noise_std is None and space.samples == SearchSpace().samples  # σ, K and T as the default


def test_the_log_likelihoods_spread_is_measured_per_unit_of_prior_weight():
    assert measure_spreads(_problem(0.1), seed=0).steps == 20
    small, large = measure_spreads(_problem(0.1), seed=0, steps=1), measure_spreads(_problem(1.0), seed=0, steps=1)
    assert small.addon > 0 and small.log_prob > 0
    # one step from the same state with the same seeded samples: the add-on's spread is the same, log π's scales with ω′
    assert large.addon == pytest.approx(small.addon, rel=1e-5)
    assert large.log_prob == pytest.approx(small.log_prob, rel=1e-5)


def test_an_add_on_that_never_varies_falls_back_to_the_default_ranges():
    flat = _problem(0.1, addon=lambda x, u, x1: torch.zeros(x.shape[0]))
    with pytest.warns(ResidualMPPIWarning, match="falls back to the default"):
        space = spread_space(measure_spreads(flat, seed=0), SearchSpace())
    assert space == SearchSpace()


def test_tune_config_auto_searches_the_centred_ranges():
    problem = TuningProblem(Line, PRIOR, addon_reward=goal, dynamics=model)
    base = MPPIConfig(horizon=4, samples=32, noise_std=0.5, temperature=0.1, prior_weight=0.1, seed=0)
    result = tune_config(problem, base_config=base, search_space="auto", trials=3, episode_steps=10, seeds=(0,),
                         progress=False)  # fmt: skip
    spreads = measure_spreads(_problem(0.1), seed=0)
    low, high = (spreads.addon * r for r in LAMBDA_RATIO)
    assert all(low <= t.temperature <= high for t in result.trials if not t.hand_picked)
    with pytest.raises(ValueError, match="a SearchSpace or 'auto'"):
        tune_config(problem, base_config=base, search_space="wide", trials=1, episode_steps=5, seeds=(0,))


def test_auto_searches_the_horizon_at_the_bases_compute():
    problem = TuningProblem(Line, PRIOR, addon_reward=goal, dynamics=model)
    base = MPPIConfig(horizon=4, samples=32, noise_std=0.5, temperature=0.1, prior_weight=0.1, seed=0)
    assert compute_neutral_horizons(base) == {4: 32, 8: 16, 12: 11}
    result = tune_config(problem, base_config=base, search_space="auto", trials=12, episode_steps=6, seeds=(0,),
                         progress=False, prune=False)  # fmt: skip
    pairs = {(t.horizon, t.samples) for t in result.trials}
    assert pairs <= {(4, 32), (8, 16), (12, 11)} and len({h for h, _ in pairs}) > 1  # T varies, K·T stays ~128
    assert next(t for t in result.trials if t.hand_picked).horizon == 4
    # with explicit ranges K and T stay the base's (more samples are never worse)
    plain = tune_config(problem, base_config=base, trials=3, episode_steps=6, seeds=(0,), progress=False)
    assert {(t.horizon, t.samples) for t in plain.trials} == {(4, 32)}


def test_pruning_stops_trials_below_the_median_after_a_seed_and_counts_them(tmp_path):
    problem = TuningProblem(Line, PRIOR, addon_reward=goal, dynamics=model)
    base = MPPIConfig(horizon=4, samples=32, noise_std=0.5, temperature=0.1, prior_weight=0.1, seed=0)
    storage = f"sqlite:///{tmp_path / 'study.db'}"
    kwargs = dict(base_config=base, trials=10, episode_steps=8, seeds=(0, 1, 2), progress=False, storage=storage)
    result = tune_config(problem, search_space="auto", **kwargs)  # prune=None: on with "auto"
    pruned = [t for t in result.trials if t.state.startswith("pruned after")]
    complete = [t for t in result.trials if t.state == "complete"]
    assert pruned and len(pruned) + len(complete) == 10  # pruned trials count towards trials
    assert all(not t.hand_picked for t in pruned)
    assert all(math.isnan(t.value) and 1 <= t.episodes < 3 for t in pruned)  # no value: scored on its first seeds only
    assert all(t.episodes == 3 for t in complete)
    assert f"| {pruned[0].terminated}/{pruned[0].episodes} |" in result.table()
    assert result.value == max(t.value for t in complete)  # a pruned trial is never chosen
    again = tune_config(problem, search_space="auto", **kwargs)  # resumed: nothing left to run
    assert len(again.trials) == len(result.trials)
    # without pruning, every trial runs every seed
    off = tune_config(problem, base_config=base, search_space="auto", trials=6, episode_steps=8, seeds=(0, 1, 2),
                      progress=False, prune=False)  # fmt: skip
    assert all(t.state == "complete" for t in off.trials)


class Cliff(Line):
    """:class:`Line` that ends past ``x = 0.5``: the add-on's goal (1) lies over the edge; the prior stays at 0."""

    def step(self, action):
        obs, reward, _, truncated, info = super().step(action)
        return obs, reward, bool(obs[0] > 0.5), truncated, info


def test_the_tuner_warns_when_the_hand_picked_row_falls_where_the_prior_does_not():
    base = MPPIConfig(horizon=4, samples=64, noise_std=0.5, temperature=0.1, prior_weight=1e-3, seed=0)
    kwargs = dict(base_config=base, trials=2, episode_steps=20, seeds=(0, 1), progress=False)
    with pytest.warns(ResidualMPPIWarning, match=r"the hand-picked row \(trial 0\) MPPIConfig\(.*\) ended by termination "
                      r"on 2 of 2 tuning seeds where the prior did not: tuning started from a row that falls"):  # fmt: skip
        result = tune_config(TuningProblem(Cliff, PRIOR, addon_reward=goal, dynamics=model), **kwargs)
    assert result.trials[0].terminated == 2 and not any(e.terminated for e in result.prior_episodes)
    import warnings

    from residual_mppi_gym.tuning import compare_configs

    seen = compare_configs(TuningProblem(Cliff, PRIOR, addon_reward=goal, dynamics=model), {"base": base}, seeds=(0, 1),
                           episode_steps=20, progress=False)  # fmt: skip
    assert seen.falls_beyond("base") == 2 and seen.falls_beyond("prior", "base") == 0
    assert "| falls the other has not |" in seen.table() and seen.table().splitlines()[-1].endswith("| 2/2 |")
    with warnings.catch_warnings():  # the same search where nothing falls: no warning
        warnings.simplefilter("error", ResidualMPPIWarning)
        tune_config(TuningProblem(Line, PRIOR, addon_reward=goal, dynamics=model), **kwargs)


def test_tune_config_warns_when_the_chosen_row_is_not_clearly_above_the_prior():
    """An add-on the prior already serves best (x → 0): no row can gain, and the tuner says so; a new goal: no word."""
    base = MPPIConfig(horizon=4, samples=32, noise_std=0.5, temperature=0.1, prior_weight=0.1, seed=0)
    kwargs = dict(base_config=base, trials=3, episode_steps=10, seeds=(0, 1, 2), progress=False)
    served = TuningProblem(Line, PRIOR, addon_reward=lambda x, u, x1: -(x1[:, 0] ** 2), dynamics=model)
    with pytest.warns(ResidualMPPIWarning, match=r"is not clearly better than the prior acting alone .* 3 seed\(s\)"):
        result = tune_config(served, **kwargs)
    assert result.value <= result.prior_value + 1e-3
    with warnings.catch_warnings():
        warnings.simplefilter("error", ResidualMPPIWarning)
        result = tune_config(TuningProblem(Line, PRIOR, addon_reward=goal, dynamics=model), **kwargs)
    assert result.value > result.prior_value


def test_auto_tries_the_bases_spread_scaled_row_second():
    """``λ = 0.3·s_R``, ``ω′ = 1·s_R/s_π`` from the spreads the space is centred on (``MPPIConfig()`` scaled)."""
    from residual_mppi_gym.tuning.spreads import SCALED_LAMBDA_RATIO, SCALED_RHO, spread_scaled

    problem = TuningProblem(Line, PRIOR, addon_reward=goal, dynamics=model)
    base = MPPIConfig(horizon=4, samples=32, noise_std=0.5, temperature=0.1, prior_weight=0.1, seed=0)
    result = tune_config(problem, base_config=base, search_space="auto", trials=3, episode_steps=8, seeds=(0,),
                         progress=False)  # fmt: skip
    spreads = measure_spreads(make_problem(problem, base_config=base, episode_steps=8)[0], 0)
    second = result.trials[1]
    assert second.spread_scaled and not second.hand_picked
    assert result.trials[2].spread_scaled and result.trials[2].noise_std == 1.5  # the σ ladder's next rung, σ × 3
    assert second.temperature == pytest.approx(SCALED_LAMBDA_RATIO * spreads.addon, rel=5e-3)
    assert second.prior_weight == pytest.approx(SCALED_RHO * spreads.addon / spreads.log_prob, rel=5e-3)
    assert (second.noise_std, second.horizon, second.samples) == (0.5, 4, 32)  # the base's other fields
    assert "| 1† |" in result.table()
    assert spread_scaled(base, Spreads(addon=0.0, log_prob=1.0, steps=20)) is None  # nothing to scale
    plain = tune_config(problem, base_config=base, trials=2, episode_steps=8, seeds=(0,), progress=False)
    assert not any(t.spread_scaled for t in plain.trials)  # only with search_space="auto"


def test_next_rung_walks_up_while_better_else_down():
    assert next_rung({}, -2, 2) == 0
    assert next_rung({0: 1.0}, -2, 2) == 1
    assert next_rung({0: 1.0, 1: 2.0, 2: 3.0}, -2, 2) is None  # the top reached
    assert next_rung({0: 1.0, 1: 0.5}, -2, 2) == -1  # up was worse: down
    assert next_rung({0: 1.0, 1: 0.5, -1: 0.9}, -2, 2) is None  # down worse too: σ_base was best
    assert next_rung({0: 1.0, 1: -math.inf, -1: 2.0, -2: 3.0}, -2, 2) is None  # a pruned rung counts as worse
    assert next_rung({0: 1.0}, -1, 0) == -1  # nothing above: down at once
    assert next_rung({0: 1.0, 1: 1.0}, 0, 1) is None  # a tie is not better


@pytest.mark.parametrize(
    ("sigma", "low", "high"),
    [(0.1, 0.02, 2.0), (0.1, 0.01, 1.0), (1.0, 0.01, 1.0), (0.01, 0.01, 1.0), (0.05, 0.01, 0.4), (0.3, 0.001, 300.0)],
)
def test_rung_sigmas_step_by_the_factor_to_the_ends_of_the_range(sigma, low, high):
    """Full rungs ×3 inside the range, then the range's end where it is at least √3 beyond the last one."""
    rungs = rung_sigmas(sigma, (low, high))
    assert rungs[0] == sigma and list(rungs) == list(range(min(rungs), max(rungs) + 1))  # consecutive, ordered
    values = list(rungs.values())
    assert all(low * (1 - 1e-9) <= v <= high * (1 + 1e-9) for v in values)
    steps = [b / a for a, b in itertools.pairwise(values)]
    assert all(math.sqrt(LADDER_FACTOR) * 0.99 <= r <= LADDER_FACTOR * 1.01 for r in steps)  # no near-copies
    top, bottom = values[-1], values[0]
    assert top * LADDER_FACTOR > high * 0.99 or top == pytest.approx(high, rel=2e-3)  # reached the top
    assert bottom / LADDER_FACTOR < low * 1.01 or bottom == pytest.approx(low, rel=2e-3)  # and the bottom
    if high / top > 1.01:  # stopped short of the end: only where the end was too near the last rung
        assert high / top < math.sqrt(LADDER_FACTOR)


def test_auto_walks_the_sigma_ladder_each_rung_scaled_at_its_own_sigma():
    """The rungs are tried first, in next_rung's order, each with λ and ω′ from spreads measured at its own σ."""
    problem = TuningProblem(Line, PRIOR, addon_reward=goal, dynamics=model)
    for sigma in (0.05, 1.5):
        base = MPPIConfig(horizon=4, samples=32, noise_std=sigma, temperature=0.1, prior_weight=0.1, seed=0)
        result = tune_config(problem, base_config=base, search_space="auto", trials=8, episode_steps=8, seeds=(0,),
                             progress=False, prune=False)  # fmt: skip
        rungs = [t for t in result.trials if t.spread_scaled]
        by_sigma = {v: k for k, v in rung_sigmas(sigma, (0.02, 2.0)).items()}  # σ's range: the box
        low, high = min(by_sigma.values()), max(by_sigma.values())
        values: dict[int, float] = {}
        for t in rungs:
            k = by_sigma[t.noise_std]
            assert next_rung(values, low, high) == k, (sigma, t.number, values)
            values[k] = t.value
            at = make_problem(problem, base_config=dataclasses.replace(base, noise_std=t.noise_std), episode_steps=8)[0]
            assert t.temperature == pytest.approx(SCALED_LAMBDA_RATIO * measure_spreads(at, 0).addon, rel=5e-3)
        assert [t.number for t in rungs] == list(range(1, len(rungs) + 1))  # before TPE's own picks
        assert next_rung(values, low, high) is None and len(rungs) >= 2
