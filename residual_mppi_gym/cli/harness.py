"""``residual-mppi demo | evaluate | report | pattern | ablate``: the harness's commands (:mod:`residual_mppi_gym.eval`)."""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

from residual_mppi_gym.utils import cli_args
from residual_mppi_gym.utils.cli_args import integer, output_dir

if TYPE_CHECKING:
    from residual_mppi_gym.eval.harness import EvalConfig
    from residual_mppi_gym.eval.jobs import EvalSpec

from residual_mppi_gym.cli.common import (
    DEMO_DEFAULTS,
    EPISODES_WHY,
    FEWSHOT_STEPS,
    MAX_DEMO_EPISODES,
    MAX_EPISODES,
    TASK_HELP,
    WORKERS,
    _check_ablation,
    _check_env,
    _check_memory,
    _check_seed_range,
    _default_dir,
    _error,
    _existing_dir,
    _methods,
    _task,
    add_precision_option,
)


def demo_command(argv: Sequence[str] | None = None) -> int:
    """Prior vs Residual-MPPI on one task, in-process; prints a Markdown table."""
    import torch
    from tqdm.auto import tqdm

    from residual_mppi_gym.eval.jobs import EvalSpec, episode_job
    from residual_mppi_gym.eval.methods import METHODS, planner_config
    from residual_mppi_gym.eval.report import summarize
    from residual_mppi_gym.eval.tables import markdown_table
    from residual_mppi_gym.nn.scope import resolve_precision

    parser = argparse.ArgumentParser(prog="residual-mppi demo", description=demo_command.__doc__)
    parser.add_argument("--task", default="halfcheetah", help="a task with a shipped prior and model (default: halfcheetah)")
    parser.add_argument("--episodes", type=integer(1, MAX_DEMO_EPISODES), default=None, help="episodes per policy (default: 5)")
    parser.add_argument("--samples", type=cli_args.samples, default=None, help="K (default: 1000; pendulum: the task's 256)")
    parser.add_argument("--horizon", type=cli_args.horizon, default=None, help="T (default: the task's)")
    parser.add_argument(
        "--max-steps", type=cli_args.episode_steps, default=None, help="episode length limit (default: the env's)"
    )
    parser.add_argument("--seed0", type=cli_args.seed, default=0, help="first reset seed")
    parser.add_argument("--threads", type=cli_args.threads, default=1, help="torch threads")
    add_precision_option(parser, "the planning line names what it resolved to")
    parser.add_argument(
        "--video", type=output_dir, default=None, metavar="DIR", help="record each policy's first episode as an MP4 in DIR"
    )
    args = parser.parse_args(argv)
    try:
        task = _task(args.task)
        episodes, samples = DEMO_DEFAULTS.get(task.name, (3, None))
        episodes = args.episodes if args.episodes is not None else episodes
        samples = args.samples if args.samples is not None else samples
        spec = EvalSpec(task.name, samples=samples, horizon=args.horizon, max_steps=args.max_steps, precision=args.precision)
        config = planner_config(task, METHODS["residual"], **spec.planner_overrides)
        if episodes < 1:
            raise ValueError(f"--episodes must be >= 1, got {episodes}")
        _check_seed_range(args.seed0, episodes)
        _check_memory(spec, task, _check_env(spec, task, flag="--task"))
    except (ValueError, KeyError) as exc:
        return _error("demo", exc)
    previous = torch.get_num_threads()
    print(f"task: {task.name} ({task.env_id}) — {task.description}")
    sigma = config.noise_std if isinstance(config.noise_std, float) else config.noise_std[0]  # a tuple once validated
    print(
        f"planner: Residual-MPPI with K={config.samples} samples, T={config.horizon}, σ={sigma:.3g}, "
        f"λ={config.temperature:g}, ω′={config.prior_weight:g}, "
        f"precision {resolve_precision(config.precision, torch.device(config.device))}; prior: {task.prior}"
    )
    started = time.time()
    seeds = range(args.seed0, args.seed0 + episodes)
    episodes_by_method: dict[str, list[dict]] = {"prior": [], "residual": []}
    try:
        with tqdm(total=2 * episodes, desc="demo", unit="episode", leave=False) as bar:
            for method, records in episodes_by_method.items():
                for seed in seeds:
                    video = args.video if args.video is not None and seed == seeds[0] else None
                    records.append(episode_job(spec, method, seed, threads=args.threads, video_folder=video))
                    bar.set_postfix_str(f"{method}/{seed} total {records[-1]['result']['total']:.1f}")
                    bar.update(1)
    except (FileNotFoundError, ImportError) as exc:
        return _error("demo", exc)
    finally:
        torch.set_num_threads(previous)
    metric_name = task.metric[0] if task.metric else "metric"
    columns = ("total", "basic", "addon", "metric", "planning_ms")
    labels = {"prior": "prior", "residual": "residual-mppi"}
    print(markdown_table(summarize(episodes_by_method), metric_name, columns=columns, labels=labels, n=False))
    print(
        f"{episodes} episodes each (seeds {seeds[0]}..{seeds[-1]}), K={config.samples}, "
        f"{args.threads} torch thread(s), {time.time() - started:.0f} s"
    )
    if args.video is not None:
        print(f"videos of seed {seeds[0]}: {', '.join(sorted(p.name for p in Path(args.video).glob('*.mp4')))} in {args.video}")
    return 0


