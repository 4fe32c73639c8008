"""Look at a task preset's planning row through the planner's diagnostics (docs/quickstart.md, "Hyperparameters").

Three measurements, on the preset's shipped prior and model, through the env wrapper:

* the row's **score spreads** (default): per step, how much each term of the score varies over the
  ``K`` samples (``info["plan"].score_spread``), as medians over the steps, with the ratios the
  quickstart's starting-points table is written in (``λ/s_R``, ``ρ = ω′·s_π/s_R``);
* ``--returns``: the basic and add-on returns of the prior alone and of the row, and how many
  ``ResidualMPPIWarning`` s the row raised;
* ``--zero-addon``: the row with the add-on set to zero, for each control cost (``quadratic``, ``none``,
  ``abs``) beside the prior alone: a planner that adds nothing of its own reproduces the prior.

``--set name=value,...`` changes fields of the preset's row (``--set prior_weight=0.3,control_cost=none``).

Usage::

    python examples/diagnose_row.py --task halfcheetah --samples 1000 --steps 100
    python examples/diagnose_row.py --task pendulum --steps 200 --seeds 0,1,2,3,4 --returns --set prior_weight=0.5
    python examples/diagnose_row.py --task halfcheetah --samples 1000 --steps 300 --seeds 0,1,2 --zero-addon
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import warnings

import numpy as np
import torch

from residual_mppi_gym import AddonRewardWrapper, ResidualMPPIWrapper
from residual_mppi_gym.errors import ResidualMPPIWarning
from residual_mppi_gym.eval.episodes import run_episode
from residual_mppi_gym.tasks import get_task


def zero_addon(obs, action, next_obs):
    """An add-on that is 0 everywhere: there is nothing to customize."""
    return torch.zeros(action.shape[0], dtype=action.dtype)


def episode(task, prior, model, config, addon, seed, steps):
    """One episode (the prior alone when ``config`` is None): its basic return and per-step records."""
    env = task.make_env(max_episode_steps=steps)
    records = []
    if config is not None:
        env = ResidualMPPIWrapper(env, prior, addon, model, config=config, basic_reward=task.basic_reward)
        act = None  # the wrapper plans

        def record(obs, action, next_obs, info):
            records.append({"action": action, "prior": info["prior_action"], "plan": info["plan"], "addon": info["addon_reward"]})
    else:
        env = AddonRewardWrapper(env, task.addon_reward)  # reports each step's add-on

        def act(obs):
            return prior.predict(obs, deterministic=True)[0]

        def record(obs, action, next_obs, info):
            records.append({"action": action, "addon": info["addon_reward"]})

    result = run_episode(env, act, task.addon_reward, seed=seed, on_step=record)
    return result.basic, records


def spreads(task, prior, model, config, seeds, steps):
    rows = [r for seed in seeds for r in episode(task, prior, model, config, task.addon_reward, seed, steps)[1]]
    median = {name: float(np.median([r["plan"].score_spread[name] for r in rows])) for name in rows[0]["plan"].score_spread}
    s_addon = median["addon"]
    s_log_pi = median.get("log_prob", 0.0) / config.prior_weight if config.prior_weight else float("nan")
    ess = float(np.median([r["plan"].effective_sample_size for r in rows]))
    moved = float(np.mean([np.abs(r["action"] - r["prior"]).mean() for r in rows]))
    print("| task | σ | λ | ω′ | s_R | s_π | λ/s_R | ρ = ω′·s_π/s_R | control cost spread | ESS (median) | mean \\|Δu\\| |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    cost = f"{median['control_cost']:.2g}" if "control_cost" in median else "— (none)"
    print(
        f"| {task.name} | {config.noise_std[0]:.2g} | {config.temperature:.2g} | {config.prior_weight:.2g} | {s_addon:.3g} "
        f"| {s_log_pi:.3g} | {config.temperature / s_addon:.2g} | {config.prior_weight * s_log_pi / s_addon:.2g} | {cost} "
        f"| {ess:.3g} of {config.samples} | {moved:.3g} |"
    )


def returns_table(task, prior, model, config, seeds, steps):
    print("| planner | basic return | add-on return | ResidualMPPIWarnings |")
    print("|---|---|---|---|")
    for name, row in (("prior", None), ("row", config)):
        results, warned = [], 0
        for seed in seeds:
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always")
                basic, records = episode(task, prior, model, row, task.addon_reward, seed, steps)
            warned += sum(issubclass(w.category, ResidualMPPIWarning) for w in caught)
            results.append((basic, sum(r["addon"] for r in records)))
        (basic, addon), (basic_sd, addon_sd) = np.mean(results, axis=0), np.std(results, axis=0)
        print(f"| {name} | {basic:.1f} ± {basic_sd:.1f} | {addon:.1f} ± {addon_sd:.1f} | {warned if row else '—'} |")


def zero_addon_table(task, prior, model, config, seeds, steps):
    print("| planner | basic return | mean \\|u\\| | the prior's mean \\|u\\| at the same states | mean \\|u − prior's\\| |")
    print("|---|---|---|---|---|")
    basics = [episode(task, prior, model, None, None, seed, steps) for seed in seeds]
    returns = np.array([b for b, _ in basics])
    size = np.mean([np.abs(r["action"]).mean() for _, rs in basics for r in rs])
    print(f"| prior | {returns.mean():.1f} ± {returns.std():.1f} | {size:.3f} | — | — |")
    for cost in ("quadratic", "none", "abs"):
        runs = [episode(task, prior, model, dataclasses.replace(config, control_cost=cost), zero_addon, s, steps) for s in seeds]
        returns = np.array([b for b, _ in runs])
        rows = [r for _, rs in runs for r in rs]
        size = np.mean([np.abs(r["action"]).mean() for r in rows])
        prior_size = np.mean([np.abs(r["prior"]).mean() for r in rows])
        moved = np.mean([np.abs(r["action"] - r["prior"]).mean() for r in rows])
        print(f"| `{cost}` | {returns.mean():.1f} ± {returns.std():.1f} | {size:.3f} | {prior_size:.3f} | {moved:.3f} |")


def literal(text: str):
    """``"0.3"`` -> 0.3, ``"none"`` -> ``"none"``."""
    try:
        return ast.literal_eval(text)
    except (ValueError, SyntaxError):
        return text


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--task", default="pendulum")
    parser.add_argument("--samples", type=int, default=None, help="K (default: the preset's)")
    parser.add_argument("--steps", type=int, default=100, help="steps per episode")
    parser.add_argument("--seeds", default="0", help="comma-separated episode seeds")
    parser.add_argument("--zero-addon", action="store_true", help="the add-on set to 0: quadratic vs none vs abs")
    parser.add_argument("--returns", action="store_true", help="basic and add-on returns, the prior vs the row")
    parser.add_argument("--set", default="", help="name=value,... fields of the row to change")
    args = parser.parse_args()
    torch.set_num_threads(1)
    task = get_task(args.task)
    changes = dict(item.split("=", 1) for item in args.set.split(",") if item)
    changes = {name: literal(value) for name, value in changes.items()}
    if args.samples is not None:
        changes["samples"] = args.samples
    config = dataclasses.replace(task.config, **changes)
    seeds = [int(s) for s in args.seeds.split(",")]
    prior, model = task.load_prior(), task.dynamics()
    print(f"{task.name}: T={config.horizon}, K={config.samples}, changes {changes}, seeds {seeds}, {args.steps} steps, 1 thread")
    if args.zero_addon:
        zero_addon_table(task, prior, model, config, seeds, args.steps)
    elif args.returns:
        returns_table(task, prior, model, config, seeds, args.steps)
    else:
        spreads(task, prior, model, config, seeds, args.steps)


if __name__ == "__main__":
    main()
