"""Step latency under ``MPPIConfig.deadline_ms``: median, p99 and max, and the samples each plan used.

The shipped HalfCheetah prior and model at the paper's ``(K, T) = (10000, 2)``, one torch thread, planning
from the states of one prior episode (so the plans see real states). For each deadline (and without one)
``--plans`` plans are timed; with ``--compete`` a busy process spins on another core the whole time (a
machine doing something else as well). The table says whether p99 stays within the deadline plus one
block (``deadline_block`` samples' time, measured here without a deadline), the bound the planner aims for.

Usage::

    python benchmarks/deadline_latency.py [--deadlines 25,50,100] [--plans 60] [--block 1024] [--compete]
"""

from __future__ import annotations

import argparse
import dataclasses
import multiprocessing as mp
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _shared import machine_line, shipped_halfcheetah

from residual_mppi_gym import ResidualMPPI


def _spin(stop: mp.Event) -> None:  # type: ignore[valid-type]
    x = 0.0
    while not stop.is_set():
        for i in range(10_000):
            x += i * 1e-9


def _states(task, prior_model, count: int) -> np.ndarray:
    env = task.make_env()
    obs, _ = env.reset(seed=0)
    states = []
    for _ in range(count):
        states.append(obs)
        action, _ = prior_model.predict(obs, deterministic=True)
        obs, *_ = env.step(action)
    env.close()
    return np.asarray(states, dtype=np.float32)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--deadlines", default="25,50,100", help="comma-separated deadlines in ms")
    parser.add_argument("--plans", type=int, default=60)
    parser.add_argument("--block", type=int, default=1024)
    parser.add_argument("--compete", action="store_true", help="a busy process on another core while timing")
    args = parser.parse_args()
    torch.set_num_threads(1)
    prior, model, task = shipped_halfcheetah()
    config = dataclasses.replace(task.config, deadline_block=args.block)
    states = _states(task, prior.model, args.plans)
    stop = mp.Event()
    spinner = mp.Process(target=_spin, args=(stop,), daemon=True) if args.compete else None
    if spinner is not None:
        spinner.start()
    print(machine_line("cpu", f", 1 thread, {args.plans} plans per row" + (", a busy process beside" if args.compete else "")))
    rows = []
    try:
        for deadline in [None, *(float(d) for d in args.deadlines.split(","))]:
            cfg = dataclasses.replace(config, deadline_ms=deadline)
            planner = ResidualMPPI(prior, model, task.addon_reward, task.make_env().action_space, cfg)
            planner.plan(states[0])  # warm-up
            latencies, used, met = [], [], []
            for obs in states:
                started = time.perf_counter()
                planner.plan(obs)
                latencies.append((time.perf_counter() - started) * 1e3)
                used.append(planner.last_info.samples_used)
                met.append(planner.last_info.deadline_met)
            rows.append((deadline, np.asarray(latencies), np.asarray(used), met))
    finally:
        if spinner is not None:
            stop.set()
            spinner.join(timeout=5)
    unlimited = rows[0][1]
    block_ms = float(np.median(unlimited)) * args.block / config.samples
    print(f"\none block of {args.block} samples ≈ {block_ms:.1f} ms (median unlimited plan × {args.block}/{config.samples})\n")
    print("| deadline ms | median ms | p99 ms | max ms | p99 ≤ deadline + block | misses | samples used (median, min) |")
    print("|---|---|---|---|---|---|---|")
    for deadline, lat, used, met in rows:
        p99 = float(np.percentile(lat, 99))
        within = "—" if deadline is None else ("yes" if p99 <= deadline + block_ms else "no")
        misses = "—" if deadline is None else f"{sum(1 for m in met if m is False)} of {len(met)}"
        label = "none" if deadline is None else f"{deadline:g}"
        print(
            f"| {label} | {np.median(lat):.1f} | {p99:.1f} | {lat.max():.1f} | {within} | {misses} | "
            f"{int(np.median(used))}, {int(used.min())} |"
        )


if __name__ == "__main__":
    main()
