"""A run directory's files: ``run.json`` (what the run is) and one file per finished episode.

What the harness writes and the report reads, so that neither imports the other for it::

    run.json                          {"format": RUN_FORMAT, "identity": {...}, "created": ...}, sealed
    episodes/<method>/<seed>.json     one finished episode (EpisodeResult fields, trace), sealed

Both carry the SHA-256 of their content (:mod:`residual_mppi_gym.utils.integrity`), checked as
they are read. :mod:`residual_mppi_gym.eval.harness` re-exports every name here.
"""

from __future__ import annotations

import dataclasses
import datetime as dt
import json
from pathlib import Path
from typing import Any

from residual_mppi_gym.errors import CorruptFileError
from residual_mppi_gym.eval.episodes import EpisodeResult
from residual_mppi_gym.utils.integrity import CHECKSUM_KEY, verify
from residual_mppi_gym.utils.io import atomic_write_json

RUN_FORMAT = "residual_mppi_gym.eval.run/1"
#: The numbers every episode file's ``result`` holds (a file without one is not an episode). The
#: optional ones, which files written before them lack, are :data:`OPTIONAL_RESULT_FIELDS`.
OPTIONAL_RESULT_FIELDS: tuple[str, ...] = (
    "terminated",
    "deadline_misses",
    "samples_used_median",
    "samples_used_min",
    "effort",
)
RESULT_FIELDS = tuple(f.name for f in dataclasses.fields(EpisodeResult) if f.name not in OPTIONAL_RESULT_FIELDS)


class RunDirMismatchError(ValueError):
    """A run directory was made with another configuration than the one asked for."""


# -- what a run is --------------------------------------------------------------------------
def _flatten(obj: Any, prefix: str = "") -> dict[str, Any]:
    if isinstance(obj, dict) and obj:
        out: dict[str, Any] = {}
        for key, value in obj.items():
            out.update(_flatten(value, f"{prefix}{key}."))
        return out
    return {prefix.rstrip("."): obj}


#: Identity entries that only some runs use, ``None`` in a run that does not
#: (:func:`~residual_mppi_gym.eval.harness.run_identity`): the prior's hashes (no method needs
#: the prior), the learned model's fingerprint (no method plans with it) and the few-shot
#: settings (no ``residual-fewshot``) and the trained baselines' folders and hashes (no
#: ``residual-sac``/``fulltask-sac``). A later run that uses one fills it in. Every other entry
#: is a setting, ``None`` included (``max_steps=None`` is the env's own episode length, not
#: "unset"), and must match.
OPTIONAL_IDENTITY: tuple[str, ...] = ("prior", "learned_model", "fewshot", "rl_baselines")


#: Optional entries that are a dict of independent members (the trained baselines by method
#: name): a run that evaluates some of them must agree on those it shares with the run
#: directory, and adds the others (Residual-SAC one session, Fulltask-SAC the next).
PER_MEMBER_IDENTITY: tuple[str, ...] = ("rl_baselines",)


#: Settings recorded only since a later version of the package, and the value every run before
#: them had: a run directory that lacks one was made with that value (``planner.precision`` and
#: ``planner.compile`` arrived with issue 15; every earlier run planned in float32, uncompiled; the
#: do-no-harm options with issue 39, every earlier run planning the paper's objective; the deadline
#: with issue 40, every earlier run scoring all its samples).
ADDED_LATER: dict[tuple[str, str], Any] = {
    ("planner", "precision"): "fp32",
    ("planner", "compile"): False,
    ("planner", "termination"): "ignore",
    ("planner", "termination_penalty"): 0.0,
    ("planner", "value_weight"): 0.0,
    ("planner", "uncertainty_penalty"): 0.0,
    ("planner", "uncertainty_threshold"): None,
    ("planner", "value_margin"): None,
    ("planner", "value_floor"): None,
    ("planner", "do_no_harm"): False,
    ("planner", "deadline_ms"): None,
    ("planner", "deadline_block"): 1024,
    ("planner", "warm_start"): False,
    ("planner", "iterations"): 1,
}


def with_later_defaults(identity: dict[str, Any], asked: dict[str, Any] | None = None) -> dict[str, Any]:
    """``identity`` with each :data:`ADDED_LATER` setting it lacks filled in with the value it had.

    With ``asked``, only the settings ``asked`` records are filled in (a setting neither records
    is nothing to compare).
    """
    out = dict(identity)
    for (section, key), value in ADDED_LATER.items():
        if asked is not None and not (isinstance(asked.get(section), dict) and key in asked[section]):
            continue
        if isinstance(out.get(section), dict) and key not in out[section]:
            out[section] = {**out[section], key: value}
    return out


class _Absent:
    def __repr__(self) -> str:
        return "nothing (no such entry)"


_ABSENT = _Absent()


