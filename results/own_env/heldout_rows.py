"""Three rows of the README's Pendulum problem on the held-out seeds, paired: where the zero-config row loses.

Reproduces zero_config.md's "Session 30" comparison (seeds 100-109, 200 steps): the σ ladder's row of session 29
(T = 5), the same at T = 10, K = 500, and the hand-narrowed row:

    python results/own_env/heldout_rows.py --model MODEL.pt

``MODEL.pt``: the page's model (``python examples/own_env.py --model MODEL.pt`` learns and saves it). It took ~5
minutes on the 2-core AMD EPYC with one torch thread.
"""

from __future__ import annotations

import argparse
import warnings
from pathlib import Path

import torch
from ladder_probe import NARROWED, readme_problem

from residual_mppi_gym.tuning import compare_configs, parse_config_line

ROWS = {
    "T5": "MPPIConfig(horizon=5, samples=1000, noise_std=0.3, temperature=0.719, prior_weight=0.241)",
    "T10": "MPPIConfig(horizon=10, samples=500, noise_std=0.3, temperature=0.719, prior_weight=0.241)",
    "narrowed": NARROWED,
}


def main() -> None:
    """Print the rows' table on the held-out seeds, with the paired differences."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", type=Path, required=True, help="the page's learned model file")
    args = parser.parse_args()
    torch.set_num_threads(1)
    problem = readme_problem(args.model)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        check = compare_configs(problem, {k: parse_config_line(v) for k, v in ROWS.items()}, seeds=list(range(100, 110)),
                                episode_steps=200, progress=False)  # fmt: skip
    print(check.table())


if __name__ == "__main__":
    main()
