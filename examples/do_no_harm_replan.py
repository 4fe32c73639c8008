"""Replan from the states before a fall with the do-no-harm options: does a fresh planner still fall?

Reads replayed states (``examples/hopper_fewshot_falls.py ... --save states.npz``, or any ``.npz`` holding
``obs`` ``(N, n)`` of a MuJoCo task whose observation is ``qpos[1:], qvel``), then from each ``--start``
runs a fresh :class:`~residual_mppi_gym.ResidualMPPIWrapper` for ``--steps`` steps per ``--variant`` and
planner seed, with the task's learned model, prior, add-on and termination predicate. A variant is
``NAME`` or ``NAME:field=value,field=value`` of :class:`~residual_mppi_gym.MPPIConfig` fields over the
task's planning row (``residual``: the row itself, the paper's objective).

Usage::

    python examples/hopper_fewshot_falls.py results/table1/hopper-K10000 --method residual --seed 6 \
        --first 380 --every 10 --save /tmp/seed6.npz
    python examples/do_no_harm_replan.py /tmp/seed6.npz --start 330 --steps 70 \
        --variant residual 'valued01:value_weight=0.1,termination=stop' 'valued1:value_weight=1,termination=stop'

With ``--prior-alone``, the prior acts by itself (its mode, the real simulator, no planning) from each start
for ``--steps`` steps, and the line says whether and when it falls and what its critic read at the start: is the
state already lost to the prior itself? (Hopper seed 6: from step 208 on it is, while the critic reads ~305.)

    python examples/do_no_harm_replan.py /tmp/seed6.npz --prior-alone --steps 800 --start 200 204 208 212 232
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path
from typing import Any

import numpy as np
import torch

from residual_mppi_gym import ResidualMPPIWrapper
from residual_mppi_gym.eval.episodes import run_episode
from residual_mppi_gym.eval.jobs import EvalSpec, episode_job, load_task_prior
from residual_mppi_gym.priors import as_prior
from residual_mppi_gym.tasks import get_task


def parse_variant(text: str) -> tuple[str, dict[str, Any]]:
    """``"name:a=1,b=stop"`` -> ``("name", {"a": 1.0, "b": "stop"})`` (numbers become floats, ints stay ints)."""
    name, _, fields = text.partition(":")
    overrides: dict[str, Any] = {}
    for item in filter(None, fields.split(",")):
        key, _, raw = item.partition("=")
        value: Any = raw
        for kind in (int, float):
            try:
                value = kind(raw)
                break
            except ValueError:
                continue
        overrides[key.strip()] = value
    return name, overrides


def replan(task_name: str, states: np.ndarray, start: int, steps: int, name: str, overrides: dict[str, Any], seed: int) -> str:
    """One fresh planner from ``states[start]``; a line saying whether (and when) it fell and its mean add-on metric."""
    task = get_task(task_name)
    prior, dynamics = load_task_prior(task), task.dynamics()
    config = dataclasses.replace(task.config, **overrides)
    base = task.make_env(max_episode_steps=steps)
    env = ResidualMPPIWrapper(
        base, prior, task.addon_reward, dynamics, config=config, basic_reward=task.basic_reward, terminated=task.terminated
    )
    metric = task.metric[1] if task.metric is not None else None
    try:  # a seeded reset reseeds the planner
        result = run_episode(env, None, task.addon_reward, seed=seed, metric=metric, start_state=states[start])
    finally:
        env.close()
    outcome = f"falls at step {start + result.steps}" if result.terminated else f"no fall in {steps} steps"
    mean = f", mean {task.metric[0]} {result.metric:.3f}" if task.metric is not None else ""
    return f"from step {start}, {name}, planner seed {seed}: {outcome}{mean}"


def prior_alone(task_name: str, states: np.ndarray, start: int, steps: int) -> str:
    """The prior by itself from ``states[start]``: a line saying whether and when it falls, and its critic there."""
    task = get_task(task_name)
    value = float(as_prior(load_task_prior(task)).value(torch.as_tensor(states[start : start + 1], dtype=torch.float32))[0])
    out = episode_job(EvalSpec(task_name, max_steps=steps), "prior", 0, start_state=states[start], threads=0)
    if out["result"]["terminated"]:
        fall = f"falls at step {start + int(out['result']['steps'])}"
        return f"from step {start}, the prior alone: {fall} (its critic there: {value:.1f})"
    return f"from step {start}, the prior alone: no fall in {steps} steps (its critic there: {value:.1f})"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("states", type=Path, help=".npz with obs (N, n): the replayed states")
    parser.add_argument("--task", default="hopper")
    parser.add_argument("--start", type=int, nargs="+", required=True, help="replayed steps to plan on from afresh")
    parser.add_argument("--steps", type=int, default=60, help="steps each planner runs (it stops at a termination)")
    parser.add_argument("--variant", nargs="+", default=["residual"], help="NAME or NAME:field=value,...")
    parser.add_argument("--planner-seeds", type=int, nargs="+", default=[0, 1])
    parser.add_argument("--samples", type=int, help="K instead of the task's")
    parser.add_argument("--prior-alone", action="store_true", help="run the prior by itself from each start instead")
    args = parser.parse_args()
    torch.set_num_threads(1)
    states = np.load(args.states)["obs"]
    if args.prior_alone:
        for start in args.start:
            print(prior_alone(args.task, states, start, args.steps), flush=True)
        return
    for start in args.start:
        for text in args.variant:
            name, overrides = parse_variant(text)
            if args.samples is not None:
                overrides.setdefault("samples", args.samples)
            for seed in args.planner_seeds:
                print(replan(args.task, states, start, args.steps, name, overrides, seed), flush=True)


if __name__ == "__main__":
    main()
