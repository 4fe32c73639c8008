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
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import math
import traceback
from collections import deque
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from tqdm.auto import tqdm

from residual_mppi_gym._version import __version__
from residual_mppi_gym.errors import CorruptFileError
from residual_mppi_gym.eval import jobs
from residual_mppi_gym.eval.jobs import EvalSpec
from residual_mppi_gym.eval.methods import METHODS, TABLE1, Method, build_env, parse_methods, planner_config
from residual_mppi_gym.eval.report import write_report
from residual_mppi_gym.eval.rundir import (  # noqa: F401 - the run directory's files, re-exported here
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
from residual_mppi_gym.tasks import Task, get_task
from residual_mppi_gym.utils.integrity import CHECKSUM_KEY, verify
from residual_mppi_gym.utils.io import atomic_write_bytes, atomic_write_json


@dataclass(frozen=True)
class EvalConfig:
    """One evaluation run: which methods, which seeds, under which settings.

    Attributes:
        spec: What every job shares (task, ``K``, ``T``, episode length, dynamics, few-shot).
        methods: Method names (:data:`~residual_mppi_gym.eval.methods.METHODS`) or one
            comma-separated string, in table order.
        episodes: Episodes per method.
        seed0: The first reset seed; every method runs seeds ``seed0 .. seed0 + episodes − 1``.
    """

    spec: EvalSpec
    methods: tuple[str, ...] = TABLE1
    episodes: int = 10
    seed0: int = 0

    def __post_init__(self) -> None:
        object.__setattr__(self, "methods", tuple(m.name for m in parse_methods(self.methods)))
        for name, low in (("episodes", 1), ("seed0", 0)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < low:
                raise ValueError(f"{name} must be an integer >= {low}, got {value!r}")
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


# -- what a run is --------------------------------------------------------------------------
def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def model_fingerprint(model: Any) -> dict[str, Any]:
    """A model's class and, for a torch module, the SHA-256 of its weights (in key order)."""
    fingerprint: dict[str, Any] = {"class": type(model).__name__}
    if isinstance(model, torch.nn.Module):
        digest = hashlib.sha256()
        for key, value in sorted(model.state_dict().items()):
            digest.update(key.encode())
            digest.update(value.detach().cpu().contiguous().numpy().tobytes())
        fingerprint["sha256"] = digest.hexdigest()
    return fingerprint


def versions() -> dict[str, str]:
    """Versions of the packages an episode's numbers depend on."""
    from importlib.metadata import PackageNotFoundError, version

    out = {"residual-mppi-gym": __version__}
    for name in ("torch", "gymnasium", "stable-baselines3", "mujoco"):
        try:
            out[name] = version(name)
        except PackageNotFoundError:
            out[name] = "not installed"
    return out


def _jsonable(obj: Any) -> Any:
    return json.loads(json.dumps(obj, default=str))


def _prior_identity(name: str) -> dict[str, Any]:
    """The prior's name and the SHA-256 of the files it loads from.

    ``sha256`` is its ``model.zip``'s; ``vec_normalize_sha256`` (only for a prior trained on
    normalized observations) its statistics file's, ``vecnormalize.npz`` since the shipped
    statistics are pickle-free (the hash changed with the file, not the numbers: the ``.npz``
    normalizes exactly as the ``.pkl`` did). :func:`~residual_mppi_gym.assets.load_prior` checks
    the same files against the hashes their manifest records.
    """
    from residual_mppi_gym.assets import prior_files
    from residual_mppi_gym.utils.integrity import sha256_file

    model, *stats = prior_files(name)
    identity = {"name": name, "sha256": sha256_file(model)}
    if stats:
        identity["vec_normalize_sha256"] = sha256_file(stats[0])
    return identity


def run_identity(config: EvalConfig, task: Task, learned_model: Any | None) -> dict[str, Any]:
    """Everything an episode's numbers depend on besides its method and seed.

    Entries a run does not use are ``None`` (the learned model's hash when no method needs it,
    the few-shot settings without ``residual-fewshot``); a later run may fill them in.
    """
    spec, methods = config.spec, config.method_objects
    resolved = planner_config(task, METHODS["residual"], **spec.planner_overrides)
    planner = dataclasses.asdict(resolved)
    for key in ("objective", "samples", "horizon"):  # samples and horizon sit at the top
        planner.pop(key)
    planner["dtype"] = str(planner["dtype"]).removeprefix("torch.")
    needs_prior = any(m.needs_prior for m in methods)
    identity = {
        "task": task.name,
        "env_id": task.env_id,
        "env_kwargs": spec.env_make_kwargs(task),
        "max_steps": spec.max_steps,
        "samples": resolved.samples,
        "horizon": resolved.horizon,
        "dynamics": spec.dynamics,
        "planner": planner,
        "basic_weight": task.basic_weight,
        "prior": _prior_identity(task.prior) if needs_prior else None,
        "learned_model": model_fingerprint(learned_model) if learned_model is not None else None,
        "fewshot": dataclasses.asdict(spec.fewshot) if "residual-fewshot" in config.methods else None,
        "versions": versions(),
    }
    return _jsonable(identity)


# -- executors ------------------------------------------------------------------------------
class _SerialExecutor:
    """Runs each job in this process when it is submitted (``workers=0``)."""

    slots = 1

    def __init__(self, threads: int) -> None:
        self.threads = threads
        self._done: dict[int, tuple[Any, BaseException | None]] = {}

    def put(self, data: Any) -> Any:
        return data

    def submit(self, fn: Callable[..., Any], *args: Any) -> int:
        previous = torch.get_num_threads()
        try:
            outcome: tuple[Any, BaseException | None] = (fn(*args, threads=self.threads), None)
        except Exception as exc:
            outcome = (None, exc)
        finally:
            torch.set_num_threads(previous)
        handle = len(self._done)
        self._done[handle] = outcome
        return handle

    def wait(self, handles: list[int]) -> tuple[int, Any, BaseException | None]:
        handle = handles[0]
        return (handle, *self._done.pop(handle))

    def close(self) -> None:
        pass


class _RayExecutor:
    """Ray tasks of one CPU each, on a local Ray started here or an existing cluster."""

    def __init__(self, workers: int, address: str | None, object_store_mb: int = 200) -> None:
        try:
            import ray
        except ImportError as exc:  # pragma: no cover - ray is a dependency of the eval extra
            raise ImportError("--workers N needs Ray: pip install 'residual-mppi-gym[eval]' (or --workers 0)") from exc
        self.ray = ray
        self._owns = not ray.is_initialized()
        if self._owns:
            kwargs: dict[str, Any] = {"include_dashboard": False, "log_to_driver": False, "logging_level": logging.WARNING}
            if address is None:
                kwargs.update(num_cpus=workers, object_store_memory=object_store_mb * 1024**2)
            ray.init(address=address, **kwargs)
        self.slots = workers if workers > 0 else max(1, int(ray.cluster_resources().get("CPU", 1)))
        self._remote: dict[Callable[..., Any], Any] = {}

    def put(self, data: Any) -> Any:
        return self.ray.put(data)

    def submit(self, fn: Callable[..., Any], *args: Any) -> Any:
        if fn not in self._remote:
            self._remote[fn] = self.ray.remote(num_cpus=1)(fn)
        return self._remote[fn].remote(*args, threads=1)

    def wait(self, handles: list[Any]) -> tuple[Any, Any, BaseException | None]:
        ready, _ = self.ray.wait(handles, num_returns=1)
        try:
            return ready[0], self.ray.get(ready[0]), None
        except Exception as exc:
            return ready[0], None, exc

    def close(self) -> None:
        if self._owns:
            self.ray.shutdown()


def make_executor(workers: int, address: str | None, threads: int) -> _SerialExecutor | _RayExecutor:
    """In-process for ``workers=0`` without an address, else Ray."""
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 0:
        raise ValueError(f"workers must be an integer >= 0, got {workers!r}")
    if workers == 0 and address is None:
        return _SerialExecutor(threads)
    return _RayExecutor(workers, address)


# -- the few-shot preparation ---------------------------------------------------------------
class _FewShotPreparation:
    """The stages of ``residual-fewshot``'s preparation, each one resumable from its files.

    ``fewshot/data.npz`` (collected), then ``fewshot/round_<i>/{model.pt,data.npz,done.json}``
    per round (``done.json`` last, with the SHA-256 of its content; the model and data files
    carry their own), then ``fewshot_model.pt``.
    """

    def __init__(self, out: Path, spec: EvalSpec, task: Task) -> None:
        self.out, self.spec, self.task = out, spec, task
        self.dir = out / "fewshot"
        self.final = out / "fewshot_model.pt"

    def ready(self) -> bool:
        return self.final.exists()

    def _rounds_done(self) -> int:
        done = 0
        while (self.dir / f"round_{done}" / "done.json").exists():
            done += 1
        return done

    def next_stage(self) -> tuple[str, Callable[..., Any], tuple[Any, ...]] | None:
        """``(label, job, args)`` of the next stage, or ``None`` once the model is saved."""
        if self.ready():
            return None
        if not (self.dir / "data.npz").exists():
            return "few-shot: collect", jobs.collect_job, (self.spec,)
        done = self._rounds_done()
        if done < self.spec.fewshot.episodes:
            if done == 0:
                model_bytes, episodes = jobs.model_to_bytes(self.task.dynamics()), []
                data = (self.dir / "data.npz").read_bytes()
            else:
                last = self.dir / f"round_{done - 1}"
                model_bytes, data = (last / "model.pt").read_bytes(), (last / "data.npz").read_bytes()
                episodes = self._read_done(last / "done.json")["planner_episodes"]
            return f"few-shot: round {done}", jobs.finetune_job, (self.spec, done, model_bytes, data, episodes)
        last = self.dir / f"round_{done - 1}"
        atomic_write_bytes(self.final, (last / "model.pt").read_bytes())
        return None

    def store(self, label: str, result: Any) -> None:
        """Write a finished stage's files."""
        if label.endswith("collect"):
            atomic_write_bytes(self.dir / "data.npz", result)
            return
        index = int(label.rsplit(" ", 1)[1])
        folder = self.dir / f"round_{index}"
        atomic_write_bytes(folder / "model.pt", result["model"])
        atomic_write_bytes(folder / "data.npz", result["data"])
        record = {k: result[k] for k in ("result", "history", "planner_episodes", "wall_s")}
        atomic_write_json(folder / "done.json", record, sealed=True)

    @staticmethod
    def _read_done(path: Path) -> dict[str, Any]:
        """A round's ``done.json`` (its checksum checked and removed).

        It carries the SHA-256 of its content; one without it (in a run directory begun before
        checksums existed) is read as it is, as episode files are (:func:`read_episode`).

        Raises:
            CorruptFileError: it is not the record a round writes, or does not match its checksum
                (naming the file).
        """
        redo = f"delete {path.parent} to run that round again"
        try:
            record = json.loads(path.read_text())
        except (ValueError, UnicodeDecodeError) as exc:
            raise CorruptFileError(f"{path}: not a readable few-shot round record ({exc}); {redo}") from exc
        if not isinstance(record, dict):
            raise CorruptFileError(f"{path}: not a few-shot round record (a JSON object); {redo}")
        try:
            verify(record, path, "few-shot round record")
        except CorruptFileError as exc:
            raise CorruptFileError(
                f"{path}: this few-shot round record does not match its SHA-256 checksum, so it was edited or damaged "
                f"after the run wrote it; restore it, or {redo}"
            ) from exc
        record.pop(CHECKSUM_KEY, None)
        if not isinstance(record.get("planner_episodes"), list):
            raise CorruptFileError(f"{path}: not a few-shot round record (no 'planner_episodes' list); {redo}")
        return record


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
            learned = task.dynamics()
        except FileNotFoundError as exc:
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
        prior = jobs.load_prior(task) if any(m.needs_prior for m in methods) else None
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
            if hasattr(dynamics, "close"):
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
    todo: list[tuple[str, int]] = []
    for method in config.methods:
        for seed in config.seeds:
            done = read_episode(episode_path(out, method, seed), method, seed) is not None
            (outcome.skipped if done else todo).append((method, seed))

    bar = tqdm(total=len(todo), desc=f"{task.name}", unit="episode", disable=not progress, dynamic_ncols=True)
    executor = make_executor(workers, address, threads)
    try:
        _schedule(config, task, out, todo, executor, bar, outcome)
    finally:
        bar.close()
        executor.close()
    if report:
        outcome.summary = write_report(out)
    return outcome


@dataclass
class _Job:
    label: str
    fn: Callable[..., Any]
    args: tuple[Any, ...]
    on_done: Callable[[Any], list[_Job]]
    episode: tuple[str, int] | None = None


def _schedule(
    config: EvalConfig,
    task: Task,
    out: Path,
    todo: list[tuple[str, int]],
    executor: Any,
    bar: Any,
    outcome: RunOutcome,
) -> None:
    """Keep every slot busy: few-shot stages first, then episodes; write each result as it comes."""
    spec = config.spec

    def episode(method: str, seed: int, model: Any = None) -> _Job:
        def done(record: dict[str, Any]) -> list[_Job]:
            atomic_write_json(episode_path(out, method, seed), {"task": task.name, **record}, sealed=True)
            outcome.ran.append((method, seed))
            total = record["result"]["total"]
            bar.set_postfix_str(f"last {method}/{seed} total {total:.1f}" if math.isfinite(total) else f"last {method}/{seed}")
            bar.update(1)
            return []

        extra = () if model is None else (model,)
        return _Job(f"{method}/{seed}", jobs.episode_job, (spec, method, seed, *extra), done, (method, seed))

    fewshot_todo = [(m, s) for m, s in todo if METHODS[m].model == "finetuned"]
    queue: deque[_Job] = deque(episode(m, s) for m, s in todo if METHODS[m].model != "finetuned")
    prep = _FewShotPreparation(out, spec, task)

    def fewshot_stage() -> list[_Job]:
        stage = prep.next_stage()
        if stage is None:
            model = executor.put(prep.final.read_bytes())
            return [episode(m, s, model) for m, s in fewshot_todo]
        label, fn, args = stage

        def done(result: Any) -> list[_Job]:
            prep.store(label, result)
            if isinstance(result, dict):
                bar.write(f"{label}: planner episode total {result['result']['total']:.1f} ({result['wall_s']:.0f} s)")
            return fewshot_stage()

        bar.write(f"{label} ...")
        return [_Job(label, fn, args, done)]

    if fewshot_todo:
        queue.extendleft(reversed(fewshot_stage()))
    in_flight: dict[Any, _Job] = {}
    while queue or in_flight:
        while queue and len(in_flight) < executor.slots:
            job = queue.popleft()
            in_flight[executor.submit(job.fn, *job.args)] = job
        handle, result, error = executor.wait(list(in_flight))
        job = in_flight.pop(handle)
        if error is None:
            queue.extendleft(reversed(job.on_done(result)))
            continue
        text = "".join(traceback.format_exception(error)).strip()
        outcome.failed.append((job.label, text))
        bar.write(f"FAILED {job.label}: {type(error).__name__}: {error}")
        if job.episode is None:  # a few-shot stage: its episodes cannot run
            for method, seed in fewshot_todo:
                outcome.failed.append((f"{method}/{seed}", f"not run: {job.label} failed"))
            bar.update(len(fewshot_todo))


def failed_summary(failed: Iterable[tuple[str, str]]) -> str:
    """One paragraph per failed job, for the end of a run's output."""
    return "\n".join(f"- {label}:\n    " + text.replace("\n", "\n    ") for label, text in failed)
