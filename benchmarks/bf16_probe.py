"""Does bf16 pay on this CPU? A (10000×256)·(256×256) matmul and one HalfCheetah plan, fp32 vs bf16, in one run.

python benchmarks/bf16_probe.py [--samples 1000] [--rounds 5]

Prints the medians and the bf16/fp32 ratios, 1 torch thread. On a CPU with AMX-BF16 or AVX512-BF16 the matmul
ratio is ~0.1 (docs/benchmarks.md); on one without, torch emulates bfloat16 and ``precision="bf16"`` is slower
than ``"fp32"`` (the planner warns).
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
import warnings
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _shared import machine_line

from residual_mppi_gym import MPPIConfig, ResidualMPPI
from residual_mppi_gym.priors import SB3Prior
from residual_mppi_gym.tasks import get_task


def median_ms(fn, rounds: int) -> float:
    fn()  # warm-up
    times = []
    for _ in range(rounds):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return 1e3 * statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--samples", type=int, default=1000)
    parser.add_argument("--rounds", type=int, default=5)
    args = parser.parse_args()
    torch.set_num_threads(1)
    print(machine_line("cpu"))
    a, w = torch.randn(10_000, 256), torch.randn(256, 256)
    matmul = {
        p: median_ms(lambda d=d: a.to(d) @ w.to(d), args.rounds) for p, d in (("fp32", torch.float32), ("bf16", torch.bfloat16))
    }
    task = get_task("halfcheetah")
    prior, model = SB3Prior(task.load_prior()), task.dynamics()
    env = task.make_env()
    obs, _ = env.reset(seed=0)
    plan = {}
    for p in ("fp32", "bf16"):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # the planner's "no bf16 units here" warning
            config = MPPIConfig(**{**vars(task.config), "samples": args.samples, "precision": p})
            planner = ResidualMPPI(prior, model, task.addon_reward, env.action_space, config)
        plan[p] = median_ms(lambda planner=planner: planner.plan(obs), args.rounds)
    print("| what | fp32 ms | bf16 ms | bf16 / fp32 |\n|---|---|---|---|")
    print(
        f"| (10000×256)·(256×256) matmul | {matmul['fp32']:.1f} | {matmul['bf16']:.1f} | {matmul['bf16'] / matmul['fp32']:.2f} |"
    )
    print(f"| HalfCheetah plan, K={args.samples}, T={task.config.horizon} | {plan['fp32']:.1f} | {plan['bf16']:.1f} | "
          f"{plan['bf16'] / plan['fp32']:.2f} |")  # fmt: skip


if __name__ == "__main__":
    main()
