"""Why a planner's Hopper episode fell: replay it, then ask each model which plans it ranks first near the fall.

Two measurements on one committed episode of a Table 1 run directory (``residual-mppi evaluate``'s
``episodes/<method>/<seed>.json``):

1. **Replay.** The harness's own ``episode_job`` runs the episode again for its recorded length, keeping the
   states and executed actions; the replay's torso pitch (height, in files older than the pitch trace) is
   checked against the episode file's trace (seeded runs repeat exactly on the same machine and code).
2. **Ranking probe.** At every ``--every``-th replayed state from ``--first`` on, ``--samples`` 8-step action
   sequences (the executed plan plus ``N(0, σ²)``, the task's σ) are scored by the zero-shot and the few-shot model's
   discounted add-on and rolled through the true simulator. Per state and model: the true minimum pitch of the
   model's 10 best sequences, how many of them leave Hopper's healthy range (the env's own check,
   ``HOPPER_REWARD.healthy``: pitch in ±0.2, z > 0.7), and the correlation of the model's add-on with the
   simulator's. ``--models NAME ...`` adds models to the probe: a shipped model's name (``hopper_ens5``, the
   ensemble) or a model file. With the task's
   ``λ = 1e-5`` the softmax weights are nearly an argmax, so the best few sequences are what the planner
   executes.
3. **Replanning** (``--replan START ...``, optional). From each listed replayed state, a fresh planner of each
   ``--replan-methods`` method (``residual-sim``: Residual-MPPI on the true simulator, ~5 s a step at K = 10,000)
   plans on for ``--replan-steps`` steps, once per ``--planner-seeds`` seed, at the task's K (``--replan-samples``
   instead): does it fall too, and when? Planning on the simulator from the same state tells a fall the model causes
   from one the objective leads to.

Usage::

    python examples/hopper_fewshot_falls.py results/table1/hopper-K10000 --method residual-fewshot --seed 14
    python examples/hopper_fewshot_falls.py results/table1/hopper-K10000 --method residual --seed 6 --first 300 \
        --replan 330 340 --replan-methods residual residual-sim
    python examples/hopper_fewshot_falls.py results/table1/hopper-K10000 --method residual --seed 16 --first 715 \
        --every 1 --models hopper_ens5
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import numpy as np
import torch

from residual_mppi_gym.dynamics.mlp import MLPDynamics
from residual_mppi_gym.dynamics.simulator import MuJoCoSimulatorDynamics
from residual_mppi_gym.eval import jobs, rundir
from residual_mppi_gym.eval.episodes import restore_observed_state
from residual_mppi_gym.eval.methods import METHODS
from residual_mppi_gym.tasks import get_task
from residual_mppi_gym.tasks.mujoco import HOPPER_ANGLE

TOP = 10


def replay(run: Path, method: str, seed: int, first_steps: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The episode's states ``(N, 11)`` and executed actions ``(N, 3)``, rerun with the harness's ``episode_job``.

    ``first_steps``: replay only that many steps from the start (``None``: the whole episode).
    """
    record = rundir.read_episode(rundir.episode_path(run, method, seed), method, seed)  # its checksum checked
    if record is None:
        raise SystemExit(f"no finished episode of {method} seed {seed} in {run}")
    steps = int(record["result"]["steps"])
    steps = steps if first_steps is None else min(steps, first_steps)
    states, actions = [], []

    def recording(obs, action, next_obs, info):
        states.append(np.array(obs, dtype=np.float64))
        actions.append(np.array(action, dtype=np.float64))

    model = (run / "fewshot_model.pt").read_bytes() if method == "residual-fewshot" else None
    spec = jobs.EvalSpec("hopper", max_steps=steps)
    out = jobs.episode_job(spec, method, seed, model_bytes=model, threads=1, on_step=recording)
    key = "angle" if "angle" in record["trace"] else "z"  # files written before 2026-12-23 21:10 hold x and z only
    gap = np.abs(np.asarray(out["trace"][key]) - np.asarray(record["trace"][key][:steps])).max()
    print(f"replayed {method} seed {seed}: {steps} steps, largest {key} difference from the episode file {gap:.2e}")
    return np.stack(states), np.stack(actions)


