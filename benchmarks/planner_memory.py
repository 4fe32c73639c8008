"""Memory over many planning steps: the process's resident set size while the planner drives HalfCheetah.

The shipped HalfCheetah prior and model plan ``--steps`` steps of ``HalfCheetah-v5`` (reset at
each episode's end) with ``MPPIConfig(precision=...)`` at ``(K, T)``; the RSS is read from
``/proc/self/status`` every ``--every`` steps. The figure of merit is the drift after a
warm-up: ``max |RSS − RSS(warm-up)| / RSS(warm-up)`` (flat: within ±5%).

Usage::

    python benchmarks/planner_memory.py [--precision bf16] [--steps 10000] [--samples 10000] [--horizon 2] [--threads 1]
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _shared import machine_line, shipped_halfcheetah

from residual_mppi_gym import ResidualMPPI


def rss_mib() -> float:
    """Resident set size of this process [MiB] (Linux)."""
    with open("/proc/self/status", encoding="utf-8") as fh:
        for line in fh:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    raise RuntimeError("no VmRSS in /proc/self/status")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--precision", default="bf16")
    parser.add_argument("--steps", type=int, default=10_000)
    parser.add_argument("--samples", type=int, default=10_000)
    parser.add_argument("--horizon", type=int, default=2)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--every", type=int, default=500)
    parser.add_argument("--warmup", type=int, default=100)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    prior, model, task = shipped_halfcheetah()
    env = task.make_env()
    cfg = dataclasses.replace(task.config, samples=args.samples, horizon=args.horizon, precision=args.precision)
    planner = ResidualMPPI(prior, model, task.addon_reward, env.action_space, cfg, basic_reward=task.basic_reward)
    print(machine_line("cpu", f", {args.threads} thread(s), precision {args.precision}, K={args.samples}, T={args.horizon}"))
    obs, _ = env.reset(seed=0)
    samples: list[tuple[int, float, float]] = []
    base = None
    started = time.perf_counter()
    for step in range(1, args.steps + 1):
        action = planner.plan(obs)
        obs, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            obs, _ = env.reset()
        if step == args.warmup:
            base = rss_mib()
        if step % args.every == 0 or step == args.warmup:
            samples.append((step, rss_mib(), time.perf_counter() - started))
            print(f"  step {step}: RSS {samples[-1][1]:.1f} MiB, {samples[-1][2]:.0f} s", file=sys.stderr, flush=True)
    env.close()
    after = [rss for step, rss, _ in samples if step >= args.warmup]
    drift = max(abs(r - base) for r in after) / base
    print("| step | RSS MiB |\n|---|---|")
    for step, rss, _ in samples:
        print(f"| {step} | {rss:.1f} |")
    print(
        f"RSS at step {args.warmup}: {base:.1f} MiB; min {min(after):.1f}, max {max(after):.1f}; "
        f"largest drift {100 * drift:.2f}% ({'flat' if drift <= 0.05 else 'NOT flat'} at ±5%); "
        f"{(time.perf_counter() - started) / args.steps * 1e3:.1f} ms per step"
    )


if __name__ == "__main__":
    main()