def merge_identity(stored: dict[str, Any], asked: dict[str, Any], where: str) -> dict[str, Any]:
    """``stored`` with the :data:`OPTIONAL_IDENTITY` entries it left ``None`` filled from ``asked``.

    Every other entry must be the same in both, ``None`` being a value like any other, and an
    entry only one of them records is a difference too (a run directory made by another
    version of the package), except the :data:`ADDED_LATER` settings, which a run directory
    made before them is read as having had. An optional entry that ``asked`` leaves ``None`` (this run does
    not use it) is kept as stored. A :data:`PER_MEMBER_IDENTITY` entry is compared member by member:
    the members both record must match, and the union is kept.

    Raises:
        RunDirMismatchError: listing every entry where they differ.
    """
    stored = with_later_defaults(stored, asked)
    merged = dict(stored)
    diffs = []
    for key in sorted(set(stored) | set(asked)):
        old, new = stored.get(key, _ABSENT), asked.get(key, _ABSENT)
        if key in OPTIONAL_IDENTITY:
            if new is None or new is _ABSENT:  # this run does not use it
                continue
            if old is None or old is _ABSENT:  # the runs before did not
                merged[key] = new
                continue
            if key in PER_MEMBER_IDENTITY and isinstance(old, dict) and isinstance(new, dict):
                # each member on its own: one evaluated before keeps its record, a new one joins
                merged[key] = {**old, **new}
                shared = old.keys() & new.keys()
                old, new = ({name: old[name] for name in shared}, {name: new[name] for name in shared})
        if old is _ABSENT or new is _ABSENT or old != new:
            flat_old = {key: old} if old is _ABSENT else _flatten(old, f"{key}.")
            flat_new = {key: new} if new is _ABSENT else _flatten(new, f"{key}.")
            for sub in sorted(set(flat_old) | set(flat_new)):
                got, wanted = flat_old.get(sub, _ABSENT), flat_new.get(sub, _ABSENT)
                if got is _ABSENT or wanted is _ABSENT or got != wanted:
                    diffs.append(f"  {sub}: run dir has {got!r}, this run asks for {wanted!r}")
    if diffs:
        raise RunDirMismatchError(
            f"{where} was made with another configuration:\n"
            + "\n".join(diffs)
            + "\nits episodes would not be comparable: use another --out, or rerun with the settings it was made with"
        )
    return merged


def read_run(path: str | Path) -> dict[str, Any]:
    """The content of a ``run.json`` (its checksum checked and removed).

    Raises:
        RunDirMismatchError: it is not a run description (unreadable JSON, no ``identity``).
        CorruptFileError: its content does not match the checksum it carries (edited or
            damaged after it was written).
    """
    try:
        stored = json.loads(Path(path).read_text())
        if not isinstance(stored, dict) or not isinstance(stored["identity"], dict):
            raise TypeError(f"expected a JSON object with an 'identity' object, got {type(stored).__name__}")
    except (ValueError, KeyError, TypeError, UnicodeDecodeError) as exc:
        raise RunDirMismatchError(f"{path} is not a run description ({exc}); use another --out") from exc
    verify(stored, path, "run description")
    stored.pop(CHECKSUM_KEY, None)
    return stored


def open_run_dir(out: Path, identity: dict[str, Any]) -> dict[str, Any]:
    """Create ``out/run.json``, or check an existing one matches ``identity``; returns what is stored.

    ``run.json`` carries the SHA-256 of its content (``"sha256"``), checked here.

    Raises:
        RunDirMismatchError: if ``out`` was made with another configuration, or holds episodes
            but no ``run.json``.
        CorruptFileError: ``run.json`` does not match its checksum (it was edited or damaged).
    """
    path = out / "run.json"
    now = dt.datetime.now(dt.timezone.utc).isoformat(timespec="seconds")
    if path.exists():
        stored = read_run(path)
        stored_identity = stored["identity"]
        merged = merge_identity(stored_identity, identity, str(out))
        if merged != stored_identity:
            atomic_write_json(path, {**stored, "identity": merged, "updated": now}, sealed=True)
        return merged
    if (out / "episodes").exists():
        raise RunDirMismatchError(f"{out} holds episodes but no run.json, so what made them is unknown; use another --out")
    atomic_write_json(path, {"format": RUN_FORMAT, "identity": identity, "created": now}, sealed=True)
    return identity


# -- episode files --------------------------------------------------------------------------
def episode_path(out: Path, method: str, seed: int) -> Path:
    """``out/episodes/<method>/<seed>.json``."""
    return Path(out) / "episodes" / method / f"{seed}.json"


def read_episode(path: Path, method: str | None = None, seed: int | None = None) -> dict[str, Any] | None:
    """The episode record at ``path``, or ``None`` if it is missing, unreadable or not for ``(method, seed)``.

    Episode files carry the SHA-256 of their content (``"sha256"``, removed from the record
    returned). One that parses but does not match it was edited or damaged after the run wrote
    it: that is reported, never silently reused nor silently rerun over. A JSON object without a
    checksum is refused too (an old file, or a damaged checksum entry), except inside
    :func:`~residual_mppi_gym.utils.integrity.allow_unverified`; one cut off mid-write (not JSON)
    is ``None``, an episode to run again.

    Raises:
        CorruptFileError: the file's content does not match its checksum, or it carries none
            (naming the file).
    """
    try:
        record = json.loads(Path(path).read_text())
    except (OSError, ValueError):
        return None
    if isinstance(record, dict):
        try:
            verify(record, path, "episode")
        except CorruptFileError as exc:
            if CHECKSUM_KEY not in record:
                raise  # carries none: verify's own message says what to do
            raise CorruptFileError(
                f"{path}: this episode file does not match its SHA-256 checksum, so it was edited or damaged "
                "after the run wrote it; restore it, or delete it to run the episode again (rerun the same "
                "evaluate command)"
            ) from exc
        record.pop(CHECKSUM_KEY, None)
    if not isinstance(record, dict) or not isinstance(record.get("result"), dict):
        return None
    result = record["result"]
    if not all(isinstance(result.get(k), (int, float)) for k in RESULT_FIELDS):
        return None
    if (method is not None and record.get("method") != method) or (seed is not None and record.get("seed") != seed):
        return None
    return record
