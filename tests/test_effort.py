"""Control effort beside the add-on (issue 41): info["effort"], the episode's sum, the tables, the warning."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
import torch

from residual_mppi_gym import MPPIConfig, ResidualMPPIWrapper
from residual_mppi_gym.errors import ResidualMPPIWarning
from residual_mppi_gym.eval.episodes import run_episode
from residual_mppi_gym.priors import TorchPrior
from residual_mppi_gym.tuning import TuningProblem, compare_configs


class Line(gym.Env):
    """``x' = x + 0.1 u``, ``u`` in [-2, 2], for 12 steps."""

    observation_space = gym.spaces.Box(-10.0, 10.0, (1,), dtype=np.float32)
    action_space = gym.spaces.Box(-2.0, 2.0, (1,), dtype=np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.x, self.t = np.zeros(1, np.float32), 0
        return self.x.copy(), {}

    def step(self, action):
        self.x = (self.x + 0.1 * np.clip(action, -2, 2)).astype(np.float32)
        self.t += 1
        return self.x.copy(), float(-(self.x[0] ** 2)), False, self.t >= 12, {}


def model(x, u):
    return x + 0.1 * u


def far_goal(x, u, x1):
    """Be at x = 5 (the prior, which holds still, never goes there)."""
    return -((x1[:, 0] - 5.0) ** 2)


def still_prior(mean: float = 0.0) -> TorchPrior:
    return TorchPrior(lambda x: torch.distributions.Normal(torch.full_like(x, mean), 0.5), action_space=Line.action_space)


def test_an_episode_sums_the_executed_actions_squares():
    result = run_episode(Line(), lambda obs: np.array([0.5], np.float32), far_goal, seed=0)
    assert result.effort == pytest.approx(12 * 0.25)


def test_the_wrapper_reports_each_steps_effort_and_warns_when_the_plan_spends_far_more_than_the_prior():
    config = MPPIConfig(horizon=4, samples=64, noise_std=1.0, temperature=0.1, prior_weight=1e-3, seed=0)
    env = ResidualMPPIWrapper(Line(), still_prior(), far_goal, model, config=config, warn_after=5)
    env.reset(seed=0)
    with pytest.warns(ResidualMPPIWarning, match="the prior's own control effort"):
        steps = [env.step(None)[4] for _ in range(6)]
    for info in steps:
        assert info["effort"] == pytest.approx(float(np.square(info["executed_action"]).sum()))
        assert info["prior_effort"] == pytest.approx(float(np.square(info["prior_action"]).sum()))
    assert sum(i["effort"] for i in steps) > 10 * sum(i["prior_effort"] for i in steps)


def test_no_effort_warning_when_the_plan_stays_near_the_prior():
    config = MPPIConfig(horizon=4, samples=64, noise_std=0.01, temperature=0.1, prior_weight=1e-3, seed=0)
    env = ResidualMPPIWrapper(Line(), still_prior(mean=1.0), far_goal, model, config=config, warn_after=5)
    env.reset(seed=0)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        for _ in range(12):
            env.step(None)
    assert not [w for w in caught if "control effort" in str(w.message)]


def test_compare_configs_tables_show_effort_beside_the_add_on():
    problem = TuningProblem(Line, still_prior(mean=0.0), addon_reward=far_goal, dynamics=model)
    config = MPPIConfig(horizon=4, samples=32, noise_std=1.0, temperature=0.1, prior_weight=1e-3, seed=0)
    comparison = compare_configs(problem, {"eager": config}, seeds=(0, 1), episode_steps=12, progress=False)
    prior, eager = comparison.values("prior", "effort"), comparison.values("eager", "effort")
    assert all(0.0 <= e < 1e-6 for e in prior)  # the prior's mode is 0
    assert all(e > 1.0 for e in eager)
    table = comparison.table()
    assert "effort Σu²" in table.splitlines()[0]
