"""One Residual-MPPI iteration is a self-normalised importance-sampling estimate of E_{q*}[U]."""

import numpy as np
import pytest
from analytic import LinearGaussianTask

from residual_mppi_gym import MPPIConfig, ResidualMPPI

X0 = np.array([-0.5, 0.3])
HYPER = dict(prior_weight=1.0, temperature=0.5, noise_std=0.5, discount=0.9)
T = 4


def planned(task, samples, seed, objective="residual", control_cost="quadratic", **kw):
    cfg = MPPIConfig(
        horizon=T, samples=samples, seed=seed, dtype="float64", objective=objective, control_cost=control_cost, **HYPER
    )
    planner = ResidualMPPI(task.prior(), task.dynamics, task.addon_reward, task.action_space, cfg, **kw)
    return planner.plan_sequence(X0)


def mean_error(task, samples, target, seeds=range(6), **kw):
    return float(np.mean([np.abs(planned(task, samples, s, **kw) - target).max() for s in seeds]))


def test_residual_converges_to_closed_form_mean():
    task = LinearGaussianTask()
    target = task.optimal_mean(X0, T, **HYPER)
    gap = np.abs(target - task.nominal(X0, T)).max()
    assert gap > 0.05  # the customization moves the plan well away from the prior's nominal
    errors = [mean_error(task, k, target) for k in (100, 1_000, 10_000, 100_000)]
    assert errors[0] > errors[1] > errors[2] > errors[3]
    assert errors[-1] < 0.05 * gap
    # roughly the Monte-Carlo rate 1/sqrt(K): 1000x more samples, >10x smaller error
    assert errors[0] / errors[-1] > 10


def test_greedy_converges_to_closed_form_without_log_prior():
    task = LinearGaussianTask()
    target = task.optimal_mean(X0, T, **{**HYPER, "prior_weight": 0.0})
    assert mean_error(task, 100_000, target, objective="greedy") < 3e-3


def test_guided_with_log_prior_as_basic_reward_equals_residual():
    task = LinearGaussianTask()
    residual = planned(task, 2000, 3)
    guided = planned(task, 2000, 3, objective="guided", basic_reward=lambda x, u, x1: task.log_prior(x, u))
    np.testing.assert_allclose(guided, residual, rtol=1e-12, atol=1e-12)


def test_full_from_zero_nominal_converges_to_same_target():
    task = LinearGaussianTask()
    target = task.optimal_mean(X0, T, **HYPER)
    err = mean_error(task, 200_000, target, seeds=range(3), objective="full", basic_reward=lambda x, u, x1: task.log_prior(x, u))
    assert err < 5e-3


def test_valued_adds_terminal_value():
    task = LinearGaussianTask()
    prior = task.prior(value=task.terminal_value)
    target = task.optimal_mean(X0, T, **HYPER, terminal_weight=1.0)
    no_terminal = task.optimal_mean(X0, T, **HYPER)
    assert np.abs(target - no_terminal).max() > 0.01
    errs = []
    for seed in range(4):
        cfg = MPPIConfig(
            horizon=T, samples=100_000, seed=seed, dtype="float64", objective="valued", control_cost="quadratic", **HYPER
        )  # Algorithm 1's estimator of q* (the package default is control_cost="none")
        planner = ResidualMPPI(
            prior, task.dynamics, task.addon_reward, task.action_space, cfg, basic_reward=lambda x, u, x1: task.log_prior(x, u)
        )
        errs.append(np.abs(planner.plan_sequence(X0) - target).max())
    assert np.mean(errs) < 3e-3


@pytest.mark.parametrize("control_cost", ["abs", "none"])
def test_other_control_costs_are_biased_estimators(control_cost):
    # The released code's |ε| cost and no cost do not target q*; the quadratic one does.
    task = LinearGaussianTask()
    target = task.optimal_mean(X0, T, **HYPER)
    exact = mean_error(task, 100_000, target, seeds=range(3))
    other = mean_error(task, 100_000, target, seeds=range(3), control_cost=control_cost)
    assert other > 5 * exact
