"""The harness's scheduler: few-shot stages first, then episodes, every slot of the executor kept busy.

Each result is written to the run directory as soon as its job finishes (an episode file, a
few-shot stage's files), so an interrupted run loses only unfinished jobs. A failed job is
recorded in the :class:`~residual_mppi_gym.eval.harness.RunOutcome` and the others go on.
"""

from __future__ import annotations

import heapq
import itertools
import math
import traceback
from collections import deque
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from residual_mppi_gym.eval import jobs
from residual_mppi_gym.eval.fewshot import FewShotPreparation
from residual_mppi_gym.eval.methods import METHODS
from residual_mppi_gym.eval.rundir import episode_path
from residual_mppi_gym.tasks import Task
from residual_mppi_gym.utils.io import atomic_write_json

if TYPE_CHECKING:
    from residual_mppi_gym.eval.harness import EvalConfig, RunOutcome


@dataclass
class Job:
    """One job: ``fn(*args)`` on an executor, then ``on_done(result)`` (which returns the jobs it unlocks).

    Attributes:
        label: For progress and failure messages (``"residual/3"``, ``"few-shot: round 1"``).
        fn: A plain function a worker runs (:mod:`residual_mppi_gym.eval.jobs`).
        args: Its arguments (``threads=`` is added by the executor).
        on_done: Writes the result and returns further jobs.
        episode: ``(method, seed)`` of an episode job, ``None`` for a few-shot stage.
    """

    label: str
    fn: Callable[..., Any]
    args: tuple[Any, ...]
    on_done: Callable[[Any], list[Job]]
    episode: tuple[str, int] | None = None


def schedule(
    config: EvalConfig,
    task: Task,
    out: Path,
    todo: Iterable[tuple[str, int]],
    executor: Any,
    bar: Any,
    outcome: RunOutcome,
) -> None:
    """Keep every slot busy: few-shot stages first, then episodes; write each result as it comes.

    ``todo`` is iterated lazily (twice: the few-shot method's episodes, then the others), so it
    may be a :class:`~residual_mppi_gym.eval.harness.PendingEpisodes` of any length; a job is made
    only when a slot is free. Its ``rank(episode)``, if it has one, places an episode in the run's
    order (else its index in ``todo``).
    """
    spec = config.spec

    def episode(method: str, seed: int, model: Any = None) -> Job:
        def done(record: dict[str, Any]) -> list[Job]:
            atomic_write_json(episode_path(out, method, seed), {"task": task.name, **record}, sealed=True)
            outcome.ran.append((method, seed))
            total = record["result"]["total"]
            bar.set_postfix_str(f"last {method}/{seed} total {total:.1f}" if math.isfinite(total) else f"last {method}/{seed}")
            bar.update(1)
            return []

        extra = () if model is None else (model,)
        return Job(f"{method}/{seed}", jobs.episode_job, (spec, method, seed, *extra), done, (method, seed))

    def finetuned(ms: tuple[str, int]) -> bool:
        return METHODS[ms[0]].model == "finetuned"

    def fewshot_todo() -> Iterator[tuple[str, int]]:
        return (ms for ms in todo if finetuned(ms))

    if iter(todo) is todo:  # a one-shot iterator: it is walked more than once below
        todo = list(todo)
    rank: Callable[[tuple[str, int]], int]
    if callable(getattr(todo, "rank", None)):
        rank = todo.rank  # type: ignore[attr-defined]
    else:
        places = {ms: i for i, ms in enumerate(todo)}
        rank = places.__getitem__
    # The episodes to start, in order: jobs the finished ones unlock first, then this stream.
    source: Iterator[Job] = (episode(m, s) for m, s in todo if not finetuned((m, s)))
    front: deque[Job] = deque()
    prep = FewShotPreparation(out, spec, task)

    def fewshot_stage() -> list[Job]:
        nonlocal source
        stage = prep.next_stage()
        if stage is None:
            model = executor.put(prep.final.read_bytes())
            ready = (episode(m, s, model) for m, s in fewshot_todo())
            if config.order == "method":
                source = itertools.chain(ready, source)  # next, before the other methods' episodes
            else:  # each in its seed's place among the others
                source = heapq.merge(ready, source, key=lambda job: -1 if job.episode is None else rank(job.episode))
            return []
        label, fn, args = stage

        def done(result: Any) -> list[Job]:
            prep.store(label, result)
            if isinstance(result, dict):
                bar.write(f"{label}: planner episode total {result['result']['total']:.1f} ({result['wall_s']:.0f} s)")
            return fewshot_stage()

        bar.write(f"{label} ...")
        return [Job(label, fn, args, done)]

    if next(fewshot_todo(), None) is not None:
        front.extend(fewshot_stage())

    def next_job() -> Job | None:
        return front.popleft() if front else next(source, None)

    in_flight: dict[Any, Job] = {}
    while True:
        while len(in_flight) < executor.slots and (job := next_job()) is not None:
            in_flight[executor.submit(job.fn, *job.args)] = job
        if not in_flight:
            break
        handle, result, error = executor.wait(list(in_flight))
        job = in_flight.pop(handle)
        if error is None:
            front.extendleft(reversed(job.on_done(result)))
            continue
        text = "".join(traceback.format_exception(error)).strip()
        outcome.failed.append((job.label, text))
        bar.write(f"FAILED {job.label}: {type(error).__name__}: {error}")
        if job.episode is None:  # a few-shot stage: its episodes cannot run
            count = 0
            for method, seed in fewshot_todo():
                outcome.failed.append((f"{method}/{seed}", f"not run: {job.label} failed"))
                count += 1
            bar.update(count)
