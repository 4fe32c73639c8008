"""Zero-config tuning on examples/plan_rounds.py's InvertedPendulum problem (hold the cart at x = 0.5; it terminates).

Reproduces zero_config.md's "Session 31" InvertedPendulum section: ``tune_config(search_space="auto")`` from
``MPPIConfig()`` on seeds 0-7 within 600 s, then seeds 100-109 (300 steps) against the prior and the planner row of
results/plan_rounds/inverted-pendulum (its prior and round-2 model). ``python results/own_env/ip_zero.py`` took
842 s on the 2-core AMD EPYC with one torch thread, beside another job.
"""

from __future__ import annotations

import sys
import time
import warnings
from pathlib import Path

import gymnasium as gym
import torch
from stable_baselines3 import SAC

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "examples"))

from plan_rounds import alive, hold_cart, pole_falls

from residual_mppi_gym.dynamics import MLPDynamics
from residual_mppi_gym.tuning import TuningProblem, compare_configs, parse_config_line, tune_config

CASE = Path(__file__).resolve().parents[1] / "plan_rounds" / "inverted-pendulum"
PLAN_ROUNDS_ROW = "MPPIConfig(horizon=10, samples=256, noise_std=0.3, temperature=0.1, prior_weight=0.001, termination='mask')"


def make_env() -> gym.Env:
    """InvertedPendulum-v5, 300 steps."""
    return gym.make("InvertedPendulum-v5", max_episode_steps=300)


def main() -> None:
    """Tune from no first guess, then compare held out."""
    torch.set_num_threads(1)
    prior = SAC.load(CASE / "prior.zip", device="cpu")
    model = MLPDynamics.load(CASE / "rounds-2" / "model.pt", env=make_env())
    problem = TuningProblem(make_env, prior, hold_cart, model, basic_reward=alive, terminated=pole_falls)
    started = time.time()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        result = tune_config(problem, search_space="auto", trials=16, episode_steps=200, seeds=list(range(8)),
                             time_limit_s=600, progress=False)  # fmt: skip
    print(f"zero-config tuning {time.time() - started:.0f} s", result.stopped or "")
    for w in caught:
        if "tune_config" in str(w.message):
            print("WARNING:", str(w.message)[:300])
    print(result.table())
    print(result.config_line(), flush=True)
    rows = {"zero-config": result.config, "plan_rounds row": parse_config_line(PLAN_ROUNDS_ROW)}
    check = compare_configs(problem, rows, seeds=list(range(100, 110)), episode_steps=300, progress=False)
    print("held out, seeds 100-109, 300 steps:")
    print(check.table())
    print(f"[{time.time() - started:.0f} s in all]")


if __name__ == "__main__":
    main()
