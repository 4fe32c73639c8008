"""``residual-mppi``: the command line.

``residual-mppi demo`` customizes the shipped Pendulum prior with Residual-MPPI and prints
prior vs customized side by side. ``residual-mppi train-prior`` trains a prior (see
:mod:`residual_mppi_gym.priors.training`).
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from collections.abc import Sequence

import numpy as np


def _summary(rows: list, name: str, metric_name: str) -> str:
    def cell(values: list[float], fmt: str = "{:.1f}") -> str:
        return f"{fmt.format(np.mean(values))} ± {fmt.format(np.std(values))}"

    cells = [
        f"{name:<16}",
        f"{cell([r.total for r in rows]):>16}",
        f"{cell([r.basic for r in rows]):>16}",
        f"{cell([r.addon for r in rows]):>16}",
        f"{cell([r.metric for r in rows], '{:.3f}'):>{max(14, len(metric_name))}}",
        f"{np.mean([r.planning_ms for r in rows]):>8.1f}",
    ]
    return "| " + " | ".join(cells) + " |"


def demo(argv: Sequence[str] | None = None) -> int:
    """Prior vs Residual-MPPI on the Pendulum task; prints a Markdown table."""
    import gymnasium as gym
    import torch
    from tqdm import tqdm

    from residual_mppi_gym import ResidualMPPIWrapper
    from residual_mppi_gym.eval.episodes import run_episode
    from residual_mppi_gym.tasks import get_task

    parser = argparse.ArgumentParser(prog="residual-mppi demo", description=demo.__doc__)
    parser.add_argument("--task", default="pendulum")
    parser.add_argument("--episodes", type=int, default=5)
    parser.add_argument("--samples", type=int, default=None, help="override K")
    parser.add_argument("--horizon", type=int, default=None, help="override T")
    parser.add_argument("--threads", type=int, default=1, help="torch threads")
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    task = get_task(args.task)
    config = task.config
    overrides = {k: v for k, v in (("samples", args.samples), ("horizon", args.horizon)) if v is not None}
    config = dataclasses.replace(config, **overrides)
    model = task.load_prior()
    metric_name, metric = task.metric if task.metric else ("metric", None)

    def act(obs: np.ndarray) -> np.ndarray:
        return model.predict(obs, deterministic=True)[0]

    print(f"task: {task.name} — {task.description}")
    print(f"planner: K={config.samples} T={config.horizon} σ={config.noise_std} λ={config.temperature} ω′={config.prior_weight}")
    started = time.time()
    results = {}
    for name in ("prior", "residual-mppi"):
        env: gym.Env = task.make_env()
        if name != "prior":
            env = ResidualMPPIWrapper(env, model, task.addon_reward, task.dynamics(), config=config)
        rows = []
        for seed in tqdm(range(args.episodes), desc=name, leave=False):
            rows.append(run_episode(env, act, task.addon_reward, seed=seed, basic_weight=task.basic_weight, metric=metric))
        env.close()
        results[name] = rows
    header = f"| {'policy':<16} | {'total':>16} | {'basic':>16} | {'add-on':>16} | {metric_name:>14} | {'ms/step':>8} |"
    print(header)
    print("|" + "|".join("-" * (len(c)) for c in header.split("|")[1:-1]) + "|")
    for name, rows in results.items():
        print(_summary(rows, name, metric_name))
    print(f"{args.episodes} episodes each (seeds 0..{args.episodes - 1}), {time.time() - started:.0f} s")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``residual-mppi``."""
    argv = list(sys.argv[1:] if argv is None else argv)
    commands = {"demo": demo, "train-prior": _train_prior}
    if not argv or argv[0] not in commands:
        print("usage: residual-mppi {demo,train-prior} [options]  (--help on each)")
        return 2
    return commands[argv[0]](argv[1:]) or 0


def _train_prior(argv: Sequence[str]) -> int:
    from residual_mppi_gym.priors.training import main as train_main

    train_main(argv)
    return 0


if __name__ == "__main__":
    sys.exit(main())
