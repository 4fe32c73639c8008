"""The Table 1 harness: every ``(method, seed)`` episode of a task, resumable, serial or on Ray.

    residual-mppi evaluate --task halfcheetah --methods prior,greedy,full,guided,valued,residual --episodes 10 --workers 2

A run directory holds::

    run.json                          what the run is (task, K, T, dynamics, models' hashes, versions)
    episodes/<method>/<seed>.json     one finished episode: EpisodeResult fields and the per-step trace
    fewshot/                          the few-shot preparation's stages (residual-fewshot only)
    fewshot_model.pt                  its fine-tuned model
    results.json  results.md  *.png   the report (:mod:`residual_mppi_gym.eval.report`)

Every file is written atomically by the driver as soon as its job finishes, so an
interrupted run loses only unfinished episodes, and rerunning the same command resumes. A
directory made with another configuration is refused with the differences spelled out.

Jobs (:mod:`residual_mppi_gym.eval.jobs`) run in-process (``workers=0``) or as Ray tasks on a
local Ray started here (``workers=N``) or on an existing cluster (``address=...``).

This module is the run itself (:class:`EvalConfig`, :func:`evaluate`, :func:`check_components`);
its parts live beside it, each name re-exported here: what a run is (:mod:`~residual_mppi_gym.eval.identity`),
its files (:mod:`~residual_mppi_gym.eval.rundir`), where jobs run (:mod:`~residual_mppi_gym.eval.executors`),
the few-shot stages (:mod:`~residual_mppi_gym.eval.fewshot`) and the scheduler
(:mod:`~residual_mppi_gym.eval.scheduling`).
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from tqdm.auto import tqdm

from residual_mppi_gym.eval import jobs
from residual_mppi_gym.eval.executors import RayExecutor, SerialExecutor, make_executor
from residual_mppi_gym.eval.fewshot import FewShotPreparation
from residual_mppi_gym.eval.identity import model_fingerprint, run_identity, versions
from residual_mppi_gym.eval.jobs import EvalSpec
from residual_mppi_gym.eval.methods import METHODS, TABLE1, Method, build_env, parse_methods, planner_config
from residual_mppi_gym.eval.report import write_report
from residual_mppi_gym.eval.rundir import (
    OPTIONAL_IDENTITY,
    RESULT_FIELDS,
    RUN_FORMAT,
    RunDirMismatchError,
    episode_path,
    merge_identity,
    open_run_dir,
    read_episode,
    read_run,
)
from residual_mppi_gym.eval.scheduling import Job, schedule
from residual_mppi_gym.tasks import Task, get_task
from residual_mppi_gym.utils.cli_args import MAX_SEED

__all__ = [
    "OPTIONAL_IDENTITY",
    "ORDERS",
    "RESULT_FIELDS",
    "RUN_FORMAT",
    "EvalConfig",
    "FewShotPreparation",
    "Job",
    "PendingEpisodes",
    "RayExecutor",
    "RunDirMismatchError",
    "RunOutcome",
    "SerialExecutor",
    "check_components",
    "episode_order",
    "episode_path",
    "episode_rank",
    "evaluate",
    "failed_summary",
    "finished_episodes",
    "iter_episode_order",
    "make_executor",
    "merge_identity",
    "model_fingerprint",
    "open_run_dir",
    "read_episode",
    "read_run",
    "run_identity",
    "schedule",
    "versions",
]


@dataclass(frozen=True)
class EvalConfig:
    """One evaluation run: which methods, which seeds, under which settings.

    Attributes:
        spec: What every job shares (task, ``K``, ``T``, episode length, dynamics, few-shot).
        methods: Method names (:data:`~residual_mppi_gym.eval.methods.METHODS`) or one
            comma-separated string, in table order.
        episodes: Episodes per method.
        seed0: The first reset seed; every method runs seeds ``seed0 .. seed0 + episodes − 1``.
        order: ``"method"``: every seed of a method before the next method; ``"seed"``: every
            method of a seed before the next seed (after the few-shot preparation, which comes
            first either way), so a run stopped part-way has whole seeds, each a paired sample.
            Which episodes run, and their results, do not depend on it.
    """

    spec: EvalSpec
    methods: tuple[str, ...] = TABLE1
    episodes: int = 10
    seed0: int = 0
    order: str = "method"

    def __post_init__(self) -> None:
        object.__setattr__(self, "methods", tuple(m.name for m in parse_methods(self.methods)))
        for name, low in (("episodes", 1), ("seed0", 0)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < low:
                raise ValueError(f"{name} must be an integer >= {low}, got {value!r}")
        if self.seed0 + self.episodes - 1 > MAX_SEED:
            raise ValueError(
                f"seeds {self.seed0}..{self.seed0 + self.episodes - 1} pass {MAX_SEED}, the largest seed NumPy's seeding "
                "accepts: lower seed0 or episodes"
            )
        if self.order not in ORDERS:
            raise ValueError(f"order must be one of {ORDERS}, got {self.order!r}")
        if "residual-fewshot" in self.methods:
            if self.spec.dynamics == "simulator":
                raise ValueError(
                    "residual-fewshot fine-tunes the learned model, and --dynamics simulator plans with the exact "
                    "simulator, which needs no fine-tuning: drop residual-fewshot or use --dynamics learned"
                )
            first = self.spec.fewshot.seed
            if self.seed0 < first + self.spec.fewshot.episodes and first < self.seed0 + self.episodes:
                raise ValueError(
                    f"evaluation seeds {self.seed0}..{self.seed0 + self.episodes - 1} overlap the few-shot preparation's "
                    f"seeds {first}..{first + self.spec.fewshot.episodes - 1}: choose seeds below {first}"
                )

    @property
    def seeds(self) -> range:
        """The reset seeds, the same for every method."""
        return range(self.seed0, self.seed0 + self.episodes)

    @property
    def method_objects(self) -> tuple[Method, ...]:
        """The :class:`Method` of each name."""
        return tuple(METHODS[m] for m in self.methods)


#: :attr:`EvalConfig.order`'s values.
ORDERS: tuple[str, ...] = ("method", "seed")


def iter_episode_order(config: EvalConfig) -> Iterator[tuple[str, int]]:
    """Every ``(method, seed)`` of the run, in the order :attr:`EvalConfig.order` asks for, one at a time."""
    if config.order == "seed":
        return ((method, seed) for seed in config.seeds for method in config.methods)
    return ((method, seed) for method in config.methods for seed in config.seeds)


def episode_order(config: EvalConfig) -> list[tuple[str, int]]:
    """Every ``(method, seed)`` of the run, in the order :attr:`EvalConfig.order` asks for."""
    return list(iter_episode_order(config))


def episode_rank(config: EvalConfig, method: str, seed: int) -> int:
    """The place of ``(method, seed)`` in :func:`episode_order` (without building it)."""
    m, s = config.methods.index(method), seed - config.seed0
    return s * len(config.methods) + m if config.order == "seed" else m * config.episodes + s


class PendingEpisodes:
    """The ``(method, seed)`` episodes of a run not yet in its directory, in run order, generated lazily.

    Iterating walks :func:`iter_episode_order` and leaves out ``done``; memory stays that of
    ``done`` (the files already there), however many episodes the run asks for.

    Args:
        config: The run.
        done: The episodes already in the run directory.
    """

    def __init__(self, config: EvalConfig, done: set[tuple[str, int]]) -> None:
        self.config, self.done = config, done

    def __iter__(self) -> Iterator[tuple[str, int]]:
        return (ms for ms in iter_episode_order(self.config) if ms not in self.done)

    def __len__(self) -> int:
        return len(self.config.methods) * self.config.episodes - len(self.done)

    def rank(self, episode: tuple[str, int]) -> int:
        """The place of ``episode`` in the run's order."""
        return episode_rank(self.config, *episode)


