"""The few-shot preparation of ``residual-fewshot``: collect, then fine-tune round by round, each stage resumable.

The harness's scheduler (:mod:`residual_mppi_gym.eval.scheduling`) asks :meth:`FewShotPreparation.next_stage`
for the next job and hands its result to :meth:`FewShotPreparation.store`, which writes the stage's files
into the run directory.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

from residual_mppi_gym.errors import CorruptFileError
from residual_mppi_gym.eval import jobs
from residual_mppi_gym.eval.jobs import EvalSpec
from residual_mppi_gym.tasks import Task
from residual_mppi_gym.utils.integrity import read_sealed_json
from residual_mppi_gym.utils.io import atomic_write_bytes, atomic_write_json

#: The files of a finished round (``done.json`` is written last).
ROUND_FILES = ("model.pt", "data.npz", "done.json")


class FewShotPreparation:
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
        """Whether the fine-tuned model is saved (nothing left to run)."""
        return self.final.exists()

    def _rounds_done(self) -> int:
        """Rounds whose three files are all there, counted from round 0.

        A round whose ``done.json`` is there without its model or data (a run directory
        committed with the round records only: the model and data of each round are ~1 MB and
        only ``fewshot_model.pt`` is kept) counts as not done, so it runs again and its record
        is rewritten; the rounds after it then follow from the new one.
        """
        done = 0
        while all((self.dir / f"round_{done}" / name).exists() for name in ROUND_FILES):
            done += 1
        record = self.dir / f"round_{done}" / "done.json"
        if record.exists() and not self.ready():
            missing = [name for name in ROUND_FILES if not (record.parent / name).exists()]
            print(f"{record.parent}: {', '.join(missing)} missing beside its done.json: running round {done} again", flush=True)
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
                model_bytes, episodes = jobs.model_to_bytes(jobs.learned_model(self.spec, self.task)), []
                data = (self.dir / "data.npz").read_bytes()
            else:
                last = self.dir / f"round_{done - 1}"
                model_bytes, data = (last / "model.pt").read_bytes(), (last / "data.npz").read_bytes()
                episodes = read_round_record(last / "done.json")["planner_episodes"]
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


def read_round_record(path: Path) -> dict[str, Any]:
    """A round's ``done.json`` (its checksum checked and removed).

    It carries the SHA-256 of its content; one without it (in a run directory begun before
    checksums existed) is read as it is, as episode files are (:func:`read_episode`).

    Raises:
        CorruptFileError: it is not the record a round writes, or does not match its checksum
            (naming the file).
    """
    redo = f"delete {path.parent} to run that round again"
    mismatch = (
        "this few-shot round record does not match its SHA-256 checksum, so it was edited or damaged after the run "
        f"wrote it; restore it, or {redo}"
    )
    record = read_sealed_json(path, "few-shot round record", redo, mismatch)
    if not isinstance(record.get("planner_episodes"), list):
        raise CorruptFileError(f"{path}: not a few-shot round record (no 'planner_episodes' list); {redo}")
    return record
