"""The spread-scaled row at σ from 0.1 to 2 and ρ of 0.25, 1 and 4 on the README's Pendulum problem (session 31).

Reproduces the probe tables of zero_config.md's "Session 31": on the tuning seeds 0-7 (the default) and, with
``--seeds 100-109 --rows heldout``, the held-out check of the ρ = 1 rows against the hand-narrowed row:

    python results/own_env/rho_probe.py --model MODEL.pt
    python results/own_env/rho_probe.py --model MODEL.pt --rows low
    python results/own_env/rho_probe.py --model MODEL.pt --rows heldout --seeds 100-109
    python results/own_env/rho_probe.py --model MODEL.pt --rows chosen --seeds 100-109

Each row is ``MPPIConfig(noise_std=σ)`` with ``λ = 0.3·s_R`` and ``ω′ = ρ·s_R/s_π`` from the spreads measured at
its own σ on seed 0 (``tuning.spreads.measure_spreads``), as the σ ladder sets a rung. ``MODEL.pt``: the page's
model (``python examples/own_env.py --model MODEL.pt`` learns and saves it). On the 2-core AMD EPYC with one torch
thread beside another job: the default rows 614 s, ``low`` 167 s, ``heldout`` 347 s, ``chosen`` 351 s.
"""

from __future__ import annotations

import argparse
import warnings
from pathlib import Path

import torch
from ladder_probe import NARROWED, readme_problem  # this folder: a script's own is on sys.path

from residual_mppi_gym import MPPIConfig
from residual_mppi_gym.tuning import compare_configs, parse_config_line
from residual_mppi_gym.tuning.objective import make_problem, parse_seeds
from residual_mppi_gym.tuning.spreads import SCALED_LAMBDA_RATIO, measure_spreads

#: (σ, the ρ values at it) of each set of rows; ``narrowed``: whether the hand-narrowed row is compared too.
ROWS = {
    "grid": (((0.668, (0.25, 1.0, 4.0)), (0.9, (1.0, 4.0)), (2.0, (1.0, 4.0))), True),
    "low": (((0.1, (1.0,)), (0.3, (1.0,))), False),
    "heldout": (((0.668, (1.0,)), (0.9, (1.0,)), (2.0, (1.0,))), True),
    "chosen": ((), True),
}
#: ``--rows chosen``: the rows the zero-config search chose in session 31 from the two draws of tuning seeds.
CHOSEN = {
    "zero-config, seeds 0-7": "MPPIConfig(horizon=5, samples=1000, noise_std=2.0, temperature=1.92, prior_weight=0.642)",
    "zero-config, seeds 8-15": "MPPIConfig(horizon=5, samples=1000, noise_std=0.9, temperature=0.946, prior_weight=0.116)",
}


def main() -> None:
    """Print each row's configuration, then the rows' table on the seeds."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", type=Path, required=True, help="the page's learned model file")
    parser.add_argument("--rows", choices=sorted(ROWS), default="grid", help="which rows (default: grid)")
    parser.add_argument("--seeds", type=parse_seeds, default=tuple(range(8)), help="e.g. 0-7 (default) or 100-109")
    args = parser.parse_args()
    torch.set_num_threads(1)
    problem = readme_problem(args.model)
    sets, with_narrowed = ROWS[args.rows]
    rows = {"narrowed": parse_config_line(NARROWED)} if with_narrowed else {}
    if args.rows == "chosen":
        rows.update({name: parse_config_line(line) for name, line in CHOSEN.items()})
    for sigma, rhos in sets:
        spreads = measure_spreads(make_problem(problem, base_config=MPPIConfig(noise_std=sigma), episode_steps=200)[0], 0)
        print(f"σ {sigma}: s_R {spreads.addon:.4g}, s_π {spreads.log_prob:.4g} (seed 0)")
        for rho in rhos:
            lam = float(f"{SCALED_LAMBDA_RATIO * spreads.addon:.3g}")
            omega = float(f"{rho * spreads.addon / spreads.log_prob:.3g}")
            rows[f"σ {sigma} ρ {rho}"] = MPPIConfig(noise_std=sigma, temperature=lam, prior_weight=omega)
            print(f"  ρ {rho}: λ {lam}, ω′ {omega}")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        check = compare_configs(problem, rows, seeds=list(args.seeds), episode_steps=200)
    print(check.table())


if __name__ == "__main__":
    main()