def probe(states: np.ndarray, actions: np.ndarray, models: dict[str, Any], *, samples: int, first: int, every: int) -> None:
    """Print, per state and model, what the model's best add-on sequences do in the true simulator."""
    task = get_task("hopper")
    config, addon, healthy = task.config, task.addon_reward, task.basic_reward.healthy
    horizon, sigma = config.horizon, float(config.noise_std[0])
    discount = config.discount ** np.arange(horizon)
    env = task.make_env()
    env.reset(seed=0)
    simulator = MuJoCoSimulatorDynamics(env, nthread=1)
    rng = np.random.default_rng(0)
    totals: dict[str, list[tuple[float, float, float]]] = {name: [] for name in [*models, "simulator"]}
    for start in range(first, len(states) - horizon + 1, every):
        noise = rng.normal(0.0, sigma, (samples, horizon, actions.shape[1]))
        plans = np.clip(actions[start : start + horizon][None] + noise, -1, 1)
        restore_observed_state(env, states[start])
        state = simulator.initial_state(torch.as_tensor(states[start : start + 1]), env).expand(samples, -1)
        true = np.empty((samples, horizon, states.shape[1]))
        for t in range(horizon):  # every sequence at once through the true simulator, from the replayed state
            state = simulator.step(state, torch.as_tensor(plans[:, t]))
            true[:, t] = simulator.observe(state).numpy()
        reached = torch.as_tensor(true.reshape(samples * horizon, -1))
        fell = ~healthy(reached).reshape(samples, horizon).all(1).numpy()
        before = np.concatenate([np.repeat(states[start][None, None], samples, 0), true[:, :-1]], 1)
        step_addon = addon(
            torch.as_tensor(before.reshape(samples * horizon, -1)), torch.as_tensor(plans.reshape(samples * horizon, -1)), reached
        )
        true_addon = (step_addon.reshape(samples, horizon).numpy() * discount).sum(1)
        scores = {"simulator": true_addon}
        for name, model in models.items():
            x = torch.as_tensor(np.repeat(states[start : start + 1], samples, 0), dtype=torch.float32)
            steps = []
            with torch.no_grad():
                for t in range(horizon):
                    u = torch.as_tensor(plans[:, t], dtype=torch.float32)
                    x_next = model(x, u)
                    steps.append(addon(x, u, x_next).numpy())
                    x = x_next
            scores[name] = (np.stack(steps, 1) * discount).sum(1)
        cells = []
        for name, score in scores.items():
            best = np.argsort(-score)[:TOP]
            row = (true[best, :, HOPPER_ANGLE].min(1).mean(), fell[best].mean(), np.corrcoef(score, true_addon)[0, 1])
            totals[name].append(row)
            falls = round(float(row[1]) * TOP)
            cells.append(f"{name}: best-{TOP} min pitch {row[0]:+.3f}, {falls} of {TOP} fall, add-on corr {row[2]:+.2f}")
        print(f"step {start} ({fell.mean():.1%} of the samples fall): " + "; ".join(cells), flush=True)
    simulator.close()
    env.close()
    for name, rows in totals.items():
        if not rows:  # --first past the last state with a full horizon after it: a replay (--save) alone
            print(f"{name:>10s}: no state probed (--first {first} is past step {len(states) - horizon})")
            continue
        mean = np.asarray(rows).mean(0)
        print(
            f"{name:>10s} over {len(rows)} states: best-{TOP} min pitch {mean[0]:+.4f}, "
            f"falling share {mean[1]:.3f}, add-on corr {mean[2]:.3f}"
        )


def plan_from(
    spec: jobs.EvalSpec, method: str, planner_seed: int, model_bytes: bytes | None, state: np.ndarray
) -> tuple[int, bool, float, float]:
    """A fresh planner from the replayed ``state`` (the harness's ``episode_job``, ``spec.max_steps`` steps at most).

    Returns:
        Steps taken, whether it fell (left Hopper's healthy range), its lowest z and most negative pitch (0 at most).
    """
    lowest = {"z": np.inf, "pitch": 0.0}

    def track(obs: np.ndarray, action: np.ndarray, next_obs: np.ndarray, info: dict) -> None:
        lowest["z"], lowest["pitch"] = min(lowest["z"], next_obs[0]), min(lowest["pitch"], next_obs[HOPPER_ANGLE])

    # a seeded reset reseeds the planner
    out = jobs.episode_job(spec, method, planner_seed, model_bytes, on_step=track, start_state=state)
    return int(out["result"]["steps"]), bool(out["result"]["terminated"]), float(lowest["z"]), float(lowest["pitch"])