def evaluate_command(argv: Sequence[str] | None = None) -> int:
    """Run the paper's Table 1 study for one task: every (method, seed) episode, resumable, then the report."""
    from residual_mppi_gym.errors import UntrustedFileError
    from residual_mppi_gym.eval.harness import ORDERS, EvalConfig, evaluate, failed_summary
    from residual_mppi_gym.eval.jobs import EvalSpec, FewShotConfig
    from residual_mppi_gym.eval.methods import DYNAMICS_CHOICES, METHODS, TABLE1
    from residual_mppi_gym.utils.pipeline import json_object

    parser = argparse.ArgumentParser(
        prog="residual-mppi evaluate",
        description=evaluate_command.__doc__,
        epilog="methods: " + "; ".join(f"{m.name}: {m.description}" for m in METHODS.values()),
    )
    parser.add_argument("--task", required=True, help=TASK_HELP)
    parser.add_argument("--methods", default=",".join(TABLE1), help=f"comma-separated (default: {','.join(TABLE1)})")
    parser.add_argument(
        "--episodes", type=integer(1, MAX_EPISODES, why=EPISODES_WHY), default=10, help="episodes per method (default: 10)"
    )
    parser.add_argument(
        "--seed0", type=cli_args.seed, default=0, help="first reset seed; seeds seed0..seed0+episodes-1 (default: 0)"
    )
    parser.add_argument(
        "--order",
        choices=ORDERS,
        default="method",
        help="method: every seed of a method, then the next method (default); seed: every method of a seed, then the next "
        "seed, so a run stopped part-way has whole paired seeds",
    )
    parser.add_argument("--samples", type=cli_args.samples, default=None, help="K instead of the task's")
    parser.add_argument("--horizon", type=cli_args.horizon, default=None, help="T instead of the task's")
    parser.add_argument("--temperature", type=cli_args.positive, default=None, help="λ instead of the task's")
    parser.add_argument(
        "--noise-std", type=cli_args.positive, default=None, help="σ instead of the task's (every action dimension)"
    )
    parser.add_argument("--prior-weight", type=cli_args.positive, default=None, help="ω′ instead of the task's")
    parser.add_argument(
        "--max-steps",
        type=cli_args.episode_steps,
        default=None,
        help="episode length limit (default: the env's, 1000 for MuJoCo)",
    )
    parser.add_argument("--dynamics", choices=DYNAMICS_CHOICES, default="learned", help="planning model (default: learned)")
    parser.add_argument(
        "--model",
        default=None,
        metavar="NAME|FILE",
        help="plan with this learned model instead of the task's: a shipped one's name (hopper_ens5) or a model file",
    )
    parser.add_argument(
        "--env-kwargs",
        type=json_object,
        default={},
        help='JSON gym.make keywords over the task\'s, a shifted simulator (\'{"vehicle": "dynamical"}\'); same prior and model',
    )
    parser.add_argument("--workers", type=WORKERS, default=0, help="Ray workers (0: serially in this process; default)")
    parser.add_argument("--address", default=None, help="join an existing Ray cluster at this address instead")
    parser.add_argument(
        "--out", type=output_dir, default=None, help="run directory (default: runs/table1/<task>-K<K>-T<T>-<dynamics>)"
    )
    parser.add_argument("--threads", type=cli_args.threads, default=1, help="torch threads with --workers 0 (Ray workers use 1)")
    parser.add_argument("--fewshot-collect-steps", type=FEWSHOT_STEPS, default=3000, help="residual-fewshot: prior transitions")
    parser.add_argument(
        "--fewshot-episodes", type=integer(1, 1000), default=3, help="residual-fewshot: planner episodes, each fine-tuned on"
    )
    parser.add_argument(
        "--fewshot-train-steps", type=FEWSHOT_STEPS, default=300, help="residual-fewshot: gradient steps per round"
    )
    add_precision_option(parser, "run.json records what it resolved to")
    parser.add_argument(
        "--tensorboard",
        type=output_dir,
        default=None,
        metavar="DIR",
        help="then write every episode as TensorBoard scalars, DIR/<method>/",
    )
    parser.add_argument(
        "--video",
        type=output_dir,
        default=None,
        metavar="DIR",
        help="then record the first seed's episode of each method as an MP4 in DIR (one more episode per method, in-process)",
    )
    parser.add_argument(
        "--rl-baseline",
        action="append",
        default=[],
        metavar="METHOD=DIR[@STEPS]",
        help="the run folder (or its checkpoint of STEPS steps) of residual-sac, residual-sac-long or fulltask-sac (repeatable)",
    )
    parser.add_argument("--trusted", action="store_true", help="the --rl-baseline folders are yours: SB3's loader unpickles")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    args = parser.parse_args(argv)
    try:
        task = _task(args.task)
        if "max_episode_steps" in args.env_kwargs:
            raise ValueError(
                f"--env-kwargs: expected gym.make keywords but max_episode_steps, got {args.env_kwargs} — "
                "set the episode length with --max-steps"
            )
        rl_baselines = dict(_method_folder(text) for text in args.rl_baseline)
        fewshot = FewShotConfig(args.fewshot_collect_steps, args.fewshot_episodes, args.fewshot_train_steps)
        spec = EvalSpec(
            args.task,
            args.samples,
            args.horizon,
            args.max_steps,
            args.dynamics,
            fewshot,
            temperature=args.temperature,
            noise_std=args.noise_std,
            prior_weight=args.prior_weight,
            env_kwargs=args.env_kwargs,
            precision=args.precision,
            rl_baselines=rl_baselines,
            trusted=args.trusted,
            model=args.model,
        )
        _methods("--methods", args.methods)
        _check_seed_range(args.seed0, args.episodes)
        config = EvalConfig(spec, args.methods, args.episodes, args.seed0, order=args.order)
        _check_memory(spec, task, _check_env(spec, task))
        out = Path(args.out) if args.out else _default_dir("--out", default_out(spec))
        print(f"run directory: {out}")
        outcome = evaluate(
            config, out, workers=args.workers, address=args.address, threads=args.threads, progress=not args.no_progress
        )
    except (ValueError, KeyError, FileNotFoundError, ImportError, UntrustedFileError) as exc:
        return _error("evaluate", exc)
    except KeyboardInterrupt:
        print("\ninterrupted: finished episodes are kept; rerun the same command to resume", file=sys.stderr)
        return 130
    print(f"episodes run now: {len(outcome.ran)}, already there: {len(outcome.skipped)}")
    print((out / "results.md").read_text())
    try:
        _evaluate_extras(args, spec, config, out)
    except (ImportError, ValueError) as exc:
        return _error("evaluate", exc)
    if outcome.failed:
        print(
            f"jobs failed: {len(outcome.failed)} (rerun the same command to retry them)\n{failed_summary(outcome.failed)}",
            file=sys.stderr,
        )
        return 1
    return 0


