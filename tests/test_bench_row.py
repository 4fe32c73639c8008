"""``residual-mppi bench-row`` (issue 40): the largest K at a control rate, its search and its advice."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from residual_mppi_gym.cli import main
from residual_mppi_gym.eval import rate
from residual_mppi_gym.tasks import get_task


def _linear_ms(planner, states):
    """A plan of K samples takes K/100 ms, one step in ten 5 % longer (the p99 counts it, the median not)."""
    ms = np.full(len(states), planner.config.samples / 100.0)
    ms[::10] *= 1.05
    return ms


@pytest.fixture
def pendulum(monkeypatch):
    monkeypatch.setattr(rate, "time_plans", _linear_ms)
    return dataclasses.replace(get_task("pendulum"), config=dataclasses.replace(get_task("pendulum").config, deadline_block=1024))


def test_the_search_finds_the_largest_k_within_the_period(pendulum):
    result = rate.measure_rate(pendulum, 50.0, plans=20, progress=False)  # 20 ms: K/100 * 1.05 <= 20 -> K <= 1904
    assert [r.samples for r in result.rows] == [64, 128, 256, 512, 1024, 1536, 1792, 1920, 2048]
    assert [r.meets for r in result.rows] == [True] * 7 + [False, False]
    assert result.largest == 1792  # 2048 fails; bisected: 1536 and 1792 keep to it, 1920 (p99 20.16 ms) does not
    row = next(r for r in result.rows if r.samples == 1792)
    assert (row.median_ms, row.p99_ms) == pytest.approx((17.92, 17.92 * 1.05))
    assert result.block_ms == pytest.approx(10.24) and result.deadline_ms == pytest.approx(9.8)
    assert "MPPIConfig(samples=1792, horizon=10)" in result.advice()
    assert "MPPIConfig(deadline_ms=9.8, deadline_block=1024)" in result.advice()


def test_a_rate_nothing_meets_says_so(pendulum):
    result = rate.measure_rate(pendulum, 5000.0, plans=10, progress=False)  # 0.2 ms: not even K=64 (0.64 ms)
    assert result.largest is None and result.deadline_ms is None
    assert "no K timed keeps to the period" in result.advice() and "lower deadline_block" in result.advice()


def test_bad_rates_are_refused(pendulum):
    for hz in (0.0, -1.0, float("nan")):
        with pytest.raises(ValueError, match="hz must be a rate > 0"):
            rate.measure_rate(pendulum, hz, progress=False)


def test_the_command_prints_the_table_and_the_advice(monkeypatch, capsys):
    monkeypatch.setattr(rate, "time_plans", _linear_ms)
    assert main(["bench-row", "--task", "pendulum", "--hz", "50", "--plans", "10", "--block", "512", "--no-progress"]) == 0
    out = capsys.readouterr().out
    assert "| 1792 |" in out and "MPPIConfig(samples=1792, horizon=10)" in out
    assert "deadline_block=512" in out
    assert main(["bench-row", "--task", "nope", "--hz", "20"]) == 2
    assert "--task: expected one of" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["bench-row", "--task", "pendulum", "--hz", "0"])