def replan(
    run: Path,
    states: np.ndarray,
    *,
    starts: list[int],
    methods: list[str],
    planner_seeds: list[int],
    steps: int,
    samples: int | None = None,
) -> None:
    """Print, per start state, method and planner seed, whether a fresh planner from ``states[start]`` falls.

    Args:
        run: The run directory (its ``fewshot_model.pt`` for ``residual-fewshot``).
        states: Replayed observations ``(N, 11)``.
        starts: Indices into ``states`` to plan on from.
        methods: Planning methods (:data:`~residual_mppi_gym.eval.methods.METHODS` names).
        planner_seeds: One fresh planner per seed (a seeded reset reseeds it).
        steps: Steps each planner runs; it stops at a fall.
        samples: ``K`` instead of the task's (``None``: the task's, as the run planned).
    """
    spec = jobs.EvalSpec("hopper", samples=samples, max_steps=steps)
    for start in starts:
        if not 0 <= start < len(states):
            raise ValueError(f"--replan {start}: the replayed episode has states 0..{len(states) - 1}")
        for name in methods:
            model_bytes = (run / "fewshot_model.pt").read_bytes() if METHODS[name].model == "finetuned" else None
            for planner_seed in planner_seeds:
                taken, fell, lowest_z, lowest_pitch = plan_from(spec, name, planner_seed, model_bytes, states[start])
                outcome = f"falls at step {start + taken}" if fell else f"no fall in {steps} steps"
                print(
                    f"from step {start}, {name}, planner seed {planner_seed}: {outcome} "
                    f"(lowest z {lowest_z:.3f}, most negative pitch {lowest_pitch:+.3f})",
                    flush=True,
                )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run", type=Path, help="a Hopper run directory of residual-mppi evaluate")
    parser.add_argument("--method", default="residual-fewshot")
    parser.add_argument("--seed", type=int, default=14)
    parser.add_argument("--samples", type=int, default=2000, help="action sequences per probed state")
    parser.add_argument("--first", type=int, default=150, help="the first replayed step probed")
    parser.add_argument("--every", type=int, default=5, help="probe every this many replayed steps from there")
    parser.add_argument("--replay-steps", type=int, help="replay only the episode's first this many steps")
    parser.add_argument("--models", nargs="*", default=[], help="more models to probe: shipped names or model files")
    parser.add_argument("--save", type=Path, help="also write the replayed states and actions here (.npz: obs, act)")
    planners = sorted(name for name, method in METHODS.items() if method.plans)
    parser.add_argument("--replan", type=int, nargs="*", default=[], help="replayed steps to plan on from afresh")
    parser.add_argument("--replan-methods", nargs="+", default=["residual", "residual-sim"], choices=planners)
    parser.add_argument("--planner-seeds", type=int, nargs="+", default=[0, 1])
    parser.add_argument("--replan-steps", type=int, default=60, help="steps each fresh planner runs (it stops at a fall)")
    parser.add_argument("--replan-samples", type=int, help="K of the fresh planners instead of the task's")
    args = parser.parse_args()
    torch.set_num_threads(1)
    states, actions = replay(args.run, args.method, args.seed, args.replay_steps)
    if args.save is not None:
        np.savez(args.save, obs=states, act=actions)
    models = {"zero-shot": get_task("hopper").dynamics(), "few-shot": MLPDynamics.load(str(args.run / "fewshot_model.pt"))}
    env = get_task("hopper").make_env()
    for name in args.models:  # a shipped name, or a model file of any kind (an ensemble's too)
        models[jobs.model_label(name)] = jobs.load_named_model(name, env)
    env.close()
    probe(states, actions, models, samples=args.samples, first=args.first, every=args.every)
    if args.replan:
        replan(
            args.run,
            states,
            starts=args.replan,
            methods=args.replan_methods,
            planner_seeds=args.planner_seeds,
            steps=args.replan_steps,
            samples=args.replan_samples,
        )


if __name__ == "__main__":
    main()