def _method_folder(text: str) -> tuple[str, str]:
    """``"residual-sac=DIR[@STEPS]"`` -> ``("residual-sac", "DIR[@STEPS]")``.

    Raises:
        ValueError: no ``=``.
    """
    from residual_mppi_gym.eval.methods import RL_BASELINES
    from residual_mppi_gym.eval.rl_baselines import model_file, parse_reference

    name, sep, folder = text.partition("=")
    if not sep or not name or not folder:
        raise ValueError(f"--rl-baseline expects METHOD=DIR[@STEPS] (e.g. residual-sac=runs/rl/halfcheetah), got {text!r}")
    name = name.strip()
    if name not in RL_BASELINES:
        raise ValueError(f"--rl-baseline: expected METHOD one of {', '.join(RL_BASELINES)}, got {name!r}")
    try:
        model_file(*parse_reference(folder))
    except (ValueError, FileNotFoundError) as exc:
        raise ValueError(f"--rl-baseline {name}: {exc}") from None
    return name, folder


def _evaluate_extras(args: argparse.Namespace, spec: EvalSpec, config: EvalConfig, out: Path) -> None:
    """``evaluate``'s ``--tensorboard`` and ``--video`` after the run."""
    from residual_mppi_gym.eval.jobs import episode_job

    if args.tensorboard is not None:
        from residual_mppi_gym.eval.tensorboard import write_run_tensorboard

        written = write_run_tensorboard(out, args.tensorboard)
        print(f"TensorBoard: {sum(written.values())} episodes of {len(written)} methods in {args.tensorboard}")
    if args.video is not None:
        methods = [m for m in config.methods if m != "residual-fewshot"]  # its model is the run's fine-tuned one
        for method in methods:
            episode_job(spec, method, args.seed0, threads=args.threads, video_folder=args.video)
        skipped = " (residual-fewshot not recorded: its model is made by the run's fine-tuning)" * (
            "residual-fewshot" in config.methods
        )
        print(f"videos of seed {args.seed0} for {', '.join(methods)} in {args.video}{skipped}")


