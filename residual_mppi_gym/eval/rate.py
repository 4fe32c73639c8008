"""A control rate on this machine: the largest ``K`` whose plans keep to the period, and a deadline that holds it.

``residual-mppi bench-row --task halfcheetah --hz 20`` (:func:`measure_rate`): the task's shipped prior and model,
its horizon, ``plans`` planning steps from the states of one prior episode, timed at ``K`` doubling from
``start`` while the 99th-percentile latency stays within the period ``1000/Hz`` ms, then bisected between the last
``K`` that kept it and the first that did not. What it prints:

* per ``K`` timed: median, p99 and max ms per step, and whether p99 is within the period;
* the largest ``K`` that kept it (:attr:`RateResult.largest`), as an ``MPPIConfig(samples=...)``;
* for the task's own ``K``, ``deadline_ms = period − one block`` (``deadline_block`` samples' time, measured
  here): the planner then scores what fits and weights it, so the rate holds whatever else the machine does
  (docs/real_time.md).

Timings are of this process's torch threads on this machine, at the moment they were taken: another job on the
same cores moves them (say so beside any figure).
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from tqdm.auto import tqdm

from residual_mppi_gym.nn.scope import resolve_precision
from residual_mppi_gym.planner.box import ResidualMPPI
from residual_mppi_gym.priors.adapt import as_prior
from residual_mppi_gym.tasks import Task
from residual_mppi_gym.utils.finite import require_finite_action
from residual_mppi_gym.utils.provenance import machine_description

#: ``K`` is rounded to a multiple of this while bisecting.
GRAIN = 64


@dataclass(frozen=True)
class RateRow:
    """The step latency of one ``K``.

    Attributes:
        samples: ``K``.
        median_ms: Median ms per planning step.
        p99_ms: 99th percentile.
        max_ms: Maximum.
        meets: Whether ``p99_ms`` is within the period.
    """

    samples: int
    median_ms: float
    p99_ms: float
    max_ms: float
    meets: bool


@dataclass(frozen=True)
class RateResult:
    """What :func:`measure_rate` measured.

    Attributes:
        task: The task's name.
        hz: The control rate asked for.
        horizon: ``T`` timed.
        threads: Torch threads.
        precision: The planner's precision (resolved).
        machine: :func:`~residual_mppi_gym.utils.provenance.machine_description`.
        rows: One :class:`RateRow` per ``K`` timed (the block's ``K`` included), in increasing ``K``.
        largest: The largest ``K`` timed whose p99 kept to the period (``None``: not even the first).
        task_samples: The task's own ``K``.
        block: ``deadline_block`` of the suggested deadline.
        block_ms: One block's time (the median of a ``K = block`` plan).
    """

    task: str
    hz: float
    horizon: int
    threads: int
    precision: str
    machine: str
    rows: tuple[RateRow, ...]
    largest: int | None
    task_samples: int
    block: int
    block_ms: float

    @property
    def period_ms(self) -> float:
        """``1000 / hz``."""
        return 1000.0 / self.hz

    @property
    def deadline_ms(self) -> float | None:
        """``period − one block`` (``None`` when a block alone does not fit in the period)."""
        deadline = self.period_ms - self.block_ms
        return round(deadline, 1) if deadline > 0 else None

    def table(self) -> str:
        """Markdown: each ``K``'s median, p99 and max, and whether it keeps to the period."""
        lines = [f"| K | median ms | p99 ms | max ms | p99 within {self.period_ms:.3g} ms |", "|---|---|---|---|---|"]
        for r in self.rows:
            lines.append(f"| {r.samples} | {r.median_ms:.3g} | {r.p99_ms:.3g} | {r.max_ms:.3g} | {'yes' if r.meets else 'no'} |")
        return "\n".join(lines)

    def advice(self) -> str:
        """What to run at this rate, in two lines."""
        head = (
            f"{self.task} at {self.hz:g} Hz ({self.period_ms:.3g} ms a step), T={self.horizon}, {self.threads} thread(s), "
            f"{self.precision}, {self.machine}:"
        )
        if self.largest is None:
            first = f"  no K timed keeps to the period (K={self.rows[0].samples}: p99 {self.rows[0].p99_ms:.3g} ms)"
        else:
            first = f"  the largest K whose p99 keeps to it: MPPIConfig(samples={self.largest}, horizon={self.horizon})"
        if self.deadline_ms is None:
            block = f"{self.block} samples ({self.block_ms:.3g} ms)"
            second = f"  one block of {block} does not fit in the period: lower deadline_block"
        else:
            second = (
                f"  or keep K={self.task_samples} under a deadline: MPPIConfig(deadline_ms={self.deadline_ms:g}, "
                f"deadline_block={self.block}) (one block: {self.block_ms:.3g} ms)"
            )
        return "\n".join([head, first, second])


def prior_states(task: Task, prior: Any, count: int, seed: int = 0) -> np.ndarray:
    """``(count, n)`` observations of one prior episode (deterministic actions; a new episode where one ends)."""
    env = task.make_env()
    obs, _ = env.reset(seed=seed)
    states = []
    for _ in range(count):
        states.append(np.asarray(obs, dtype=np.float32))
        action, _ = prior.predict(obs, deterministic=True)
        obs, _, terminated, truncated, _ = env.step(require_finite_action(action, "the prior's action"))
        if terminated or truncated:
            obs, _ = env.reset()
    env.close()
    return np.stack(states)


def time_plans(planner: ResidualMPPI, states: np.ndarray) -> np.ndarray:
    """``(len(states),)`` ms of one ``plan`` from each state (after one warm-up plan)."""
    planner.plan(states[0])
    out = []
    for obs in states:
        started = time.perf_counter()
        planner.plan(obs)
        out.append((time.perf_counter() - started) * 1e3)
    return np.asarray(out)


def measure_rate(
    task: Task,
    hz: float,
    *,
    horizon: int | None = None,
    plans: int = 30,
    start: int = GRAIN,
    max_samples: int = 2**17,
    bisections: int = 3,
    precision: str | None = None,
    block: int | None = None,
    progress: bool = True,
) -> RateResult:
    """Time the task's planner at growing ``K`` and find the largest whose p99 step keeps to ``1000/hz`` ms.

    Args:
        task: A task preset with a shipped prior and model.
        hz: The control rate.
        horizon: ``T`` (default: the task's).
        plans: Planning steps timed per ``K``.
        start: The first ``K``.
        max_samples: ``K`` at most.
        bisections: Bisection steps between the last ``K`` that kept to the period and the first that did not.
        precision: The planner's precision (default: the task's).
        block: ``deadline_block`` of the suggested deadline (default: the task's config's).
        progress: Show a tqdm bar over the ``K`` timed.

    Raises:
        ValueError: ``hz`` not > 0, or bad sizes.
    """
    if not (np.isfinite(hz) and hz > 0):
        raise ValueError(f"hz must be a rate > 0 (steps per second), got {hz!r}")
    for name, value in (("plans", plans), ("start", start), ("max_samples", max_samples)):
        if value < 1:
            raise ValueError(f"{name} must be >= 1, got {value}")
    if bisections < 0:
        raise ValueError(f"bisections must be >= 0, got {bisections}")
    config = task.config
    changes: dict[str, Any] = {"deadline_ms": None}
    if horizon is not None:
        changes["horizon"] = horizon
    if precision is not None:
        changes["precision"] = precision
    if block is not None:
        changes["deadline_block"] = block
    config = dataclasses.replace(config, **changes)
    model_file, model = task.load_prior(), task.dynamics()
    states, prior = prior_states(task, model_file, plans), as_prior(model_file)
    action_space = task.make_env().action_space
    period = 1000.0 / hz
    rows: dict[int, RateRow] = {}
    bar = tqdm(desc=f"bench-row {task.name}", unit=" K timed", disable=not progress, leave=False)

    def timed(samples: int) -> RateRow:
        if samples not in rows:
            planner = ResidualMPPI(prior=prior, dynamics=model, addon_reward=task.addon_reward, action_space=action_space,
                                   config=dataclasses.replace(config, samples=samples))  # fmt: skip
            ms = time_plans(planner, states)
            p99 = float(np.percentile(ms, 99))
            rows[samples] = RateRow(samples, float(np.median(ms)), p99, float(ms.max()), p99 <= period)
            bar.update(1)
            bar.set_postfix_str(f"K={samples}: p99 {p99:.3g} ms")
        return rows[samples]

    try:
        good, bad, samples = None, None, start
        while samples <= max_samples:
            if timed(samples).meets:
                good, samples = samples, samples * 2
            else:
                bad = samples
                break
        if good is not None and bad is not None:
            for _ in range(bisections):
                middle = (good + bad) // 2 // GRAIN * GRAIN
                if middle <= good or middle >= bad:
                    break
                good, bad = (middle, bad) if timed(middle).meets else (good, middle)
        block_row = timed(config.deadline_block)
    finally:
        bar.close()
    resolved = resolve_precision(config.precision, torch.device(config.device))
    return RateResult(
        task=task.name,
        hz=float(hz),
        horizon=config.horizon,
        threads=torch.get_num_threads(),
        precision=str(resolved),
        machine=machine_description(),
        rows=tuple(rows[k] for k in sorted(rows)),
        largest=good,
        task_samples=task.config.samples,
        block=config.deadline_block,
        block_ms=block_row.median_ms,
    )