def finished_episodes(config: EvalConfig, out: Path) -> list[tuple[str, int]]:
    """The run's ``(method, seed)`` episodes already in ``out``, in run order, reading only the files there.

    Raises:
        CorruptFileError: an episode file fails its checksum (:func:`read_episode`).
    """
    seeds, done = config.seeds, []
    for method in config.methods:
        try:
            entries = list(os.scandir(Path(out) / "episodes" / method))
        except OSError:  # no folder yet
            continue
        for entry in entries:
            stem = entry.name.removesuffix(".json")
            if stem == entry.name or not (stem.isascii() and stem.isdigit()) or str(int(stem)) != stem or int(stem) not in seeds:
                continue
            seed = int(stem)
            if read_episode(episode_path(out, method, seed), method, seed) is not None:
                done.append((method, seed))
    return sorted(done, key=lambda ms: episode_rank(config, *ms))


# -- the run --------------------------------------------------------------------------------
@dataclass
class RunOutcome:
    """What :func:`evaluate` did.

    Attributes:
        out: The run directory.
        ran: ``(method, seed)`` episodes run now.
        skipped: ``(method, seed)`` episodes already in the directory.
        failed: ``(what, error text)`` of jobs that raised.
        summary: The report's per-method summary.
    """

    out: Path
    ran: list[tuple[str, int]] = field(default_factory=list)
    skipped: list[tuple[str, int]] = field(default_factory=list)
    failed: list[tuple[str, str]] = field(default_factory=list)
    summary: dict[str, Any] = field(default_factory=dict)