def default_out(spec: EvalSpec) -> Path:
    """``runs/table1/<task>-K<K>-T<T>-<dynamics>[-steps<M>]`` for an :class:`~residual_mppi_gym.eval.jobs.EvalSpec`."""
    from residual_mppi_gym.eval.jobs import model_label
    from residual_mppi_gym.eval.methods import METHODS, planner_config
    from residual_mppi_gym.tasks import get_task

    task = get_task(spec.task)
    cfg = planner_config(task, METHODS["residual"], **spec.planner_overrides)
    name = f"{task.name}-K{cfg.samples}-T{cfg.horizon}-{spec.dynamics}"
    for key, short in (("temperature", "lam"), ("noise_std", "sigma"), ("prior_weight", "w")):
        if getattr(spec, key) is not None:
            name += f"-{short}{getattr(spec, key):g}"
    if spec.max_steps is not None:
        name += f"-steps{spec.max_steps}"
    if spec.model is not None:
        name += f"-model_{model_label(spec.model)}".replace(" ", "")
    for key, value in sorted(spec.env_kwargs.items()):
        name += f"-{key}{value}".replace("/", "_").replace(" ", "")
    return Path("runs") / "table1" / name


def report_command(argv: Sequence[str] | None = None) -> int:
    """Rebuild results.json, results.md and the figures of a run directory from its episode files."""
    from residual_mppi_gym.eval.report import write_report

    parser = argparse.ArgumentParser(prog="residual-mppi report", description=report_command.__doc__)
    parser.add_argument("out", help="the run directory (made by `residual-mppi evaluate`)")
    parser.add_argument("--no-figures", action="store_true", help="tables only")
    args = parser.parse_args(argv)
    out = Path(args.out)
    try:
        _existing_dir("DIR", args.out)
        write_report(out, figures=not args.no_figures)
    except (FileNotFoundError, ValueError) as exc:
        return _error("report", exc)
    print((out / "results.md").read_text())
    return 0


