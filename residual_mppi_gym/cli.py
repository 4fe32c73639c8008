"""``residual-mppi``: the command line.

==========================  ========================================================================
``demo``                    prior vs Residual-MPPI on HalfCheetah (``--task pendulum``: the quick one)
``evaluate``                the paper's Table 1 study of a task: resumable, serial or on Ray
``report DIR``              rebuild a run directory's tables and figures from its episode files
``pattern DIR...``          the paper's pattern (Residual-MPPI against each baseline, paired by seed)
``ablate``                  the paper's planning ablations: one hyperparameter varied, a figure
``train-prior``             train a prior (:mod:`residual_mppi_gym.pipelines.train_prior`)
``learn-dynamics``          learn a dynamics model (:mod:`residual_mppi_gym.pipelines.learn_dynamics`)
``tune``                    tune a task's planner (:mod:`residual_mppi_gym.tuning`)
``run BUNDLE``              replay a customization bundle
``upgrade PATH...``         rewrite your own files from before checksums, sealed (:mod:`residual_mppi_gym.eval.upgrade`)
==========================  ========================================================================

Bad input exits with status 2 and one line on stderr, ``residual-mppi COMMAND: error: ...``
(argparse's own errors print its usage line first), never a traceback: every numeric option has a
bounded type (:mod:`residual_mppi_gym.utils.cli_args`), folders are checked before the work
starts, ``K``·``T`` are checked against the memory available, and the env is built once from
``--env-kwargs`` first. Set ``RESIDUAL_MPPI_DEBUG=1`` to get the traceback instead (for developers).
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from residual_mppi_gym.utils import cli_args
from residual_mppi_gym.utils.cli_args import existing_dir, integer, integers, output_dir, real_range

if TYPE_CHECKING:
    from residual_mppi_gym.eval.harness import EvalConfig
    from residual_mppi_gym.eval.jobs import EvalSpec

USAGE = """usage: residual-mppi COMMAND [options]   (residual-mppi COMMAND --help for each)

