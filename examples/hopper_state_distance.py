"""How far a replayed Hopper episode's states are from the data the shipped model was trained on.

The shipped Hopper model (``assets/dynamics/hopper_mlp``) was trained on 30,000 transitions of the prior with
actions sampled from its own distribution, collection seed 1 (its manifest). This script collects the same data
again (``pipelines.build_dynamics.collect_dataset``, ~25 s, cached at ``--data``), and prints, for each states file
(``examples/hopper_fewshot_falls.py ... --save STATES.npz``), the distance of each state to its nearest data state
(``pipelines.plan_data.nearest_distance``: per-dimension standardised by the data's spread, divided by
``√dim``), in windows of ``--window`` steps, beside the data's own leave-one-episode-out distances. The question it
answers: does a planner's episode leave the prior's data before its fall is decided, so that a gate on that
distance could send it back to the prior in time?

Usage::

    python examples/hopper_fewshot_falls.py results/table1/hopper-K10000 --method residual --seed 6 \
        --first 100000 --save /tmp/residual6.npz
    python examples/hopper_state_distance.py /tmp/residual6.npz /tmp/residual0.npz --steps 200 210
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from residual_mppi_gym.pipelines.build_dynamics import collect_dataset
from residual_mppi_gym.pipelines.plan_data import nearest_distance
from residual_mppi_gym.tasks import get_task

#: The shipped Hopper model's training data (its manifest: 30,000 transitions, collection seed 1).
DATA_STEPS, DATA_SEED = 30_000, 1


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("states", type=Path, nargs="+", help=".npz files holding obs (N, 11)")
    parser.add_argument("--data", type=Path, default=Path("hopper_model_data.npz"), help="where the data is cached")
    parser.add_argument("--data-steps", type=int, default=DATA_STEPS, help="transitions of data (the model's: 30,000)")
    parser.add_argument("--window", type=int, default=25, help="steps per printed window")
    parser.add_argument("--steps", type=int, nargs=2, metavar=("FIRST", "LAST"), help="also print each step's distance")
    args = parser.parse_args()
    task = get_task("hopper")
    data = collect_dataset(task, task.load_prior(), args.data, args.data_steps, DATA_SEED).arrays()
    obs, episode = data["obs"], data["episode"]
    scale = obs.std(0)
    rows = np.random.default_rng(0).choice(len(obs), min(4000, len(obs)), replace=False)
    own = nearest_distance(obs[rows], obs, scale, query_groups=episode[rows], data_groups=episode)
    own = own[np.isfinite(own)]  # a row of the only episode has no other episode to be near
    if len(own) == 0:
        raise SystemExit(f"{args.data} holds one episode: nothing to measure its own spread by (collect more steps)")
    p50, p90, p99 = np.quantile(own, [0.5, 0.9, 0.99])
    print(f"the data's own states (leave one episode out, {len(own)} of them): p50 {p50:.3f}, p90 {p90:.3f}, p99 {p99:.3f}")
    for path in args.states:
        states = np.load(path)["obs"]
        distance = nearest_distance(states, obs, scale)
        over90, over99 = np.mean(distance > p90), np.mean(distance > p99)
        print(f"{path} ({len(states)} steps): share of steps over the data's p90 {over90:.2f}, over p99 {over99:.2f}")
        for first in range(0, len(states), args.window):
            window = distance[first : first + args.window]
            print(f"  steps {first:4d}-{first + len(window) - 1:4d}: median {np.median(window):.3f}, max {window.max():.3f}")
        if args.steps is not None:
            first, last = args.steps
            print("  " + " ".join(f"{t}:{distance[t]:.2f}" for t in range(first, min(last + 1, len(states)))))


if __name__ == "__main__":
    main()
