"""What a worker runs: one evaluation episode, or one stage of the few-shot preparation.

Each job is a plain top-level function of picklable arguments (an :class:`EvalSpec`, names,
seeds, bytes), so it runs unchanged in-process or as a Ray task on another machine: the
worker looks the task up by name, loads the prior and the model itself and returns plain
data; the driver writes every file. Models and datasets travel as the bytes of their files.
"""

from __future__ import annotations

import dataclasses
import functools
import os
import socket
import tempfile
import time
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from residual_mppi_gym.eval.episodes import run_episode
from residual_mppi_gym.eval.hooks import TaskReport
from residual_mppi_gym.eval.methods import DYNAMICS_CHOICES, METHODS, RL_BASELINES, Method, actor, build_env, planner_config
from residual_mppi_gym.eval.rl_baselines import load_rl_baseline, model_file, parse_reference
from residual_mppi_gym.eval.task_reports import task_report
from residual_mppi_gym.nn.scope import AUTO, PRECISIONS
from residual_mppi_gym.tasks import Task, get_task

#: The first seed of the few-shot preparation's planner episodes; evaluation seeds stay below it.
FEWSHOT_SEED = 1_000_000


@dataclass(frozen=True)
class FewShotConfig:
    """The few-shot preparation of ``residual-fewshot`` (run once per run directory).

    Attributes:
        collect_steps: Transitions of the prior with exploration noise (actions sampled from
            its own distribution) that the fine-tuning mixes with the planner's data, so the
            model does not forget the states it was trained on.
        episodes: Planner episodes (Residual-MPPI with the model being tuned), each followed
            by a fine-tuning round on everything collected so far.
        train_steps: Gradient steps of each fine-tuning round.
        seed: Seed of the collection and of the first planner episode (``seed + i`` for round
            ``i``); evaluation seeds must not reach it.
    """

    collect_steps: int = 3000
    episodes: int = 3
    train_steps: int = 300
    seed: int = FEWSHOT_SEED

    def __post_init__(self) -> None:
        for name in ("collect_steps", "episodes", "train_steps"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"FewShotConfig.{name} must be an integer >= 1, got {value!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ValueError(f"FewShotConfig.seed must be an integer >= 0, got {self.seed!r}")


@dataclass(frozen=True)
class EvalSpec:
    """What every job of one run shares: the task and the planning overrides.

    Attributes:
        task: Task name (:func:`~residual_mppi_gym.tasks.get_task`).
        samples: ``K`` instead of the task's (``None``: the task's).
        horizon: ``T`` instead of the task's.
        max_steps: Episode length limit instead of the env's own (``None``: the env's).
        dynamics: ``"learned"`` (the task's model) or ``"simulator"`` (the true simulator)
            for the planner methods that take the run's model.
        fewshot: The few-shot preparation.
        temperature: ``λ`` instead of the task's.
        noise_std: ``σ`` instead of the task's (the same for every action dimension).
        prior_weight: ``ω′`` instead of the task's.
        env_kwargs: ``gym.make`` keywords over the task's own (a shifted simulator for a
            sim-to-sim check: ``{"vehicle": "dynamical"}``); the prior and the learned model
            stay the task's.
        precision: ``"fp32"``, ``"bf16"`` or ``"auto"`` network forwards instead of the task's
            (``MPPIConfig.precision``; docs/benchmarks.md says when bf16 pays; ``run.json`` records what
            ``"auto"`` resolved to on the machine that ran it).
        rl_baselines: The run folder of each trained baseline the run evaluates
            (``{"residual-sac": "DIR"}``, or ``"DIR@STEPS"`` for a checkpoint;
            :mod:`residual_mppi_gym.pipelines.train_rl_baseline` made it).
        trusted: Load those folders with SB3's own (unpickling) loader: they are yours.
        model: A model to plan with instead of the task's learned one: a shipped model's name
            (:func:`~residual_mppi_gym.assets.load_dynamics`, e.g. ``"hopper_ens5"``) or a model file of any of
            the package's formats (:func:`~residual_mppi_gym.trust.load_model_file`; no pickle). ``None``: the
            task's. With ``dynamics="learned"`` only.
    """

    task: str
    samples: int | None = None
    horizon: int | None = None
    max_steps: int | None = None
    dynamics: str = "learned"
    fewshot: FewShotConfig = FewShotConfig()
    temperature: float | None = None
    noise_std: float | None = None
    prior_weight: float | None = None
    env_kwargs: dict[str, Any] = field(default_factory=dict, hash=False)  # a spec stays hashable
    precision: str | None = None
    rl_baselines: dict[str, str] = field(default_factory=dict, hash=False)
    trusted: bool = False
    model: str | None = None

    @property
    def planner_overrides(self) -> dict[str, Any]:
        """The planning hyperparameters this run sets instead of the task's (``planner_config`` keywords)."""
        names = ("samples", "horizon", "temperature", "noise_std", "prior_weight", "precision")
        return {name: getattr(self, name) for name in names}

    def __post_init__(self) -> None:
        get_task(self.task)  # a clear KeyError listing the tasks
        for name in ("samples", "horizon", "max_steps"):
            value = getattr(self, name)
            if value is not None and (isinstance(value, bool) or not isinstance(value, int) or value < 1):
                raise ValueError(f"{name} must be None or an integer >= 1, got {value!r}")
        for name in ("temperature", "noise_std", "prior_weight"):
            value = getattr(self, name)
            if value is not None and (isinstance(value, bool) or not isinstance(value, (int, float)) or not value > 0):
                raise ValueError(f"{name} must be None or a positive number, got {value!r}")
        if self.precision is not None and self.precision not in (*PRECISIONS, AUTO):
            raise ValueError(f"precision must be None (the task's) or one of {(*PRECISIONS, AUTO)}, got {self.precision!r}")
        if self.dynamics not in DYNAMICS_CHOICES:
            raise ValueError(f"dynamics must be one of {DYNAMICS_CHOICES}, got {self.dynamics!r}")
        if self.model is not None:
            if not isinstance(self.model, str) or not self.model:
                raise TypeError(f"model must be None, a shipped model's name or a model file's path, got {self.model!r}")
            if self.dynamics != "learned":
                raise ValueError(f"model={self.model!r} replaces the learned model: use it with dynamics='learned'")
        if not isinstance(self.env_kwargs, Mapping) or not all(isinstance(k, str) for k in self.env_kwargs):
            raise TypeError(f"env_kwargs must be a dict of gym.make keywords, got {self.env_kwargs!r}")
        if "max_episode_steps" in self.env_kwargs:
            raise ValueError("set the episode length with max_steps, not env_kwargs['max_episode_steps']")
        object.__setattr__(self, "env_kwargs", dict(self.env_kwargs))
        if not isinstance(self.rl_baselines, Mapping):
            raise TypeError(f"rl_baselines must map a method name to a run folder, got {self.rl_baselines!r}")
        for name, ref in self.rl_baselines.items():
            if name not in RL_BASELINES:
                raise ValueError(f"rl_baselines: {name!r} is not a trained baseline; expected one of {RL_BASELINES}")
            parse_reference(ref)
        object.__setattr__(self, "rl_baselines", dict(self.rl_baselines))

    def env_make_kwargs(self, task: Task) -> dict[str, Any]:
        """The ``gym.make`` keywords of this run's env: the task's, then :attr:`env_kwargs` over them."""
        return {**task.env_kwargs, **self.env_kwargs}

    def make_env(self, task: Task) -> gym.Env:
        """The task's env with :attr:`env_kwargs`, limited to ``max_steps`` when set."""
        limit = {"max_episode_steps": self.max_steps} if self.max_steps is not None else {}
        return task.make_env(**self.env_kwargs, **limit)


# -- the pieces every job needs ---------------------------------------------------------------
@functools.lru_cache(maxsize=4)
def _cached_prior(name: str, mtimes_ns: tuple[int, ...]) -> Any:
    from residual_mppi_gym.assets import load_prior

    return load_prior(name)


def load_task_prior(task: Task) -> Any:
    """The task's shipped prior, loaded once per worker process (reloaded if its files change).

    An SB3 model, or for a prior trained on normalized observations a
    :class:`~residual_mppi_gym.assets.NormalizedSB3Model` (normalizing in ``predict`` and in
    the planner's batched calls).
    """
    from residual_mppi_gym.assets import prior_files

    return _cached_prior(task.prior, tuple(path.stat().st_mtime_ns for path in prior_files(task.prior)))


@functools.lru_cache(maxsize=4)
def _cached_rl_baseline(folder: str, steps: int | None, trusted: bool, mtime_ns: int) -> Any:
    return load_rl_baseline(folder, steps=steps, trusted=trusted)[0]


def load_trained(spec: EvalSpec, method: Method) -> Any:
    """A trained baseline's policy from the run folder ``spec.rl_baselines`` names, loaded once per worker process.

    Raises:
        ValueError: the run gave no folder for it.
    """
    if method.name not in spec.rl_baselines:
        raise ValueError(
            f"method {method.name!r} acts with a trained SAC: give its run folder (--rl-baseline {method.name}=DIR[@STEPS]; "
            "python -m residual_mppi_gym.pipelines.train_rl_baseline trains one)"
        )
    folder, steps = parse_reference(spec.rl_baselines[method.name])
    return _cached_rl_baseline(folder, steps, spec.trusted, model_file(folder, steps).stat().st_mtime_ns)


@contextmanager
def _scratch() -> Iterator[Path]:
    with tempfile.TemporaryDirectory(prefix="residual-mppi-job-") as tmp:
        yield Path(tmp)


def model_to_bytes(model: Any, **extra: Any) -> bytes:
    """The bytes of ``model.save(path, **extra)`` (an :class:`~residual_mppi_gym.dynamics.MLPDynamics`)."""
    with _scratch() as tmp:
        model.save(tmp / "model.pt", **extra)
        return (tmp / "model.pt").read_bytes()


def model_from_bytes(data: bytes, env: gym.Env) -> Any:
    """A learned model from its file's bytes, checked against ``env``.

    An :class:`~residual_mppi_gym.dynamics.MLPDynamics`, or a
    :class:`~residual_mppi_gym.racing.split.SplitStateDynamics` when the file says so.
    """
    from residual_mppi_gym.trust import load_model_file

    with _scratch() as tmp:
        path = tmp / "model.pt"
        path.write_bytes(data)
        return load_model_file(path, env=env)


def _dataset_to_bytes(dataset: Any) -> bytes:
    with _scratch() as tmp:
        dataset.save(tmp / "data.npz")
        return (tmp / "data.npz").read_bytes()


def _dataset_from_bytes(data: bytes, env: gym.Env, capacity: int) -> Any:
    from residual_mppi_gym.dynamics import TransitionDataset

    with _scratch() as tmp:
        (tmp / "data.npz").write_bytes(data)
        return TransitionDataset.load(tmp / "data.npz", env.observation_space, env.action_space, capacity=capacity)


def planning_model(method: Method, task: Task, env: gym.Env, spec: EvalSpec, model_bytes: bytes | None) -> tuple[Any, bool]:
    """The model ``method`` plans with in ``env``, and whether it is the (exact) simulator."""
    if not method.plans:
        return None, False
    if method.uses_simulator(spec.dynamics):
        return task.simulator(env), True
    if method.model == "finetuned":
        if model_bytes is None:
            raise ValueError(f"method {method.name!r} needs the fine-tuned model's bytes")
        return model_from_bytes(model_bytes, env), False
    return learned_model(spec, task, env), False


def learned_model(spec: EvalSpec, task: Task, env: gym.Env | None = None) -> Any:
    """The learned model the run plans with: ``spec.model`` (a shipped name or a file) or the task's own.

    ``spec.model`` is checked against ``env``'s spaces (an env of the run's is made for it when ``env`` is ``None``).

    Raises:
        FileNotFoundError: ``spec.model`` is neither a file nor a shipped model's name.
        SpaceMismatchError: it was made for other spaces than the env's.
    """
    if spec.model is None:
        return task.dynamics()
    if env is not None:
        return load_named_model(spec.model, env)
    own = spec.make_env(task)
    try:
        return load_named_model(spec.model, own)
    finally:
        own.close()


def load_named_model(name_or_file: str, env: gym.Env | None = None) -> Any:
    """A model file of any of the package's formats if ``name_or_file`` is one, else the shipped model of that name."""
    from residual_mppi_gym.assets import load_dynamics
    from residual_mppi_gym.trust import load_model_file

    if Path(name_or_file).is_file():
        return load_model_file(name_or_file, env=env)
    return load_dynamics(name_or_file, env=env)


def model_label(name_or_file: str) -> str:
    """A short name for a model: a shipped one's name; a file's stem, or its folder's for ``DIR/model.pt``."""
    path = Path(name_or_file)
    if not path.suffix:
        return name_or_file
    return path.parent.name if path.stem == "model" and path.parent.name else path.stem


def _on_step_trace(report: TaskReport, trace: dict[str, list[float]]) -> Callable[[Any, Any, Any, dict[str, Any]], None] | None:
    if report.trace is None:
        return None
    values = report.trace.values

    def record(obs: Any, action: Any, next_obs: Any, info: dict[str, Any]) -> None:
        for key, value in values(next_obs, info).items():
            trace.setdefault(key, []).append(float(value))

    return record


def _run(
    task: Task,
    env: gym.Env,
    method: Method,
    prior: Any,
    seed: int,
    episode_metrics: dict[str, list[float]] | None = None,
    policy: Any = None,
    user_step: Callable[[Any, Any, Any, dict[str, Any]], None] | None = None,
    start_state: np.ndarray | None = None,
) -> tuple[dict[str, Any], dict[str, list[float]]]:
    """One episode: its result fields and per-step trace; ``episode_metrics`` receives the task's, if it has them.

    ``start_state``: an observation to go on from after the reset (``run_episode``'s).
    """
    report = task_report(task.name)
    trace: dict[str, list[float]] = {}
    record = _on_step_trace(report, trace)
    infos: list[dict[str, Any]] = []

    metrics_hook = report.episode_metrics
    wanted = metrics_hook is not None and episode_metrics is not None

    def on_step(obs: Any, action: Any, next_obs: Any, info: dict[str, Any]) -> None:
        if record is not None:
            record(obs, action, next_obs, info)
        if wanted:
            infos.append(info)
        if user_step is not None:
            user_step(obs, action, next_obs, info)

    result = run_episode(
        env,
        actor(method, env, prior, policy),
        task.addon_reward,
        seed=seed,
        basic_weight=task.basic_weight,
        metric=task.metric[1] if task.metric is not None else None,
        step_addon=task.step_addon,
        on_step=on_step if wanted or user_step is not None else record,
        start_state=start_state,
    )
    if metrics_hook is not None and episode_metrics is not None:
        episode_metrics.update({k: [float(v) for v in values] for k, values in metrics_hook.compute(infos).items()})
    return result.as_dict(), trace


def _set_threads(threads: int) -> None:
    if threads > 0:
        torch.set_num_threads(threads)


# -- the jobs ---------------------------------------------------------------------------------
def _recorded_env(spec: EvalSpec, task: Task, folder: str | os.PathLike[str], prefix: str) -> gym.Env:
    """The run's env rendering ``rgb_array`` frames into an MP4 in ``folder`` (Gymnasium's ``RecordVideo``)."""
    from gymnasium.wrappers import RecordVideo

    from residual_mppi_gym.eval.video import offscreen_rendering, require_video

    require_video()
    offscreen_rendering()
    env = dataclasses.replace(spec, env_kwargs={**spec.env_kwargs, "render_mode": "rgb_array"}).make_env(task)
    return RecordVideo(env, os.fspath(folder), episode_trigger=lambda _: True, name_prefix=prefix, disable_logger=True)


def episode_job(
    spec: EvalSpec,
    method_name: str,
    seed: int,
    model_bytes: bytes | None = None,
    *,
    threads: int = 1,
    video_folder: str | os.PathLike[str] | None = None,
    on_step: Callable[[Any, Any, Any, dict[str, Any]], None] | None = None,
    start_state: np.ndarray | None = None,
) -> dict:
    """Run one evaluation episode of ``method_name`` with reset seed ``seed``, or from a replayed state on.

    Args:
        spec: The run's shared settings.
        method_name: A name in :data:`~residual_mppi_gym.eval.methods.METHODS`.
        seed: The env's reset seed (the planner is reseeded with it too).
        model_bytes: The fine-tuned model (``residual-fewshot`` only).
        threads: Torch threads (0: leave as is).
        video_folder: Record the episode as ``<method>-seed<seed>-episode-0.mp4`` there (the
            ``video`` extra; the env renders ``rgb_array`` frames, which costs time per step).
        on_step: Called after every step with ``(obs, action, next_obs, info)`` (the executed
            action), e.g. to record an episode's states for a replay; it sees what the trace sees.
        start_state: ``(n,)`` an observation of a MuJoCo task to go on from after the seeded reset
            (:func:`~residual_mppi_gym.eval.episodes.restore_observed_state`): a fresh planner from a
            replayed state, for ``spec.max_steps`` steps at most (``None``: the reset's state).

    Returns:
        ``{"method", "seed", "result": EpisodeResult fields, "trace": {key: [per step]}, "wall_s", "host"}``,
        and ``"episode_metrics": {key: [values]}`` for a task whose report has
        :attr:`~residual_mppi_gym.eval.hooks.TaskReport.episode_metrics`.
    """
    _set_threads(threads)
    started = time.perf_counter()
    task, method = get_task(spec.task), METHODS[method_name]
    if video_folder is None:
        env = base = spec.make_env(task)
    else:
        env = base = _recorded_env(spec, task, video_folder, f"{method_name}-seed{seed}")
    dynamics = None
    try:
        prior = load_task_prior(task) if method.needs_prior else None
        dynamics, simulator = planning_model(method, task, base, spec, model_bytes)
        config = planner_config(task, method, **spec.planner_overrides, simulator=simulator) if method.plans else None
        env = build_env(method, task, base, prior, dynamics, config)
        policy = load_trained(spec, method) if method.trained is not None else None
        metrics: dict[str, list[float]] = {}
        result, trace = _run(task, env, method, prior, seed, metrics, policy, on_step, start_state)
    finally:
        env.close()
        if dynamics is not None and hasattr(dynamics, "close"):
            dynamics.close()
    extra = {"episode_metrics": metrics} if task_report(task.name).episode_metrics is not None else {}
    return {
        "method": method_name,
        "seed": seed,
        "result": result,
        "trace": trace,
        **extra,
        "wall_s": round(time.perf_counter() - started, 3),
        "host": socket.gethostname(),
        "pid": os.getpid(),
    }


def collect_job(spec: EvalSpec, *, threads: int = 1) -> bytes:
    """Few-shot stage 1: ``collect_steps`` transitions of the prior sampling its own distribution.

    Full-length episodes (not ``max_steps``): training windows need consecutive steps.

    Returns:
        The bytes of the :class:`~residual_mppi_gym.dynamics.TransitionDataset` file.
    """
    from residual_mppi_gym.wrappers import ExplorationNoiseCollector, collect

    _set_threads(threads)
    task, fewshot = get_task(spec.task), spec.fewshot
    prior = load_task_prior(task)
    prior.set_random_seed(fewshot.seed)
    collector = ExplorationNoiseCollector(task.make_env(**spec.env_kwargs), prior=prior, noise_std=None, seed=fewshot.seed)
    try:
        dataset = collect(collector, prior, fewshot.collect_steps, seed=fewshot.seed, progress=False)
        return _dataset_to_bytes(dataset)
    finally:
        collector.close()


def finetune_job(
    spec: EvalSpec, round_index: int, model_bytes: bytes, data_bytes: bytes, planner_episodes: list[int], *, threads: int = 1
) -> dict:
    """Few-shot stage 2, round ``round_index``: one Residual-MPPI episode, then fine-tune on all data so far.

    The episode (seed ``fewshot.seed + round_index``) plans with the model being tuned, under an
    :class:`~residual_mppi_gym.wrappers.OnlineDynamicsFinetuner` that fine-tunes it at the
    episode's end, over-sampling the planner's own episodes of every round so far.

    Args:
        spec: The run's shared settings.
        round_index: Which round (0-based).
        model_bytes: The model after the previous round (the task's learned model for round 0).
        data_bytes: The dataset after the previous round.
        planner_episodes: Dataset episode ids of the earlier rounds' planner episodes.
        threads: Torch threads (0: leave as is).

    Returns:
        ``{"model": bytes, "data": bytes, "result": EpisodeResult fields, "history": {...},
        "planner_episodes": [...], "wall_s"}``.
    """
    from residual_mppi_gym.wrappers import OnlineDynamicsFinetuner
    from residual_mppi_gym.wrappers.finetune import FINETUNE_DEFAULTS

    _set_threads(threads)
    started = time.perf_counter()
    task, fewshot, method = get_task(spec.task), spec.fewshot, METHODS["residual"]
    base = spec.make_env(task)
    limit = base.spec.max_episode_steps if base.spec is not None and base.spec.max_episode_steps else 1000
    model = model_from_bytes(model_bytes, base)
    dataset = _dataset_from_bytes(data_bytes, base, capacity=fewshot.collect_steps + (fewshot.episodes + 1) * limit + 1)
    prior = load_task_prior(task)
    config = planner_config(task, method, **spec.planner_overrides)
    train = dataclasses.replace(
        FINETUNE_DEFAULTS, max_steps=fewshot.train_steps, eval_every=min(100, fewshot.train_steps), seed=round_index
    )
    tuner = OnlineDynamicsFinetuner(build_env(method, task, base, prior, model, config), model, dataset, config=train)
    tuner.online_episodes.update(int(e) for e in planner_episodes)
    try:
        result, _ = _run(task, tuner, method, prior, fewshot.seed + round_index)
    finally:
        tuner.close()
    history = tuner.histories[-1] if tuner.histories else None
    summary = {
        "steps": history.steps if history else 0,
        "best_step": history.best_step if history else 0,
        "val_loss": history.val if history else [],
        "train_loss": history.train if history else [],
    }
    episodes = sorted(tuner.online_episodes)
    extra = {"fewshot_round": round_index, "fewshot": dataclasses.asdict(fewshot), "task": task.name, "samples": config.samples}
    return {
        "model": model_to_bytes(model, **extra),
        "data": _dataset_to_bytes(dataset),
        "result": result,
        "history": summary,
        "planner_episodes": episodes,
        "wall_s": round(time.perf_counter() - started, 3),
    }