commands:
  demo          customize the shipped HalfCheetah SAC prior; prints prior vs Residual-MPPI (a few minutes)
  evaluate      rerun the paper's Table 1 study for a task (resumable, --workers N on Ray)
  report DIR    rebuild a run directory's results.json, results.md and figures from its episodes
  pattern DIR...  Residual-MPPI against each baseline, paired by seed (docs/results.md's pattern table)
  ablate        vary one planning hyperparameter (the paper's ablations): JSON and a figure
  train-prior   train a prior with checkpoints and a manifest
  learn-dynamics  learn a dynamics model from a prior: collect with exploration noise, train, held-out errors
  tune          choose σ, λ, ω′ (and K, T under --budget-ms) by short episodes; prints an MPPIConfig(...) line
  run BUNDLE    replay a customization bundle (CustomizationBundle.save): its env, prior, model, config, add-on
  upgrade PATH...  rewrite your files from before checksums, sealed (a file without a checksum is refused)
"""

#: Per task: (episodes, K) of the demo, sized to a few minutes on a 2-core CPU.
DEMO_DEFAULTS: dict[str, tuple[int, int | None]] = {"halfcheetah": (5, 1000), "pendulum": (5, None)}


TASK_HELP = "a task preset: halfcheetah, halfcheetah-bc, hopper, swimmer, ant, racetrack, pointmaze or pendulum"


#: Episodes per method at most (``evaluate``, ``ablate``, ``run``).
MAX_EPISODES = 100_000
EPISODES_WHY = "each is a file of the run directory and minutes of planning; split a bigger study over runs"
#: Episodes per policy of ``demo`` at most.
MAX_DEMO_EPISODES = 1000
#: Ray workers at most.
WORKERS = integer(0, 4096, why="Ray tasks at a time")
#: Transitions and gradient steps of the few-shot preparation at most.
FEWSHOT_STEPS = integer(1, 10_000_000)


def _error(command: str, exc: BaseException) -> int:
    return cli_args.report_error(f"residual-mppi {command}", exc)


def _seed_list(text: str) -> tuple[int, ...]:
    """The argparse type of ``--seeds``: ``0,1`` or ``100-109``, each in 0..2**32-1."""
    from residual_mppi_gym.tuning.objective import parse_seeds

    try:
        return parse_seeds(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _task(name: str) -> Any:
    """The task ``--task`` names (a ``ValueError`` naming the flag and listing the tasks)."""
    from residual_mppi_gym.tasks import TASKS, get_task

    try:
        return get_task(name)
    except KeyError:
        raise ValueError(f"--task: expected one of {', '.join(sorted(TASKS))}, got {name!r}") from None


def _methods(flag: str, text: str) -> None:
    """Refuse unknown method names, naming ``flag``."""
    from residual_mppi_gym.eval.methods import parse_methods

    try:
        parse_methods(text)
    except (ValueError, KeyError) as exc:
        raise ValueError(f"{flag}: {exc.args[0] if exc.args else exc}") from None


def _existing_dir(name: str, text: str, what: str = "a run directory") -> None:
    """Refuse a positional ``name`` that is not an existing folder (a ``ValueError`` naming it and ``what`` it should be)."""
    if what == "a run directory" and not os.path.lexists(text):
        raise ValueError(f"{name}: {text} is not a run directory: it has no run.json (no such folder)")
    try:
        existing_dir(text)
    except argparse.ArgumentTypeError as exc:
        raise ValueError(f"{name}: {text} is not {what}: {exc}") from None


def _default_dir(flag: str, path: Path) -> Path:
    """``path`` (a default output folder) checked as :func:`~residual_mppi_gym.utils.cli_args.output_dir` checks ``flag``'s."""
    try:
        return Path(output_dir(str(path)))
    except argparse.ArgumentTypeError as exc:
        raise ValueError(f"{flag} (default {path}): {exc}") from None


def _check_ablation(base: EvalSpec, task: Any, axis: str, values: Sequence[Any]) -> None:
    """Each ablation value's spec is valid and its ``K``, ``T`` fit in memory; the env builds."""
    import dataclasses

    from residual_mppi_gym.eval.ablation import AXES

    field = AXES[axis][0]
    dims = _check_env(base, task, flag="--task")
    _check_memory(base, task, dims, flags="--samples")
    for value in values:
        if not math.isfinite(value):
            raise ValueError(f"--values: expected finite {axis} values, got {value}")
        try:
            spec = dataclasses.replace(base, **{field: value})
        except (ValueError, TypeError) as exc:
            raise ValueError(f"--values: {axis}={value!r} is not a valid value ({exc})") from None
        if field in ("samples", "horizon"):
            limit = cli_args.MAX_SAMPLES if field == "samples" else cli_args.MAX_HORIZON
            if value > limit:
                raise ValueError(f"--values: expected {axis} values in 1..{limit}, got {value}")
            _check_memory(spec, task, dims, flags=f"--values ({axis}={value})")


def _storage(url: str, flag: str = "--storage") -> str:
    """An Optuna storage URL; a SQLite file's folder must be writable."""
    scheme, sep, rest = url.partition("://")
    if not sep or not scheme:
        raise ValueError(f"{flag}: expected an Optuna storage URL such as sqlite:///runs/tune/study.db, got {url!r}")
    if scheme == "sqlite":
        path = rest[1:] if rest.startswith("/") else rest
        if path and path != ":memory:":
            try:
                cli_args.output_file(path)
            except argparse.ArgumentTypeError as exc:
                raise ValueError(f"{flag}: {exc}") from None
    return url


def _check_seed_range(seed0: int, episodes: int) -> None:
    last = seed0 + episodes - 1
    if last > cli_args.MAX_SEED:
        raise ValueError(
            f"--seed0/--episodes: expected seeds within 0..{cli_args.MAX_SEED} (NumPy's seeding range), got "
            f"seeds {seed0}..{last} — lower --seed0 or --episodes"
        )


def _check_env(spec: EvalSpec, task: Any, flag: str = "--env-kwargs") -> tuple[int, int]:
    """Build the run's env once (bad ``--env-kwargs`` fail now); its flat observation and action sizes."""
    import gymnasium as gym

    env = None
    try:
        env = spec.make_env(task)
        env.reset(seed=0)
        from residual_mppi_gym.utils.finite import require_finite_action

        # keywords of the wrong type fail here, not in every episode
        env.step(require_finite_action(env.action_space.sample(), "the env check's sampled action"))
        return gym.spaces.flatdim(env.observation_space), gym.spaces.flatdim(env.action_space)
    except (TypeError, ValueError, ArithmeticError, gym.error.Error) as exc:
        raise ValueError(
            f"{flag}: expected gym.make keywords {task.env_id} accepts, got {spec.env_kwargs!r} "
            f"({type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''})"
        ) from None
    finally:
        if env is not None:
            env.close()


def _check_memory(spec: EvalSpec, task: Any, dims: tuple[int, int], flags: str = "--samples/--horizon") -> None:
    """Refuse a ``K``, ``T`` (the task's with ``spec``'s overrides) that cannot fit in memory."""
    from residual_mppi_gym.eval.methods import METHODS, planner_config

    config = planner_config(task, METHODS["residual"], **spec.planner_overrides)
    cli_args.check_planning_memory(config.samples, config.horizon, *dims, flags=flags)


def demo_command(argv: Sequence[str] | None = None) -> int:
    """Prior vs Residual-MPPI on one task, in-process; prints a Markdown table."""
    import torch
    from tqdm.auto import tqdm

    from residual_mppi_gym.eval.jobs import EvalSpec, episode_job
    from residual_mppi_gym.eval.methods import METHODS, planner_config
    from residual_mppi_gym.eval.report import markdown_table, summarize
    from residual_mppi_gym.nn.scope import PRECISIONS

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
    parser.add_argument("--precision", choices=PRECISIONS, default=None, help="network forwards (default: the task's, fp32)")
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
        f"λ={config.temperature:g}, ω′={config.prior_weight:g}; prior: {task.prior}"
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
    from residual_mppi_gym.nn.scope import PRECISIONS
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
    parser.add_argument("--precision", choices=PRECISIONS, default=None, help="network forwards (default: the task's, fp32)")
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


def run_command(argv: Sequence[str] | None = None) -> int:
    """Replay a customization bundle: its env, prior, model, config and add-on, for N episodes."""
    import numpy as np

    from residual_mppi_gym.bundle import CustomizationBundle
    from residual_mppi_gym.errors import CorruptFileError, SpaceMismatchError, UntrustedFileError
    from residual_mppi_gym.eval.episodes import run_episode

    parser = argparse.ArgumentParser(prog="residual-mppi run", description=run_command.__doc__)
    parser.add_argument("bundle", help="a folder written by CustomizationBundle.save")
    parser.add_argument("--episodes", type=integer(1, MAX_EPISODES, why=EPISODES_WHY), default=5, help="episodes (default: 5)")
    parser.add_argument("--seed0", type=cli_args.seed, default=0, help="first reset seed (default: 0)")
    parser.add_argument(
        "--trusted",
        action="store_true",
        help="the bundle is yours: allow rewards and models the package has not registered, any env id, "
        "SB3's unpickling loader (each can run code)",
    )
    parser.add_argument("--video", type=output_dir, default=None, metavar="DIR", help="record the first episode as an MP4 in DIR")
    args = parser.parse_args(argv)
    try:
        if args.episodes < 1:
            raise ValueError(f"--episodes must be >= 1, got {args.episodes}")
        _check_seed_range(args.seed0, args.episodes)
        _existing_dir("BUNDLE", args.bundle, "a bundle")
        bundle = CustomizationBundle.load(args.bundle, trusted=args.trusted)
    except (ValueError, FileNotFoundError, CorruptFileError, UntrustedFileError, SpaceMismatchError) as exc:
        return _error("run", exc)
    config = bundle.policy.planner.config
    addon_ref = f"{bundle.addon.target} {bundle.addon.kwargs or ''}"
    print(f"bundle {args.bundle}: {bundle.env_id} {bundle.env_kwargs or ''}; add-on {addon_ref}")
    print(f"planner: K={config.samples}, T={config.horizon}, λ={config.temperature:g}, ω′={config.prior_weight:g}")
    space = bundle.policy.action_space
    center = ((space.low + space.high) / 2).astype(space.dtype)  # only recorded: the wrapper plans its own action
    addon: Any = bundle.policy.addon_reward
    results = []
    for i, seed in enumerate(range(args.seed0, args.seed0 + args.episodes)):
        if i == 0 and args.video is not None:
            from gymnasium.wrappers import RecordVideo

            from residual_mppi_gym.eval.video import offscreen_rendering, require_video

            require_video()
            offscreen_rendering()
            env: Any = RecordVideo(bundle.make_customized_env(render_mode="rgb_array"), args.video, name_prefix="bundle",
                                   episode_trigger=lambda _: True, disable_logger=True)  # fmt: skip
        else:
            env = bundle.make_customized_env()
        try:
            # the add-on as the wrapper scored it on the executed transition (Box and Dict observations alike)
            reported = lambda obs, action, next_obs, info: float(info["addon_reward"])  # noqa: E731
            results.append(run_episode(env, lambda obs: center, addon, seed=seed, step_addon=reported))
        finally:
            env.close()
    for name in ("basic", "addon", "planning_ms"):
        values = np.array([getattr(r, name) for r in results])
        label = {"basic": "basic return", "addon": "add-on return", "planning_ms": "ms per step"}[name]
        print(f"{label:>14}: {values.mean():.2f} ± {values.std():.2f}")
    print(f"{args.episodes} episodes, seeds {args.seed0}..{args.seed0 + args.episodes - 1}")
    return 0


def _train_prior(argv: Sequence[str]) -> int:
    from residual_mppi_gym.pipelines.train_prior import main as train_main

    train_main(argv, prog="residual-mppi train-prior")
    return 0


def _learn_dynamics(argv: Sequence[str]) -> int:
    from residual_mppi_gym.pipelines.learn_dynamics import main as learn_main

    return learn_main(argv)


def upgrade_command(argv: Sequence[str] | None = None) -> int:
    """Rewrite files written before checksums, sealed (on your word that they are yours); verify the rest."""
    from residual_mppi_gym.eval.upgrade import SEALED, VERIFIED
    from residual_mppi_gym.eval.upgrade import upgrade as upgrade_paths

    parser = argparse.ArgumentParser(
        prog="residual-mppi upgrade",
        description=upgrade_command.__doc__,
        epilog="A file without a checksum is refused everywhere (it may be an old file, or one whose checksum entry "
        "was damaged). Upgrade only files you made: this reads them unverified and writes them back sealed.",
    )
    parser.add_argument("paths", nargs="+", metavar="PATH", help="files or folders (walked) of run dirs, models, datasets")
    args = parser.parse_args(argv)
    try:
        done = upgrade_paths(args.paths)
    except FileNotFoundError as exc:
        return _error("upgrade", exc)
    for path in done[SEALED]:
        print(f"sealed    {path}")
    for entry in done["corrupt"]:
        print(f"corrupt   {entry}", file=sys.stderr)
    print(f"{len(done[SEALED])} sealed, {len(done[VERIFIED])} already sealed and verified, {len(done['skipped'])} skipped "
          f"(not a file this package writes), {len(done['corrupt'])} corrupt (left as they are)")  # fmt: skip
    return 1 if done["corrupt"] else 0


COMMANDS = {
    "demo": demo_command,
    "evaluate": evaluate_command,
    "report": report_command,
    "pattern": pattern_command,
    "ablate": ablate_command,
    "train-prior": _train_prior,
    "learn-dynamics": _learn_dynamics,
    "tune": tune_command,
    "run": run_command,
    "upgrade": upgrade_command,
}


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``residual-mppi``."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] in ("-h", "--help"):
        print(USAGE)
        return 0
    if not argv or argv[0] not in COMMANDS:
        if argv:
            print(f"residual-mppi: error: expected a command ({', '.join(COMMANDS)}), got {argv[0]!r}", file=sys.stderr)
        print(USAGE, file=sys.stderr)
        return 2
    command = argv[0]
    try:
        return COMMANDS[command](argv[1:]) or 0
    except cli_args.user_errors() as exc:  # bad input found inside a command: one line, not a traceback
        return _error(command, exc)


if __name__ == "__main__":
    sys.exit(main())
