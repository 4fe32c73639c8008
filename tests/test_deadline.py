"""``MPPIConfig.deadline_ms``: samples scored in blocks while time remains, the prior's plan when none could be."""

from __future__ import annotations

import time

import gymnasium as gym
import numpy as np
import pytest
import torch

from residual_mppi_gym import MPPIConfig
from residual_mppi_gym.planner import ResidualMPPICore
from residual_mppi_gym.priors import TorchPrior

BOX1 = gym.spaces.Box(-1.0, 1.0, (1,))
PRIOR = TorchPrior(lambda x: torch.distributions.Normal(-0.5 * x, 0.3), action_space=BOX1, value=lambda x: 1.0 - x[:, 0] ** 2)


class _Slow:
    """``x' = x + 0.1u`` that sleeps ``seconds`` per call (a model too slow for its control rate)."""

    def __init__(self, seconds: float) -> None:
        self.seconds = seconds

    def __call__(self, x, u):
        time.sleep(self.seconds)
        return x + 0.1 * u


def _planner(dynamics, terminated=None, **config):
    cfg = MPPIConfig(noise_std=0.3, temperature=0.1, prior_weight=0.1, **config)
    addon = lambda x, u, x1: -((x1 - 1.0) ** 2).sum(-1)  # noqa: E731
    return ResidualMPPICore(PRIOR, dynamics, addon, torch.tensor([-1.0]), torch.tensor([1.0]), cfg, terminated=terminated)


def test_scoring_in_blocks_plans_exactly_what_scoring_at_once_does():
    """A deadline that is never reached: the blocks (the last one short) join into the same samples and weights."""
    options = dict(horizon=3, samples=500, top_ratio=0.3, termination="mask", value_margin=0.5, seed=3)
    done = lambda x, u, x1: x1[:, 0] > 0.25  # noqa: E731 - some samples end
    whole = _planner(lambda x, u: x + 0.1 * u, done, **options)
    blocked = _planner(lambda x, u: x + 0.1 * u, done, deadline_ms=60_000.0, deadline_block=64, **options)
    obs = torch.tensor([[0.0], [0.1]])
    torch.testing.assert_close(blocked.plan_batch(obs), whole.plan_batch(obs))
    a, b = whole.last_info, blocked.last_info
    assert b.samples_used == 500 and b.deadline_met and a.deadline_met is None
    for name in ("effective_sample_size", "best_score", "mean_score", "terminated_fraction", "below_prior_fraction"):
        np.testing.assert_allclose(getattr(b, name), getattr(a, name), rtol=1e-5, err_msg=name)


def test_the_deadline_holds_within_one_block():
    block_calls = 2  # T model steps per block, 2 ms each
    planner = _planner(_Slow(0.002), horizon=2, samples=4096, deadline_ms=30.0, deadline_block=128)
    latencies, used = [], []
    for _ in range(25):
        planner.plan_batch(torch.zeros(1, 1))
        latencies.append(planner.last_info.planning_ms)
        used.append(planner.last_info.samples_used)
    block_ms = block_calls * 2.0
    slack = 8.0  # sleep and scheduler jitter on a shared CPU
    assert np.percentile(latencies, 99) <= 30.0 + block_ms + slack, latencies
    # some blocks were scored, not all of them; a plan after a block timed in a busy moment of a shared CPU may
    # predict that none fits (samples_used 0), so "some" is most plans, not every one
    assert sum(u >= 128 for u in used) >= 20 and max(used) < 4096, used
    assert planner.last_info.row(0).samples_used == used[-1]


def test_the_priors_plan_when_not_even_the_nominal_fits():
    planner = _planner(_Slow(0.03), horizon=2, samples=256, deadline_ms=10.0)
    obs = torch.tensor([[0.4]])
    plan = planner.plan_batch(obs)
    info = planner.last_info
    nominal_first = -0.5 * 0.4  # the prior's mode at x
    assert plan[0, 0, 0].item() == pytest.approx(nominal_first)
    assert info.samples_used == 0 and info.fallback[0] and info.deadline_met is False
    assert info.action[0, 0] == pytest.approx(nominal_first) and info.row(0).samples_used == 0


def test_a_deadline_must_be_positive():
    with pytest.raises(ValueError, match="deadline_ms"):
        MPPIConfig(deadline_ms=0.0)
    with pytest.raises(ValueError, match="deadline_block"):
        MPPIConfig(deadline_ms=5.0, deadline_block=0)


def test_a_warm_started_plan_that_scores_nothing_is_still_the_priors():
    planner = _planner(_Slow(0.0), horizon=2, samples=256, deadline_ms=10.0, warm_start=True)
    obs = torch.tensor([[0.4]])
    planner.plan_batch(obs)  # a plan to warm-start from, in time
    planner.dynamics.fn.seconds = 0.03  # now the nominal's rollout alone overruns
    plan = planner.plan_batch(obs)
    assert planner.last_info.samples_used == 0
    assert plan[0, 0, 0].item() == pytest.approx(-0.5 * 0.4)  # the prior's mode, not the shifted previous plan


class _Slowing:
    """``x' = x + 0.1u``: calls ``first .. first + count − 1`` take ``slow`` seconds, the others ``fast`` (a busy moment)."""

    def __init__(self, slow: float, fast: float, first: int, count: int) -> None:
        self.slow, self.fast, self.first, self.count, self.calls = slow, fast, first, count, 0

    def __call__(self, x, u):
        busy = self.first <= self.calls < self.first + self.count
        self.calls += 1
        time.sleep(self.slow if busy else self.fast)
        return x + 0.1 * u


def test_one_slow_block_does_not_keep_every_later_plan_on_the_prior():
    """A block timed in a busy moment predicts no block fits; the prediction fades and blocks are scored again."""
    # T = 2: the first plan's nominal is calls 0-1, its first block calls 2-3, timed at ~100 ms
    planner = _planner(_Slowing(0.05, 0.0005, first=2, count=2), horizon=2, samples=1024, deadline_ms=40.0,
                       deadline_block=128)  # fmt: skip
    used = []
    for _ in range(40):
        planner.plan_batch(torch.zeros(1, 1))
        used.append(planner.last_info.samples_used)
    assert used[0] == 128 and used[1] == 0  # then the next plan predicts that no block fits
    assert all(u > 0 for u in used[-10:])  # the prediction faded: every later plan scores blocks again
