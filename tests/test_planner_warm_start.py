"""Warm start and iterations: other proposals, the same target (Algorithm 1's distribution)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from analytic import LinearGaussianTask

from residual_mppi_gym import MPPIConfig, ResidualMPPI

X0 = np.array([-0.5, 0.3])
HYPER = dict(prior_weight=1.0, temperature=0.5, noise_std=0.5, discount=0.9)
T = 4


def _planner(task, samples, seed, **kw):
    cfg = MPPIConfig(horizon=T, samples=samples, seed=seed, dtype="float64", control_cost="quadratic", **HYPER, **kw)
    return ResidualMPPI(task.prior(), task.dynamics, task.addon_reward, task.action_space, cfg)


def test_one_iteration_without_warm_start_is_algorithm_1():
    task = LinearGaussianTask()
    plain = _planner(task, 500, 1).plan_sequence(X0)
    np.testing.assert_array_equal(_planner(task, 500, 1, iterations=1).plan_sequence(X0), plain)
    warm = _planner(task, 500, 1, warm_start=True)
    np.testing.assert_array_equal(warm.plan_sequence(X0), plain)  # nothing to start from yet
    warm.plan_sequence(X0)
    warm.reset(1)  # a new episode forgets the plan
    np.testing.assert_array_equal(warm.plan_sequence(X0), plain)


def _warm_error(task, target, samples, seeds, corrected=True, **kw):
    errors = []
    for seed in seeds:
        planner = _planner(task, samples, seed, warm_start=True, **kw)
        planner.plan_sequence(X0 + 0.3)  # a previous plan from elsewhere: the proposal's mean is off the target
        if not corrected:  # the ablation: sample around it but weight as if it were the nominal
            planner._cost_offset = lambda mean, nominal: nominal
        errors.append(np.abs(planner.plan_sequence(X0) - target).max())
    return float(np.mean(errors))


def test_a_warm_start_still_estimates_the_closed_form_mean():
    task = LinearGaussianTask()
    target = task.optimal_mean(X0, T, **HYPER)
    corrected = _warm_error(task, target, 100_000, range(4))
    uncorrected = _warm_error(task, target, 100_000, range(4), corrected=False)
    assert corrected < 5e-3  # Algorithm 1 alone at this K: ~2e-3
    assert uncorrected > 4 * corrected  # without the importance correction the proposal's mean leaks into the plan


def test_iterations_estimate_the_closed_form_mean():
    task = LinearGaussianTask()
    target = task.optimal_mean(X0, T, **HYPER)
    errors = [np.abs(_planner(task, 100_000, s, iterations=4).plan_sequence(X0) - target).max() for s in range(4)]
    assert float(np.mean(errors)) < 8e-3  # each iteration's 25,000 samples, weighted toward the same target


def _closed_loop(samples, seed, control_cost, **kw):
    task = LinearGaussianTask()
    cfg = MPPIConfig(horizon=8, samples=samples, seed=seed, dtype="float64", control_cost=control_cost, **HYPER, **kw)
    planner = ResidualMPPI(task.prior(), task.dynamics, task.addon_reward, task.action_space, cfg)
    x, total = X0.copy(), 0.0
    for _ in range(40):
        u = planner.plan(x)
        x1 = task.A @ x + task.B @ u
        xt, ut, x1t = (torch.as_tensor(v[None]) for v in (x, u, x1))
        total += float(task.addon_reward(xt, ut, x1t)[0] + HYPER["prior_weight"] * task.log_prior(xt, ut)[0])
        x = x1
    return total


@pytest.mark.parametrize("control_cost", ["quadratic", "none"])
def test_a_warm_start_is_never_worse_on_a_convex_toy(control_cost, one_thread):
    """Closed loop, 20 paired seeds, K = 16: the residual objective's return with and without a warm start."""
    plain = np.array([_closed_loop(16, s, control_cost) for s in range(20)])
    warm = np.array([_closed_loop(16, s, control_cost, warm_start=True) for s in range(20)])
    diff = warm - plain
    se = diff.std(ddof=1) / np.sqrt(len(diff))
    assert diff.mean() > -2 * se, (diff.mean(), se)


def test_iterations_must_fit_the_samples():
    with pytest.raises(ValueError, match="iterations"):
        MPPIConfig(samples=4, iterations=5)
    with pytest.raises(ValueError, match="warm_start"):
        MPPIConfig(warm_start="yes")
