"""The bf16 fidelity gate: do bf16 network forwards change what the planner picks?

Two checks (issue 15, item 4):

``scores`` — on the states of :mod:`residual_mppi_gym.pipelines.fidelity`
(:func:`residual_mppi_gym.dynamics.ranking.prior_states`: the prior's own episodes, seeds
0.., a state every ``--every`` steps) for each task, the planner's sample scores ``S_k`` with
``precision="bf16"`` against ``precision="fp32"`` on the same noise (same seed, so the same
``ε``): the Pearson correlation over the ``K`` samples, and whether the best sample is the
same. The scores are those the planner computes: :func:`sample_scores` repeats
``ResidualMPPI.plan_batch``'s nominal, sampling, rollout and scoring with the planner's own
methods, and checks on every state that softmax-weighting those scores gives exactly the
planner's own plan.

``demo`` — the ``make demo`` cell (``residual-mppi demo``: the shipped HalfCheetah prior and
model, 5 episodes, seeds 0–4, one torch thread) with ``precision="bf16"`` and with ``"fp32"``,
the same seeds; the bf16 total is compared with fp32's standard error.

Usage::

    python benchmarks/precision_fidelity.py scores [--tasks halfcheetah,ant] [--episodes 3] [--every 50]
    python benchmarks/precision_fidelity.py demo [--samples 1000] [--episodes 5] [--threads 1]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _shared import machine_line

from residual_mppi_gym import ResidualMPPI
from residual_mppi_gym.nn import precision


@torch.inference_mode()
def sample_scores(planner: ResidualMPPI, obs: np.ndarray, seed: int) -> tuple[torch.Tensor, torch.Tensor]:
    """``(K,)`` scores ``S_k`` of one plan from ``obs`` with the generator seeded ``seed``, and ``(T, m)`` its plan.

    The same steps as ``plan_batch`` (one observation, a plain Box model), from the planner's
    own pieces; the plan is recomputed from the scores as ``plan_batch`` does.
    """
    cfg = planner.config
    with precision(cfg.precision):
        planner.reset(seed)
        x0 = planner._as_batch(obs, single=True)
        state = planner.dynamics.initial_state(x0, None)
        state = torch.as_tensor(state).to(device=planner.device, dtype=planner.dtype)
        nominal, _ = planner._nominal(x0, state, None)
        samples, horizon, m = cfg.samples, cfg.horizon, planner.m
        eps = torch.randn((horizon, 1, samples, m), generator=planner._generator, device=planner.device, dtype=planner.dtype)
        eps.mul_(planner.noise_std)
        if cfg.include_nominal:
            eps[:, :, 0].zero_()
        nominal_b = nominal.unsqueeze(2)
        actions = torch.clamp(nominal_b + eps, planner._low, planner._high)
        eps = actions - nominal_b
        x = x0.repeat_interleave(samples, dim=0)
        s = x if state is x0 else state.repeat_interleave(samples, dim=0)
        score = torch.zeros(samples, device=planner.device, dtype=planner.dtype)
        weight = planner.objective.log_prob_weight
        for t in range(horizon):
            u = actions[t].reshape(samples, m)
            s, x_next, _, _ = planner.scorer.step(s, x, u)
            reward = planner.objective.step_reward(x, u, x_next)
            if weight:
                reward = reward + weight * planner.scorer.log_prob(x0, x, u, actions[0], first=t == 0)
            score += planner.scorer.discounts[t] * reward
            x = x_next
        if planner.objective.terminal_value is not None:
            score += planner.scorer.terminal_discount * planner.objective.terminal_value(x)
        score -= planner.scorer.control_cost(nominal_b, eps).reshape(samples)
        weights = torch.softmax((score - score.max()) / cfg.temperature, dim=0)
        plan = torch.clamp(nominal[:, 0] + torch.einsum("k,tkm->tm", weights, eps[:, 0]), planner._low, planner._high)
    return score, plan


def scores(args: argparse.Namespace) -> None:
    from residual_mppi_gym.dynamics.ranking import prior_states
    from residual_mppi_gym.priors.adapt import as_prior
    from residual_mppi_gym.tasks import get_task

    torch.set_num_threads(args.threads)
    print(machine_line("cpu", f", {args.threads} thread(s)"))
    print(
        "| task | K, T | states | Pearson(S_bf16, S_fp32): mean | min | same best sample | "
        "planned first action, mean max abs diff | ms per plan fp32 / bf16 |"
    )
    print("|---|---|---|---|---|---|---|---|")
    report = {}
    for name in args.tasks.split(","):
        task = get_task(name)
        prior_model = task.load_prior()
        prior = as_prior(prior_model)
        model = task.dynamics()
        env = task.make_env()
        space = env.action_space
        env.close()
        states = prior_states(task.make_env, prior_model, task.config.horizon, episodes=args.episodes, seed=0,
                              every=args.every, max_steps=args.max_steps)  # fmt: skip
        for sim in {id(s[0]): s[0] for s in states}.values():
            sim.close()
        planners = {}
        for p in ("fp32", "bf16"):
            cfg = dataclasses.replace(task.config, precision=p)
            planners[p] = ResidualMPPI(prior, model, task.addon_reward, space, cfg, basic_reward=task.basic_reward)
        pearson, same, action_diff, ms = [], [], [], {"fp32": [], "bf16": []}
        for i, (_, _, obs, _) in enumerate(states):
            out = {}
            for p, planner in planners.items():
                started = time.perf_counter()
                out[p] = sample_scores(planner, obs, seed=i)
                ms[p].append((time.perf_counter() - started) * 1e3)
                planner.reset(i)
                own = planner.plan_sequence(obs)  # the planner's own plan from the same noise
                np.testing.assert_allclose(out[p][1].cpu().numpy(), own, rtol=0, atol=1e-5)
            s32, s16 = out["fp32"][0].double(), out["bf16"][0].double()
            pearson.append(float(torch.corrcoef(torch.stack([s32, s16]))[0, 1]))
            same.append(bool(s32.argmax() == s16.argmax()))
            action_diff.append(float((out["fp32"][1] - out["bf16"][1]).abs().max()))
        cfg = task.config
        row = {
            "states": len(states),
            "pearson_mean": float(np.mean(pearson)),
            "pearson_min": float(np.min(pearson)),
            "same_best": float(np.mean(same)),
            "first_action_max_abs_diff_mean": float(np.mean(action_diff)),
            "ms_fp32": statistics.median(ms["fp32"]),
            "ms_bf16": statistics.median(ms["bf16"]),
        }
        report[name] = row
        print(
            f"| {name} | {cfg.samples}, {cfg.horizon} | {row['states']} | {row['pearson_mean']:.4f} | {row['pearson_min']:.4f} | "
            f"{100 * row['same_best']:.0f}% | {row['first_action_max_abs_diff_mean']:.3f} | "
            f"{row['ms_fp32']:.0f} / {row['ms_bf16']:.0f} |",
            flush=True,
        )
    if args.json is not None:
        args.json.write_text(json.dumps(report, indent=1))


def demo(args: argparse.Namespace) -> None:
    from residual_mppi_gym.eval import jobs
    from residual_mppi_gym.eval.jobs import EvalSpec, episode_job
    from residual_mppi_gym.eval.methods import planner_config

    print(machine_line("cpu", f", {args.threads} thread(s)"))
    spec = EvalSpec("halfcheetah", samples=args.samples)
    seeds = range(args.seed0, args.seed0 + args.episodes)
    totals: dict[str, list[float]] = {}
    ms: dict[str, list[float]] = {}
    walls: dict[str, float] = {}
    for p in args.precisions.split(","):

        def config_with_precision(*a, p=p, **k):
            return dataclasses.replace(planner_config(*a, **k), precision=p)

        jobs.planner_config = config_with_precision  # the demo's own episode job, with this precision
        started = time.perf_counter()
        records = [episode_job(spec, "residual", seed, threads=args.threads) for seed in seeds]
        walls[p] = time.perf_counter() - started
        jobs.planner_config = planner_config
        totals[p] = [r["result"]["total"] for r in records]
        ms[p] = [r["result"]["planning_ms"] for r in records]
        print(f"  {p}: totals {[round(t, 1) for t in totals[p]]}", file=sys.stderr, flush=True)
    print(f"| precision | total (mean ± SE, n={args.episodes}) | per-seed totals | planning ms/step | wall s |")
    print("|---|---|---|---|---|")
    for p, values in totals.items():
        se = float(np.std(values, ddof=1) / np.sqrt(len(values))) if len(values) > 1 else float("nan")
        print(
            f"| {p} | {np.mean(values):.1f} ± {se:.1f} | {', '.join(f'{v:.1f}' for v in values)} | "
            f"{np.mean(ms[p]):.1f} | {walls[p]:.0f} |"
        )
    if "fp32" in totals and "bf16" in totals:
        fp32, bf16 = np.array(totals["fp32"]), np.array(totals["bf16"])
        se = float(np.std(fp32, ddof=1) / np.sqrt(len(fp32)))
        paired = bf16 - fp32
        print(
            f"bf16 − fp32: {paired.mean():+.1f} (paired SE {np.std(paired, ddof=1) / np.sqrt(len(paired)):.1f}); "
            f"fp32's SE {se:.1f}: within one SE: {abs(paired.mean()) <= se}"
        )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sub = parser.add_subparsers(dest="check", required=True)
    s = sub.add_parser("scores", help="S_k of bf16 vs fp32 on pipelines.fidelity's states")
    s.add_argument("--tasks", default="halfcheetah,ant")
    s.add_argument("--episodes", type=int, default=3)
    s.add_argument("--every", type=int, default=50)
    s.add_argument("--max-steps", type=int, default=None)
    s.add_argument("--threads", type=int, default=2)
    s.add_argument("--json", type=Path, default=None)
    d = sub.add_parser("demo", help="the make-demo cell, fp32 and bf16, same seeds")
    d.add_argument("--samples", type=int, default=1000)
    d.add_argument("--episodes", type=int, default=5)
    d.add_argument("--seed0", type=int, default=0)
    d.add_argument("--threads", type=int, default=1)
    d.add_argument("--precisions", default="fp32,bf16")
    args = parser.parse_args()
    scores(args) if args.check == "scores" else demo(args)


if __name__ == "__main__":
    main()
