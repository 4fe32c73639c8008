"""Data where the plan goes: one round of the prior's data against a second round collected by the planner itself.

python examples/plan_rounds.py --env inverted-pendulum --out results/plan_rounds/inverted-pendulum
python examples/plan_rounds.py --env pendulum --out results/plan_rounds/pendulum

For each env, ``learn_dynamics`` is run twice with the same seed: ``plan=PlanRounds(planner, rounds=1)`` (the
paper's offline recipe: the prior's own episodes; the planner's held-out episodes only measure the model) and
``rounds=2`` (one more round collected by the customized planner on the first model, plus noise, then the model
trained again on everything). Both rounds' models then drive the same planner on the same held-out seeds
(``compare_configs``), and the script writes ``results.md`` and ``results.json`` beside both models.

* ``inverted-pendulum``: InvertedPendulum-v5 with an SB3 SAC prior trained here (16,000 steps, seeded; saved as
  ``prior.zip``; 300 of 300 on 5 evaluation episodes of 300 steps), and a new requirement it was never trained for:
  hold the cart at ``x = 0.5`` (the prior keeps it near 0, so the prior's data never go there).
* ``pendulum``: Pendulum-v1, the shipped SAC, the one-way torque add-on of ``examples/own_env.py`` and its tuned
  row (an add-on that changes actions more than states).

Resumable: each model and the prior are saved when made and read back on a rerun. One torch thread.
"""

from __future__ import annotations

import argparse
import time
import warnings
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch

from residual_mppi_gym.assets import load_prior
from residual_mppi_gym.dynamics import DynamicsTrainingConfig, MLPDynamics
from residual_mppi_gym.errors import ResidualMPPIWarning
from residual_mppi_gym.pipelines.learn_dynamics import LearnConfig, learn_dynamics, save_learned
from residual_mppi_gym.pipelines.plan_data import PlanRounds
from residual_mppi_gym.planner.config import MPPIConfig
from residual_mppi_gym.tuning import TuningProblem, compare_configs, config_line
from residual_mppi_gym.utils.io import atomic_write_bytes, atomic_write_json
from residual_mppi_gym.utils.pipeline import read_manifest

CART_TARGET = 0.5


def hold_cart(obs, action, next_obs):
    """Hold InvertedPendulum's cart at ``x = 0.5``: ``-4 (x' − 0.5)²``, ``(N, 4), (N, 1), (N, 4) -> (N,)``."""
    return -4.0 * (next_obs[:, 0] - CART_TARGET) ** 2


def pole_falls(obs, action, next_obs):
    """InvertedPendulum-v5's termination, batched: ``|θ'| > 0.2`` (or not finite), ``-> (N,)`` bool."""
    return ~(next_obs.isfinite().all(-1) & (next_obs[:, 1].abs() <= 0.2))


def alive(obs, action, next_obs):
    """InvertedPendulum-v5's reward, batched: 1 per step."""
    return torch.ones(obs.shape[0], dtype=obs.dtype)


def one_way(obs, action, next_obs):
    """examples/own_env.py's add-on: positive torque costs ``2·u²``."""
    return -2.0 * action.clamp(min=0.0).pow(2).sum(-1)


def pendulum_reward(obs, action, next_obs):
    """Pendulum-v1's own reward, batched."""
    theta = torch.atan2(obs[:, 1], obs[:, 0])
    return -(theta**2 + 0.1 * obs[:, 2] ** 2 + 0.001 * action.clamp(-2, 2)[:, 0] ** 2)


def inverted_pendulum(out: Path, episode_steps: int) -> dict:
    """The InvertedPendulum case: its env factory, prior (trained here once), add-on and planner."""
    from stable_baselines3 import SAC

    def make_env() -> gym.Env:
        return gym.make("InvertedPendulum-v5", max_episode_steps=episode_steps)

    path = out / "prior.zip"
    if not path.exists():  # how the committed prior.zip was made (its manifest.json says so)
        started = time.time()
        prior = SAC("MlpPolicy", make_env(), seed=0, learning_starts=1000)
        prior.learn(12_000, progress_bar=False)
        prior.save(path)
        prior = SAC.load(path, env=make_env(), device="cpu")  # reloaded: an empty replay buffer
        prior.learn(4_000, reset_num_timesteps=False, progress_bar=False)
        prior.save(path)
        print(f"trained the SAC prior ({time.time() - started:.0f} s)", flush=True)
    planner = MPPIConfig(horizon=10, samples=256, noise_std=0.3, temperature=0.1, prior_weight=0.001,
                         termination="mask", seed=0)  # fmt: skip
    return {"make_env": make_env, "prior": SAC.load(path, device="cpu"), "addon": hold_cart, "basic": alive,
            "terminated": pole_falls, "planner": planner, "steps": 6000}  # fmt: skip


def pendulum(out: Path, episode_steps: int) -> dict:
    """The Pendulum case of examples/own_env.py (its tuned row)."""

    def make_env() -> gym.Env:
        return gym.make("Pendulum-v1", max_episode_steps=episode_steps)

    planner = MPPIConfig(horizon=10, samples=256, noise_std=0.668, temperature=0.344, prior_weight=0.388, seed=0)
    return {"make_env": make_env, "prior": load_prior("pendulum_sac"), "addon": one_way, "basic": pendulum_reward,
            "terminated": None, "planner": planner, "steps": 10_000}  # fmt: skip