def pattern_command(argv: Sequence[str] | None = None) -> int:
    """Print the pattern table (Residual-MPPI against each baseline, paired by seed) of run directories."""
    from residual_mppi_gym.eval.pattern import main as pattern_main

    try:
        for text in argv or ():
            if not text.startswith("-"):
                _existing_dir("DIR", text)
        return pattern_main(argv)
    except (FileNotFoundError, ValueError) as exc:
        return _error("pattern", exc)


def ablate_command(argv: Sequence[str] | None = None) -> int:
    """The paper's planning ablation: one hyperparameter varied, Guided- vs Residual-MPPI; a JSON and a figure."""
    from residual_mppi_gym.eval.ablation import AXES, parse_values, run_ablation
    from residual_mppi_gym.eval.jobs import EvalSpec

    parser = argparse.ArgumentParser(prog="residual-mppi ablate", description=ablate_command.__doc__)
    parser.add_argument("--task", required=True, help=TASK_HELP)
    parser.add_argument("--axis", required=True, choices=list(AXES), help="the hyperparameter to vary")
    parser.add_argument("--values", required=True, help="comma-separated values of the axis")
    parser.add_argument("--methods", default="guided,residual", help="comma-separated (default: guided,residual)")
    parser.add_argument(
        "--episodes",
        type=integer(1, MAX_EPISODES, why=EPISODES_WHY),
        default=3,
        help="episodes per method and value (default: 3)",
    )
    parser.add_argument("--seed0", type=cli_args.seed, default=0, help="first reset seed")
    parser.add_argument("--samples", type=cli_args.samples, default=None, help="K of the other runs instead of the task's")
    parser.add_argument("--max-steps", type=cli_args.episode_steps, default=None, help="episode length limit")
    parser.add_argument("--dynamics", choices=("learned", "simulator"), default="learned")
    parser.add_argument("--workers", type=WORKERS, default=0, help="Ray workers (0: in this process)")
    parser.add_argument("--address", default=None)
    parser.add_argument("--threads", type=cli_args.threads, default=1, help="torch threads")
    parser.add_argument("--out", type=output_dir, default=None, help="default: runs/ablation/<task>-<axis>")
    args = parser.parse_args(argv)
    try:
        task = _task(args.task)
        try:
            values = parse_values(args.axis, args.values)
        except ValueError as exc:
            raise ValueError(f"--values: {exc}") from None
        base = EvalSpec(args.task, samples=args.samples, max_steps=args.max_steps, dynamics=args.dynamics)
        _methods("--methods", args.methods)
        _check_seed_range(args.seed0, args.episodes)
        _check_ablation(base, task, args.axis, values)
        out = Path(args.out) if args.out else Path("runs") / "ablation" / f"{args.task}-{args.axis}"
        print(f"ablation folder: {out}")
        summary = run_ablation(
            base,
            args.axis,
            values,
            out,
            methods=args.methods.split(","),
            episodes=args.episodes,
            seed0=args.seed0,
            workers=args.workers,
            address=args.address,
            threads=args.threads,
        )
    except (ValueError, KeyError, FileNotFoundError, ImportError, RuntimeError) as exc:
        return _error("ablate", exc)
    for method, fields in summary["results"].items():
        cells = ", ".join(f"{v:g}: {s['mean']:.1f} ± {s['std']:.1f}" for v, s in zip(summary["values"], fields["total"]))
        print(f"{method:<10} total by {summary['label']}: {cells}")
    print(f"figure: {out / (args.axis + '.png')}")
    return 0
