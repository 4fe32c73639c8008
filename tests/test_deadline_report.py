"""The harness's deadline accounting (issue 40 item 2): each episode's missed plans and samples used, per method."""

from __future__ import annotations

import time

import gymnasium as gym
import numpy as np
import pytest
import torch

from residual_mppi_gym import MPPIConfig, ResidualMPPIWrapper
from residual_mppi_gym.eval.episodes import run_episode
from residual_mppi_gym.eval.report import results_markdown, summarize
from residual_mppi_gym.eval.tables import deadline_rows, deadline_table
from residual_mppi_gym.priors import TorchPrior


class Line(gym.Env):
    """``x' = x + 0.1 u`` for 6 steps."""

    observation_space = gym.spaces.Box(-10.0, 10.0, (1,), dtype=np.float32)
    action_space = gym.spaces.Box(-1.0, 1.0, (1,), dtype=np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.x, self.t = np.zeros(1, np.float32), 0
        return self.x.copy(), {}

    def step(self, action):
        self.x = (self.x + 0.1 * np.clip(action, -1, 1)).astype(np.float32)
        self.t += 1
        return self.x.copy(), 0.0, False, self.t >= 6, {}


def _slow(x, u):
    time.sleep(0.004)  # 4 ms a model call: a block of T=2 steps takes 8 ms
    return x + 0.1 * u


def addon(x, u, x1):
    return -((x1 - 1.0) ** 2).sum(-1)


PRIOR = TorchPrior(lambda x: torch.distributions.Normal(-0.5 * x, 0.3), action_space=Line.action_space)


def _episode(deadline_ms):
    config = MPPIConfig(horizon=2, samples=512, deadline_block=128, deadline_ms=deadline_ms, noise_std=0.3,
                        temperature=0.1, prior_weight=0.1, seed=0)  # fmt: skip
    env = ResidualMPPIWrapper(Line(), PRIOR, addon, _slow, config=config, warn_after=None)
    return run_episode(env, None, addon, seed=0)


def test_an_episode_counts_its_missed_plans_and_the_samples_they_scored():
    plenty = _episode(60_000.0)
    assert (plenty.deadline_misses, plenty.samples_used_median, plenty.samples_used_min) == (0, 512.0, 512)
    assert plenty.deadline_miss_rate == 0.0
    tight = _episode(1.0)  # under one block (8 ms): no plan can finish in time
    assert tight.deadline_misses == tight.steps == 6 and tight.deadline_miss_rate == 1.0
    assert tight.samples_used_min <= 128 and tight.samples_used_median <= 128
    free = run_episode(ResidualMPPIWrapper(Line(), PRIOR, addon, _slow, config=MPPIConfig(horizon=2, samples=64),
                                           warn_after=None), None, addon, seed=0)  # fmt: skip
    assert (free.deadline_misses, free.samples_used_median, free.samples_used_min, free.deadline_miss_rate) == (None,) * 4


def _record(seed, steps, misses, median, fewest):
    result = {"seed": seed, "steps": steps, "basic": 0.0, "addon": 0.0, "total": 0.0, "metric": float("nan")}
    result.update(planning_ms=1.0, deadline_misses=misses, samples_used_median=median, samples_used_min=fewest)
    return {"seed": seed, "method": "residual", "result": result}


def test_the_run_report_has_a_deadline_section_with_known_figures():
    episodes = {
        "prior": [{"seed": s, "method": "prior", "result": {**_record(s, 100, None, None, None)["result"]}} for s in (0, 1)],
        "residual": [_record(0, 100, 4, 1000.0, 256), _record(1, 300, 2, 800.0, 0)],
    }
    rows = deadline_rows(episodes)
    assert list(rows) == ["residual"]  # the prior planned under no deadline
    row = rows["residual"]
    assert (row["episodes"], row["steps"], row["misses"]) == (2, 400, 6)
    assert row["miss_rate"] == pytest.approx(6 / 400) and row["episode_miss_rate_max"] == pytest.approx(0.04)
    assert (row["samples_used_median"], row["samples_used_min"]) == (900.0, 0)
    table = deadline_table(summarize(episodes), rows)
    assert "| 2 | 400 | 6 | 1.50 % | 4.00 % | 900 | 0 |" in table
    text = results_markdown(summarize(episodes), {"task": "pendulum", "env_id": "Pendulum-v1"}, deadline=rows)
    assert "## Deadline" in text and table in text
    assert "## Deadline" not in results_markdown(summarize(episodes), {"task": "pendulum", "env_id": "Pendulum-v1"})
