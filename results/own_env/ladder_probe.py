"""Rows one step off the σ ladder on the README's Pendulum problem, each spread-scaled at its own σ and T.

Reproduces the probe table of zero_config.md's "Session 29" (the tuning seeds 0-7, 200 steps) and the narrowed row's
own ratios ``λ/s_R`` and ``ρ = ω′·s_π/s_R``:

    python results/own_env/ladder_probe.py --model MODEL.pt

``MODEL.pt``: the page's model (``python examples/own_env.py --model MODEL.pt`` learns and saves it). Two probe
runs of four rows each took ~8 minutes on the 2-core AMD EPYC with one torch thread, beside another job.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import warnings
from pathlib import Path

import gymnasium as gym
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "examples"))

from own_env import env_reward, one_way

from residual_mppi_gym import MPPIConfig
from residual_mppi_gym.assets import load_prior
from residual_mppi_gym.dynamics import MLPDynamics
from residual_mppi_gym.tuning import TuningProblem, compare_configs, parse_config_line
from residual_mppi_gym.tuning.objective import make_problem
from residual_mppi_gym.tuning.spreads import measure_spreads, spread_scaled

NARROWED = "MPPIConfig(horizon=10, samples=256, noise_std=0.668, temperature=0.344, prior_weight=0.388)"
#: The recipe's ρ when this probe ran (session 29; ``tuning.spreads.SCALED_RHO`` is 1 since session 31).
RECIPE_RHO = 0.25
#: (σ, T, K, ρ) of each probed row; λ = 0.3·s_R and ω′ = ρ·s_R/s_π from the spreads at its own σ, T, K.
ROWS = (
    (0.3, 5, 1000, RECIPE_RHO),
    (0.3, 10, 500, RECIPE_RHO),
    (0.3, 15, 333, RECIPE_RHO),
    (0.52, 5, 1000, RECIPE_RHO),
    (0.52, 10, 500, RECIPE_RHO),
    (0.3, 5, 1000, 1.0),
    (0.9, 5, 1000, 1.0),
    (0.9, 5, 1000, 4.0),
    (0.52, 10, 500, 1.0),
)


def readme_problem(model: Path) -> TuningProblem:
    """The README's Pendulum problem (200-step episodes) with the page's learned model read from ``model``."""

    def make_env() -> gym.Env:
        return gym.make("Pendulum-v1", max_episode_steps=200)

    return TuningProblem(make_env, load_prior("pendulum_sac"), one_way, MLPDynamics.load(model, env=make_env()),
                         basic_reward=env_reward)  # fmt: skip


def main() -> None:
    """Print the narrowed row's ratios, then the probed rows' table on the tuning seeds."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", type=Path, required=True, help="the page's learned model file")
    parser.add_argument("--seeds", type=int, default=8, help="tuning seeds 0..N-1")
    args = parser.parse_args()
    torch.set_num_threads(1)
    problem = readme_problem(args.model)
    narrowed = parse_config_line(NARROWED)
    for seed in (0, 1, 2):
        spreads = measure_spreads(make_problem(problem, base_config=narrowed, episode_steps=200)[0], seed)
        ratio, rho = narrowed.temperature / spreads.addon, narrowed.prior_weight * spreads.log_prob / spreads.addon
        print(f"narrowed row, seed {seed}: s_R {spreads.addon:.3g}, s_π {spreads.log_prob:.3g}, λ/s_R {ratio:.3g}, ρ {rho:.3g}")
    rows = {"narrowed": narrowed}
    for sigma, horizon, samples, rho in ROWS:
        base = MPPIConfig(noise_std=sigma, horizon=horizon, samples=samples)
        spreads = measure_spreads(make_problem(problem, base_config=base, episode_steps=200)[0], 0)
        row = spread_scaled(base, spreads)
        assert row is not None
        recipe = float(f"{RECIPE_RHO * spreads.addon / spreads.log_prob:.3g}")  # ω′ at the recipe's ρ, then × ρ / it
        row = dataclasses.replace(row, prior_weight=float(f"{recipe * rho / RECIPE_RHO:.3g}"))
        rows[f"σ {sigma}, T {horizon}, K {samples}, ρ {rho:g}"] = row
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        check = compare_configs(problem, rows, seeds=list(range(args.seeds)), episode_steps=200)
    print(check.table())


if __name__ == "__main__":
    main()