CASES = {"inverted-pendulum": inverted_pendulum, "pendulum": pendulum}


def learned(case: dict, rounds: int, out: Path, train_steps: int) -> tuple[MLPDynamics, dict]:
    """The model of ``rounds`` rounds and its report (as a dict), made once and read back after."""
    folder = out / f"rounds-{rounds}"
    env = case["make_env"]()
    if (folder / "manifest.json").exists():
        manifest = read_manifest(folder / "manifest.json")  # its checksum checked
        return MLPDynamics.load(folder / "model.pt", env=env), manifest["report"]
    training = DynamicsTrainingConfig(max_steps=train_steps, eval_every=max(50, train_steps // 12), patience=8)
    plan = PlanRounds(case["planner"], rounds=rounds, basic_reward=case["basic"], terminated=case["terminated"])
    started = time.time()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", ResidualMPPIWarning)
        model, report = learn_dynamics(env, case["prior"], case["steps"], held_out=0.25, config=LearnConfig(training),
                                       addon=case["addon"], plan=plan)  # fmt: skip
    said = [str(w.message) for w in caught if issubclass(w.category, ResidualMPPIWarning)]
    print(report.summary(), f"\n[{time.time() - started:.0f} s]", *said, sep="\n", flush=True)
    save_learned(folder, model, report, {"rounds": rounds, "warnings": said, "seconds": round(time.time() - started)})
    return model, report.to_dict()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", choices=sorted(CASES), required=True)
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--episode-steps", type=int, default=300)
    parser.add_argument("--train-steps", type=int, default=3000, help="gradient steps per model")
    parser.add_argument("--holdout-seeds", type=int, default=10, help="seeds 100, 101, ...")
    args = parser.parse_args()
    torch.set_num_threads(1)
    args.out.mkdir(parents=True, exist_ok=True)
    case = CASES[args.env](args.out, args.episode_steps)
    seeds = tuple(range(100, 100 + args.holdout_seeds))
    rows, reports = {}, {}
    for rounds in (1, 2):
        model, reports[rounds] = learned(case, rounds, args.out, args.train_steps)
        problem = TuningProblem(
            case["make_env"],
            case["prior"],
            addon_reward=case["addon"],
            dynamics=model,
            basic_reward=case["basic"],
            terminated=case["terminated"],
        )
        rows[rounds] = compare_configs(problem, {f"rounds-{rounds}": case["planner"]}, seeds=seeds,
                                       episode_steps=args.episode_steps)  # fmt: skip
    write(args, case, seeds, rows, reports)


def _pm(values: list[float]) -> str:
    a = np.asarray(values, dtype=float)
    se = a.std(ddof=1) / np.sqrt(len(a)) if len(a) > 1 else float("nan")
    return f"{a.mean():.4g} ± {se:.2g}"


def write(args: argparse.Namespace, case: dict, seeds: tuple[int, ...], rows: dict, reports: dict) -> None:
    """``results.md`` and ``results.json``: per round, the closed-loop row and the coverage; the paired difference."""
    lines = [f"# Data where the plan goes: {args.env}", "",
             f"Planner `{config_line(case['planner'])}`; held-out seeds {seeds[0]}–{seeds[-1]}, {args.episode_steps} steps.", "",
             "| model | add-on | basic | total | steps | terminated | outside the data | its planner's 8-step error |",
             "|---|---|---|---|---|---|---|---|"]  # fmt: skip
    record: dict = {"env": args.env, "planner": config_line(case["planner"]), "seeds": list(seeds), "rounds": {}}
    for rounds, comparison in rows.items():
        name = f"rounds-{rounds}"
        coverage = reports[rounds]["coverage"][-1]
        episodes = comparison.episodes[name]
        cells = [_pm(comparison.values(name, f)) for f in ("addon", "basic", "total", "steps")]
        lines.append(f"| {rounds} round(s) | " + " | ".join(cells) + f" | {sum(e.terminated for e in episodes)}/{len(seeds)} | "
                     f"{100 * coverage['outside_share']:.1f} % | {coverage['open_loop_error'][-1]:.3g} |")  # fmt: skip
        record["rounds"][rounds] = {"episodes": [e.as_dict() for e in episodes], "coverage": reports[rounds]["coverage"]}
    prior = rows[1].episodes["prior"]
    cells = [_pm([getattr(e, f) for e in prior]) for f in ("addon", "basic", "total", "steps")]
    lines.append("| prior | " + " | ".join(cells) + f" | {sum(e.terminated for e in prior)}/{len(seeds)} | | |")
    lines += ["", "| paired, 2 rounds − 1 round | add-on | basic | total | better total on |", "|---|---|---|---|---|"]
    fields = ("addon", "basic", "total")
    diff = {f: np.subtract(rows[2].values("rounds-2", f), rows[1].values("rounds-1", f)).tolist() for f in fields}
    wins = int((np.asarray(diff["total"]) > 0).sum())
    lines.append("| | " + " | ".join(_pm(diff[f]) for f in ("addon", "basic", "total")) + f" | {wins}/{len(seeds)} |")
    record["paired_2_minus_1"] = diff
    atomic_write_bytes(args.out / "results.md", ("\n".join(lines) + "\n").encode())
    atomic_write_json(args.out / "results.json", record)
    print("\n".join(lines))


if __name__ == "__main__":
    main()
