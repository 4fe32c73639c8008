"""``residual-mppi tune``: choose a task's planning row by short episodes (:mod:`residual_mppi_gym.tuning`)."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from typing import TYPE_CHECKING

from residual_mppi_gym.utils import cli_args
from residual_mppi_gym.utils.cli_args import integer, integers, real_range

if TYPE_CHECKING:
    pass

from residual_mppi_gym.cli.common import TASK_HELP, _check_env, _error, _seed_list, _storage, _task


def tune_command(argv: Sequence[str] | None = None) -> int:
    """Tune a task's planner: σ, λ, ω′ and, under --budget-ms, K and T, on short episodes (an Optuna study)."""
    import dataclasses

    import torch

    from residual_mppi_gym.eval.jobs import EvalSpec
    from residual_mppi_gym.tuning import SearchSpace, compare_configs, parse_config_line, tune_config

    parser = argparse.ArgumentParser(prog="residual-mppi tune", description=tune_command.__doc__)
    parser.add_argument("--task", required=True, help=TASK_HELP)
    parser.add_argument(
        "--trials", type=integer(1, 100_000), default=20, help="finished trials the study should hold (default: 20)"
    )
    parser.add_argument(
        "--episode-steps", type=cli_args.episode_steps, default=200, help="length of each tuning episode (default: 200)"
    )
    parser.add_argument(
        "--seeds", type=_seed_list, default="0,1", help="reset seeds of every trial, e.g. 0,1 or 0-3 (default: 0,1)"
    )
    parser.add_argument(
        "--budget-ms", type=cli_args.positive, default=None, help="per-step planning budget, measured here; searches K, T"
    )
    parser.add_argument(
        "--samples",
        type=integers(1, cli_args.MAX_SAMPLES),
        default=None,
        help="choices of K under a budget (default: 64,...,4096)",
    )
    parser.add_argument(
        "--horizons",
        type=integers(1, cli_args.MAX_HORIZON),
        default=None,
        help="choices of T under a budget (default: 1,2,3,5,8,10,15)",
    )
    ranges = (("noise-std", "0.01..1 × the action half-width"), ("temperature", "1e-6,10"), ("prior-weight", "1e-8,10"))
    for name, default in ranges:
        parser.add_argument(
            f"--{name}-range", type=real_range(0.0), default=None, help=f"LOW,HIGH, log-uniform (default: {default})"
        )
    parser.add_argument("--base", default=None, help="the hand-picked row, an 'MPPIConfig(...)' line (default: the task's)")
    parser.add_argument(
        "--base-samples", type=cli_args.samples, default=None, help="K of the hand-picked row instead (e.g. capped)"
    )
    parser.add_argument("--objective", choices=("auto", "total", "tradeoff"), default="auto", help="default: auto")
    parser.add_argument(
        "--loglik-weight", type=cli_args.non_negative, default=1.0, help="ω_trade of the tradeoff objective (default: 1)"
    )
    parser.add_argument("--storage", default=None, help="Optuna storage URL (default: sqlite:///runs/tune/<task>.db)")
    parser.add_argument("--study-name", default=None, help="default: the task and a digest of the settings")
    parser.add_argument("--seed", type=cli_args.seed, default=0, help="the TPE sampler's seed (default: 0)")
    parser.add_argument(
        "--holdout-seeds", type=_seed_list, default=None, help="then compare prior, hand-picked and tuned on these seeds"
    )
    parser.add_argument(
        "--holdout-steps", type=cli_args.episode_steps, default=None, help="comparison episode length (default: --episode-steps)"
    )
    parser.add_argument(
        "--threads", type=cli_args.threads, default=1, help="torch threads (the budget is measured with them; default: 1)"
    )
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    args = parser.parse_args(argv)
    previous = torch.get_num_threads()
    try:
        task = _task(args.task)
        try:
            base = parse_config_line(args.base) if args.base else task.config
        except (ValueError, TypeError) as exc:
            raise ValueError(f"--base: {exc}") from None
        if args.base_samples is not None:
            base = dataclasses.replace(base, samples=args.base_samples)
        fields = ("samples", "horizons", "noise_std_range", "temperature_range", "prior_weight_range")
        overrides = {k.removesuffix("_range"): getattr(args, k) for k in fields if getattr(args, k) is not None}
        search_space = SearchSpace(**overrides)
        dims = _check_env(EvalSpec(task.name), task, flag="--task")
        cli_args.check_planning_memory(base.samples, base.horizon, *dims, flags="--base/--base-samples")
        if args.budget_ms is not None:
            most = (max(search_space.samples), max(search_space.horizons))
            cli_args.check_planning_memory(*most, *dims, flags="--samples/--horizons")
        storage = _storage(args.storage if args.storage is not None else f"sqlite:///runs/tune/{task.name}.db")
        if args.threads > 0:
            torch.set_num_threads(args.threads)
        result = tune_config(
            task,
            base_config=base,
            objective=args.objective,
            loglik_weight=args.loglik_weight,
            budget_ms=args.budget_ms,
            trials=args.trials,
            episode_steps=args.episode_steps,
            seeds=args.seeds,
            storage=storage,
            study_name=args.study_name,
            seed=args.seed,
            search_space=search_space,
            progress=not args.no_progress,
        )
        print(f"task: {task.name}; objective: {result.objective}")
        print(f"study {result.study_name!r} in {storage}; seeds {list(result.seeds)}, {result.episode_steps}-step episodes")
        if result.budget_ms is not None:
            print(f"budget: {result.budget_ms:g} ms per planning step on this machine ({torch.get_num_threads()} torch threads)")
        print(result.table())
        hand = "over budget" if result.hand_picked_value is None else f"{result.hand_picked_value:.4g}"
        print(f"prior alone: {result.prior_value:.4g}; hand-picked (*): {hand}; best: {result.value:.4g}")
        print("best config:")
        print(result.config_line())
        if args.holdout_seeds:
            same = result.config == base  # the hand-picked row won: one row for both
            comparison = compare_configs(
                task,
                {"hand-picked = tuned": base} if same else {"hand-picked": base, "tuned": result.config},
                seeds=args.holdout_seeds,
                episode_steps=args.holdout_steps or args.episode_steps,
                objective=args.objective,
                loglik_weight=args.loglik_weight,
                progress=not args.no_progress,
            )
            print(f"held-out seeds {list(comparison.seeds)}, {comparison.episode_steps}-step episodes (mean ± SE):")
            print(comparison.table())
    except (ValueError, KeyError, FileNotFoundError, ImportError, RuntimeError) as exc:
        return _error("tune", exc)
    except KeyboardInterrupt:
        print("\ninterrupted: finished trials are kept in the storage; rerun the same command to resume", file=sys.stderr)
        return 130
    finally:
        torch.set_num_threads(previous)
    return 0
