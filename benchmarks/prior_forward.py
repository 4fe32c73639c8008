"""The shipped SB3 priors' planning calls, row-blocked (``SB3Prior``) vs SB3's own whole-batch calls.

``SB3Prior`` runs the actor's and the critics' MLPs through ``mlp_forward`` / ``mlp_heads``: the
same layers in L2-sized row blocks, the heads stacked into one matmul. ``before`` is
``_shared.whole_batch_prior``: SB3's own calls on the whole batch, as ``SB3Prior`` ran in float32
until 2026-12-21. For each shipped Table 1 prior at its task's planning batch (``K`` rows), in
float32, both are timed in interleaved rounds (the order alternates every round, so background
load hits both alike), and the medians, their ratio and the largest difference (relative: far
from the actor's mean, a squashed Gaussian's ``log π`` is of order −1e12 and float32 rounds it by
1e5) printed as a Markdown table:

* **log_prob** — ``log π(u|x)`` at ``K`` rows, what the residual objective calls ``T − 1``
  times per plan;
* **value** — ``V(x)`` at ``K`` rows (the critic at the prior's mode, or PPO's value head):
  Valued-MPPI's terminal value, once per plan;
* **mode** — the deterministic action at ``K`` rows;
* **plan** — one ``ResidualMPPI.plan`` of the task (its ``K``, ``T``, shipped learned model and
  add-on reward) from its env's first observation (seed 0), with the one prior or the other.

Usage::

    python benchmarks/prior_forward.py [--threads 1] [--rounds 15] [--tasks halfcheetah,hopper,swimmer,ant]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _shared import machine_line, whole_batch_prior

from residual_mppi_gym import ResidualMPPI
from residual_mppi_gym.assets import load_prior
from residual_mppi_gym.priors import SB3Prior, as_prior
from residual_mppi_gym.tasks import get_task


def calls(prior: SB3Prior, obs: torch.Tensor, act: torch.Tensor, task, model, x0) -> dict:
    """``{name: zero-argument call}`` of one prior."""
    planner = ResidualMPPI(prior, model, task.addon_reward, prior.action_space, task.config)
    return {
        "log_prob": lambda: prior.log_prob(obs, act),
        "value": lambda: prior.value(obs),
        "mode": lambda: prior.mode(obs),
        "plan": lambda: torch.as_tensor(planner.plan_sequence(x0)),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--rounds", type=int, default=15)
    parser.add_argument("--tasks", default="halfcheetah,hopper,swimmer,ant")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    print(machine_line("cpu", f", {args.threads} torch thread(s), {args.rounds} rounds, medians"))
    rows = []
    for name in args.tasks.split(","):
        task = get_task(name)
        prior = as_prior(load_prior(task.prior))
        before = whole_batch_prior(prior)
        k = task.config.samples
        gen = torch.Generator().manual_seed(0)
        n, m = prior.observation_space.shape[0], prior.action_space.shape[0]
        obs = torch.randn(k, n, generator=gen)
        low, high = (torch.as_tensor(b, dtype=torch.float32) for b in (prior.action_space.low, prior.action_space.high))
        act = low + (high - low) * torch.rand(k, m, generator=gen)
        model = task.dynamics()
        env = task.make_env()
        x0, _ = env.reset(seed=0)
        env.close()
        now_calls = calls(prior, obs, act, task, model, x0)
        old_calls = calls(before, obs, act, task, model, x0)
        for call in now_calls:
            new, ref = now_calls[call](), old_calls[call]()
            diff = ((new - ref).abs() / ref.abs().clamp(min=1.0)).max().item()
            times: dict[str, list[float]] = {"now": [], "before": []}
            for r in range(args.rounds + 1):
                order = (("now", now_calls), ("before", old_calls))
                for label, table in order if r % 2 else order[::-1]:
                    start = time.perf_counter()
                    table[call]()
                    if r:  # round 0 warms up
                        times[label].append((time.perf_counter() - start) * 1e3)
            now, old = statistics.median(times["now"]), statistics.median(times["before"])
            arch = type(prior.policy).__name__
            rows.append(f"| {task.prior} ({arch}) | {k} | {call} | {now:.1f} | {old:.1f} | {old / now:.2f} | {diff:.1e} |")
    print(
        "\n| prior | rows | call | SB3Prior ms | before (SB3's whole-batch calls) ms | before / now "
        "| max difference, relative to max(abs(before), 1) |"
    )
    print("|---|---|---|---|---|---|---|")
    print("\n".join(rows))


if __name__ == "__main__":
    main()