def check_components(config: EvalConfig, task: Task) -> Any | None:
    """Build every method once, before any episode runs, so a missing piece fails at once and clearly.

    Returns:
        The task's learned model if a method needs it (else ``None``).

    Raises:
        FileNotFoundError: if a needed shipped model (prior or learned dynamics) is missing.
        ValueError: if a method cannot be built for this task (no basic reward, no critic, ...).
    """
    spec, methods = config.spec, config.method_objects
    learned_users = [m.name for m in methods if m.uses_learned_model(spec.dynamics)]
    learned = None
    if learned_users:
        try:
            learned = jobs.learned_model(spec, task)
        except FileNotFoundError as exc:
            if spec.model is not None:
                raise FileNotFoundError(f"--model {spec.model!r}: {exc}") from None
            raise FileNotFoundError(
                f"task {task.name!r} has no learned dynamics model yet, and {', '.join(learned_users)} need it: "
                f"{exc}. Use --dynamics simulator (the true simulator) or methods that need no learned model "
                "(prior, residual-sim)"
            ) from None
    if "residual-fewshot" in config.methods:
        if not (isinstance(learned, torch.nn.Module) and callable(getattr(learned, "save", None))):
            raise ValueError(
                "residual-fewshot fine-tunes a learned torch model (MLPDynamics, SplitStateDynamics); "
                f"task {task.name!r}'s model is a {type(learned).__name__}"
            )
    try:
        prior = jobs.load_task_prior(task) if any(m.needs_prior for m in methods) else None
    except FileNotFoundError as exc:
        raise FileNotFoundError(f"task {task.name!r} has no shipped prior yet: {exc}") from None
    if "valued" in config.methods:
        from residual_mppi_gym.assets import prior_manifest

        if prior_manifest(task.prior).get("critic_trained", True) is False:
            raise ValueError(
                f"method 'valued' uses the prior's critic as a terminal value, and {task.prior!r} has none trained "
                "(an imitation-learned prior): drop valued from --methods"
            )
    for method in methods:
        if method.trained is not None:  # its folder loads now (trust, files), not in the first episode
            jobs.load_trained(spec, method)
        if not method.plans:
            continue
        env = spec.make_env(task)
        dynamics = None
        try:
            if method.uses_simulator(spec.dynamics):
                try:
                    dynamics = task.simulator(env)
                except (TypeError, ImportError) as exc:
                    raise ValueError(
                        f"method {method.name!r} plans with the true simulator, which task {task.name!r} lacks: {exc}"
                    ) from exc
            model = dynamics if dynamics is not None else learned
            cfg = planner_config(task, method, **spec.planner_overrides, simulator=dynamics is not None)
            try:
                build_env(method, task, env, prior, model, cfg)
            except (ValueError, TypeError) as exc:
                raise ValueError(f"method {method.name!r} cannot be built for task {task.name!r}: {exc}") from exc
        finally:
            env.close()
            if dynamics is not None and hasattr(dynamics, "close"):
                dynamics.close()
    return learned


def evaluate(
    config: EvalConfig,
    out: str | Path,
    *,
    workers: int = 0,
    address: str | None = None,
    threads: int = 1,
    progress: bool = True,
    report: bool = True,
) -> RunOutcome:
    """Run every missing ``(method, seed)`` episode of ``config`` into ``out``, then write the report.

    Args:
        config: The run.
        out: The run directory (created; resumed if it exists and matches).
        workers: ``0``: in-process, one episode after another; ``N``: a local Ray with ``N``
            CPUs (with ``address``: at most ``N`` tasks at a time on that cluster; 0: its CPUs).
        address: An existing Ray cluster's address (``"auto"``, ``"ray://host:10001"``).
        threads: Torch threads of in-process episodes (Ray workers use one each).
        progress: Show a tqdm bar over episodes.
        report: Write ``results.json``, ``results.md`` and the figures at the end.

    Raises:
        FileNotFoundError: a shipped model a method needs is missing.
        ValueError: a method cannot be built (:func:`check_components`), or ``out`` was made
            with another configuration (:class:`RunDirMismatchError`).
    """
    out = Path(out)
    task = get_task(config.spec.task)
    learned = check_components(config, task)
    open_run_dir(out, run_identity(config, task, learned))
    outcome = RunOutcome(out)
    outcome.skipped = finished_episodes(config, out)
    todo = PendingEpisodes(config, set(outcome.skipped))  # lazily: a long run never lists its episodes

    bar = tqdm(total=len(todo), desc=f"{task.name}", unit="episode", disable=not progress, dynamic_ncols=True)
    executor = make_executor(workers, address, threads)
    try:
        schedule(config, task, out, todo, executor, bar, outcome)
    finally:
        bar.close()
        executor.close()
    if report:
        outcome.summary = write_report(out)
    return outcome


def failed_summary(failed: Iterable[tuple[str, str]]) -> str:
    """One paragraph per failed job, for the end of a run's output."""
    return "\n".join(f"- {label}:\n    " + text.replace("\n", "\n    ") for label, text in failed)
