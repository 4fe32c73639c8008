"""What the ``residual-mppi`` commands share: option bounds, task and method names, the checks before the work, the error line."""

from __future__ import annotations

import argparse
import contextlib
import math
import os
import sys
import warnings
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from residual_mppi_gym.utils import cli_args
from residual_mppi_gym.utils.cli_args import existing_dir, integer, output_dir

if TYPE_CHECKING:
    from residual_mppi_gym.eval.jobs import EvalSpec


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


def add_precision_option(parser: argparse.ArgumentParser, recorded: str) -> None:
    """``--precision`` of a command that plans: fp32, bf16 or auto; ``recorded`` says where the resolved one is named."""
    from residual_mppi_gym.nn.scope import AUTO, PRECISIONS

    parser.add_argument(
        "--precision",
        choices=(*PRECISIONS, AUTO),
        default=None,
        help=f"network forwards: fp32, bf16, or auto (bf16 where the hardware has bfloat16 matrix units, else fp32; "
        f"{recorded}) (default: the task's, fp32)",
    )


def _error(command: str, exc: BaseException) -> int:
    return cli_args.report_error(f"residual-mppi {command}", exc)


@contextlib.contextmanager
def warnings_in_flags(prog: str, words: Callable[[str], str] = cli_args.cli_words) -> Iterator[None]:
    """The package's warnings raised inside, each printed when raised as ``PROG: warning: ...`` in flags.

    A ``ResidualMPPIWarning`` goes to stderr in command-line words (``words``), at once (a long run's warning is seen
    while it runs); other warnings are shown as Python shows them. Python's filters still apply.
    """
    from residual_mppi_gym.errors import ResidualMPPIWarning

    shown = warnings.showwarning

    def show(message: Warning | str, category: type[Warning], filename: str, lineno: int, file: Any = None,
             line: str | None = None) -> None:  # fmt: skip
        if issubclass(category, ResidualMPPIWarning):
            print(f"{prog}: warning: {words(str(message))}", file=sys.stderr)
        else:
            shown(message, category, filename, lineno, file, line)

    with warnings.catch_warnings():
        warnings.showwarning = show
        yield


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
