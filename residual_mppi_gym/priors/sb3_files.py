"""SB3 model zips, loaded without running code from them.

**Why.** An SB3 ``model.zip`` stores some of its class parameters (the policy class, the
spaces, schedules, buffers, ...) as base64 *cloudpickle* inside its ``data`` JSON, and SB3's
``load`` unpickles every such entry; a ``VecNormalize`` ``.pkl`` is a pickle. Unpickling runs
whatever the file says, so loading either from an untrusted source executes its code.

**The safe path** (every shipped prior):

* :func:`load_model_safely` reads the zip's ``data`` JSON itself (``zipfile`` + ``json``, no
  pickle) and hands SB3's ``load`` a ``custom_objects`` entry for *every* serialized entry, so SB3
  unpickles none of them. The values are rebuilt from plain data (the prior manifest's ``"sb3"``
  section, written by :func:`describe_model`): the spaces (:func:`space_description`), the
  policy class (by its alias in the algorithm's ``policy_aliases``), ``policy_kwargs`` in JSON
  form (classes named from the allowlists of :mod:`~residual_mppi_gym.priors.allowlists`),
  constant schedules as numbers, buffer classes from its ``BUFFER_CLASSES``, ``train_freq`` as
  ``[n, unit]``; anything else serialized (the last observation, episode-info deques, action
  noise: not needed to act) becomes ``None``. The zip
  is read once into memory, so SB3 parses the very bytes that were checked. The ``.pth``
  entries (weights, optimizer states) are loaded by SB3 with ``torch.load(weights_only=True)``
  (SB3 >= 2.3; checked in 2.9.2's ``save_util.load_from_zip_file``), which unpickles no code.

**User paths.** Loading an SB3 zip from a path the package does not ship goes through SB3's own
loader; it needs ``trusted=True`` and raises :class:`~residual_mppi_gym.errors.UntrustedFileError`
otherwise (:func:`require_trusted`). The ``VecNormalize`` statistics beside a model are
:mod:`~residual_mppi_gym.priors.statistics_files`; a user folder's files, found by
:mod:`~residual_mppi_gym.priors.folders`, load through :func:`~residual_mppi_gym.priors.loading.load_user_files`.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import zipfile
from collections import OrderedDict
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from residual_mppi_gym.errors import CorruptFileError, UntrustedFileError
from residual_mppi_gym.priors.allowlists import BUFFER_CLASSES, policy_kwargs_from_plain, policy_kwargs_to_plain, to_plain
from residual_mppi_gym.utils.integrity import verify_file
from residual_mppi_gym.utils.spaces import space_to_dict

#: The format tag of a manifest's ``"sb3"`` section (:func:`describe_model`).
SB3_FORMAT = "residual_mppi_gym.sb3_model/1"

#: Why a file that unpickles needs ``trusted=True``: the end of every refusal's message.
TRUST_HINT = (
    "SB3 model zips (their pickled 'data' entries) and pickles such as a VecNormalize .pkl can execute "
    "arbitrary code when loaded; pass trusted=True (--trusted on the command line) only for files you made or trust"
)


# -- trust -------------------------------------------------------------------------------------
def require_trusted(path: str | os.PathLike[str], what: str, trusted: bool) -> None:
    """Raise :class:`UntrustedFileError` naming ``path`` unless ``trusted``.

    Args:
        path: The file (or folder) about to be loaded.
        what: What it is, for the message (``"SB3 model"``, ``"VecNormalize pickle"``, ...).
        trusted: The caller's explicit permission.
    """
    if trusted is not True:
        raise UntrustedFileError(f"refusing to load the {what} {os.fspath(path)!r} without trusted=True: {TRUST_HINT}")


# -- spaces ------------------------------------------------------------------------------------
def space_description(space: gym.spaces.Box | gym.spaces.Dict) -> dict[str, Any]:
    """A JSON-able description of a Box or Dict-of-Box space, dtype included (:func:`space_to_dict`)."""
    return space_to_dict(space)


def space_from_description(stored: Mapping[str, Any], what: str = "space") -> gym.spaces.Box | gym.spaces.Dict:
    """The space :func:`space_description` describes, in its recorded dtype (a Dict keeps its key order).

    Raises:
        CorruptFileError: ``stored`` describes no Box or Dict of Boxes.
    """
    try:
        if str(stored.get("type", "Box")) == "Dict":
            parts = stored["spaces"]
            if not isinstance(parts, Mapping):
                raise TypeError(f"'spaces' should be a dict, got {type(parts).__name__}")
            return gym.spaces.Dict(OrderedDict((str(k), space_from_description(v, f"{what}[{k!r}]")) for k, v in parts.items()))
        dtype = np.dtype(str(stored.get("dtype", "float32")))
        if dtype.kind != "f":
            raise TypeError(f"only floating Boxes are stored, got dtype {dtype}")
        low, high = np.array(stored["low"], dtype=dtype), np.array(stored["high"], dtype=dtype)
        if list(low.shape) != list(stored["shape"]) or low.shape != high.shape:
            raise ValueError(f"bounds of shape {low.shape}/{high.shape} for a Box of shape {stored['shape']}")
        return gym.spaces.Box(low, high, dtype=dtype)
    except CorruptFileError:
        raise
    except (KeyError, TypeError, ValueError, AttributeError) as exc:
        raise CorruptFileError(
            f"the stored {what} is not a Box or Dict-of-Box description ({type(exc).__name__}: {exc})"
        ) from exc


# -- the zip's data JSON -------------------------------------------------------------------------
def read_zip_data(blob: bytes, source: str) -> dict[str, Any]:
    """The ``data`` JSON of an SB3 zip held in memory, parsed with ``json`` (nothing unpickled).

    Raises:
        CorruptFileError: not a zip, no ``data`` entry, or not a JSON object.
    """
    try:
        with zipfile.ZipFile(io.BytesIO(blob)) as archive:
            data = json.loads(archive.read("data").decode())
    except (zipfile.BadZipFile, KeyError, UnicodeDecodeError, json.JSONDecodeError, OSError) as exc:
        raise CorruptFileError(f"{source} is not a readable SB3 model zip ({type(exc).__name__}: {exc})") from exc
    if not isinstance(data, dict):
        raise CorruptFileError(f"{source}: the zip's 'data' should be a JSON object, got {type(data).__name__}")
    return data


def serialized_keys(data: Mapping[str, Any]) -> list[str]:
    """The entries of a zip's ``data`` JSON that SB3 would unpickle (those with a ``":serialized:"`` field)."""
    return [key for key, item in data.items() if isinstance(item, Mapping) and ":serialized:" in item]


def _policy_alias(algo_cls: type[Any], policy_class: type[Any]) -> str:
    aliases: dict[str, type[Any]] = getattr(algo_cls, "policy_aliases", {})
    for name, cls in aliases.items():
        if cls is policy_class:
            return name
    raise ValueError(
        f"{algo_cls.__name__}'s policy class {policy_class.__module__}.{policy_class.__qualname__} is not one of its "
        f"policy aliases {sorted(getattr(algo_cls, 'policy_aliases', {}))}: it cannot be named in plain data"
    )


def _constant(schedule: Any, what: str) -> float | None:
    """A constant schedule (or number) as its value; ``None`` stays ``None``."""
    if schedule is None:
        return None
    if isinstance(schedule, (int, float)):
        return float(schedule)
    values = {float(schedule(p)) for p in (1.0, 0.5, 0.0)}
    if len(values) != 1:
        raise ValueError(f"{what} is not a constant schedule (values {sorted(values)}): it cannot be stored as plain data")
    return values.pop()


def _buffer_name(cls: type[Any] | None, what: str) -> str | None:
    if cls is None:
        return None
    for name, known in BUFFER_CLASSES.items():
        if known is cls:
            return name
    raise ValueError(f"{what} = {cls.__module__}.{cls.__qualname__} is not one of {sorted(BUFFER_CLASSES)}")


def _train_freq(freq: Any) -> list[Any]:
    return [int(freq.frequency), str(getattr(freq.unit, "value", freq.unit))]


_ENCODERS: dict[str, Any] = {
    "learning_rate": lambda model, v: _constant(v, "learning_rate"),
    "lr_schedule": lambda model, v: _constant(v, "lr_schedule"),
    "clip_range": lambda model, v: _constant(v, "clip_range"),
    "clip_range_vf": lambda model, v: _constant(v, "clip_range_vf"),
    "replay_buffer_class": lambda model, v: _buffer_name(v, "replay_buffer_class"),
    "rollout_buffer_class": lambda model, v: _buffer_name(v, "rollout_buffer_class"),
    "replay_buffer_kwargs": lambda model, v: to_plain(v, "replay_buffer_kwargs"),
    "rollout_buffer_kwargs": lambda model, v: to_plain(v, "rollout_buffer_kwargs"),
    "train_freq": lambda model, v: _train_freq(v),
}


def describe_model(model: Any, zip_file: str | os.PathLike[str] | bytes) -> dict[str, Any]:
    """The plain data that rebuilds every pickled entry of ``zip_file``'s ``data`` (a manifest's ``"sb3"``).

    Args:
        model: The SB3 model the zip was saved from (or a trusted load of it).
        zip_file: Its ``model.zip`` (path or bytes): which entries are serialized is read from it.

    Returns:
        ``{"format", "policy_class", "observation_space", "action_space", "policy_kwargs", ...}``:
        the policy alias, the spaces, ``policy_kwargs`` in JSON form and, for each other
        serialized entry :func:`load_model_safely` rebuilds, its plain value.

    Raises:
        ValueError: something the zip pickles cannot be named in plain data (a custom policy or
            activation class, a non-constant schedule, ...).
    """
    blob = zip_file if isinstance(zip_file, bytes) else Path(zip_file).read_bytes()
    data = read_zip_data(blob, "the model zip")
    out: dict[str, Any] = {
        "format": SB3_FORMAT,
        "policy_class": _policy_alias(type(model), model.policy_class),
        "observation_space": space_description(model.observation_space),
        "action_space": space_description(model.action_space),
        "policy_kwargs": policy_kwargs_to_plain(model.policy_kwargs),
    }
    for key in serialized_keys(data):
        if key in _ENCODERS:
            out[key] = _ENCODERS[key](model, getattr(model, key, None))
    return out


# -- rebuilding the serialized entries -------------------------------------------------------------
def _decode_buffer(name: Any, source: str) -> type[Any] | None:
    if name is None:
        return None
    if name not in BUFFER_CLASSES:
        raise CorruptFileError(f"{source}: buffer class {name!r} is not one of {sorted(BUFFER_CLASSES)}")
    return BUFFER_CLASSES[name]


def _decode_number(value: Any, source: str, key: str) -> float | None:
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise CorruptFileError(f"{source}: {key} should be a number, got {value!r}")
    return float(value)


def _decode_train_freq(value: Any, source: str) -> Any:
    from stable_baselines3.common.type_aliases import TrainFreq, TrainFrequencyUnit

    try:
        freq, unit = value
        if isinstance(freq, bool) or not isinstance(freq, int):
            raise ValueError(f"frequency {freq!r} is not an integer")
        return TrainFreq(freq, TrainFrequencyUnit(unit))
    except (TypeError, ValueError) as exc:
        raise CorruptFileError(f"{source}: train_freq should be [n, 'step' | 'episode'], got {value!r} ({exc})") from exc


def _decode_schedule(value: Any, source: str, key: str) -> Any:
    from stable_baselines3.common.utils import FloatSchedule

    number = _decode_number(value, source, key)
    return None if number is None else FloatSchedule(number)


def _decode_plain_dict(value: Any, source: str, key: str) -> dict[str, Any]:
    if not isinstance(value, Mapping):
        raise CorruptFileError(f"{source}: {key} should be a dict, got {value!r}")
    return dict(value)


#: Entries SB3 cannot rebuild a model without; the manifest must give them when the zip pickles them.
_REQUIRED = ("policy_class", "observation_space", "action_space", "policy_kwargs", "learning_rate", "clip_range", "train_freq")


def _decode(key: str, value: Any, algo_cls: type[Any], source: str) -> Any:
    if key == "policy_class":
        aliases = getattr(algo_cls, "policy_aliases", {})
        if value not in aliases:
            raise CorruptFileError(f"{source}: policy_class {value!r} is not one of {algo_cls.__name__}'s {sorted(aliases)}")
        return aliases[value]
    if key in ("observation_space", "action_space"):
        return space_from_description(value, f"{source}'s {key}")
    if key == "policy_kwargs":
        return policy_kwargs_from_plain(value, source)
    if key in ("learning_rate", "clip_range", "clip_range_vf"):
        return _decode_number(value, source, key)  # SB3's _setup_model makes the schedules of these numbers
    if key == "lr_schedule":
        return _decode_schedule(value, source, key)
    if key in ("replay_buffer_class", "rollout_buffer_class"):
        return _decode_buffer(value, source)
    if key in ("replay_buffer_kwargs", "rollout_buffer_kwargs"):
        return _decode_plain_dict(value, source, key)
    if key == "train_freq":
        return _decode_train_freq(value, source)
    return None  # not needed to act: the last observation, episode-info deques, action noise, ...


def _check_space_fields(data: Mapping[str, Any], key: str, space: Any, source: str) -> None:
    """The shape and dtype the zip's JSON shows for a serialized Box must be the manifest's."""
    item = data.get(key)
    if not isinstance(space, gym.spaces.Box) or not isinstance(item, Mapping):
        return
    shape, dtype = item.get("_shape"), item.get("dtype")
    if (shape is not None and list(shape) != list(space.shape)) or (dtype is not None and str(dtype) != str(space.dtype)):
        raise CorruptFileError(
            f"{source}: the zip's {key} is a Box of shape {shape} and dtype {dtype}, its manifest describes one of shape "
            f"{list(space.shape)} and dtype {space.dtype}: they were written for different models"
        )


def safe_custom_objects(
    data: Mapping[str, Any], description: Mapping[str, Any], algo_cls: type[Any], source: str
) -> dict[str, Any]:
    """``custom_objects`` for SB3's ``load`` replacing *every* serialized entry of ``data``.

    Args:
        data: The zip's ``data`` JSON (:func:`read_zip_data`).
        description: The plain data (:func:`describe_model`, a manifest's ``"sb3"``).
        algo_cls: The SB3 algorithm class (its ``policy_aliases`` name the policy class).
        source: The file, for messages.

    Raises:
        CorruptFileError: the description is of another format, lacks an entry SB3 needs, or
            names something outside the allowlists.
    """
    if not isinstance(description, Mapping) or description.get("format") != SB3_FORMAT:
        got = description.get("format") if isinstance(description, Mapping) else type(description).__name__
        raise CorruptFileError(f"{source}: its manifest's 'sb3' section should have format {SB3_FORMAT!r}, got {got!r}")
    objects: dict[str, Any] = {}
    for key in serialized_keys(data):
        if key in description:
            objects[key] = _decode(key, description[key], algo_cls, source)
        elif key in _REQUIRED:
            raise CorruptFileError(
                f"{source}: the zip pickles {key!r} and its manifest's 'sb3' section gives no plain value for it; "
                "rewrite the manifest with describe_model(), or load the file with trusted=True"
            )
        else:
            objects[key] = None
        _check_space_fields(data, key, objects[key], source)
    if "policy_kwargs" in data and "policy_kwargs" not in objects and "policy_kwargs" in description:
        if data["policy_kwargs"] != description["policy_kwargs"]:
            raise CorruptFileError(
                f"{source}: the zip's policy_kwargs {data['policy_kwargs']!r} differ from its manifest's "
                f"{description['policy_kwargs']!r}: they were written for different models"
            )
    return objects


def load_model_safely(
    path: str | os.PathLike[str],
    algo_cls: type[Any],
    description: Mapping[str, Any],
    *,
    device: str = "cpu",
    sha256: str | None = None,
) -> Any:
    """Load an SB3 ``model.zip`` with nothing unpickled (see the module docstring).

    Args:
        path: The zip.
        algo_cls: Its SB3 algorithm class.
        description: Plain data for every serialized entry (:func:`describe_model`).
        device: Torch device of the policy.
        sha256: If given, the zip's bytes must have this SHA-256.

    Raises:
        CorruptFileError: the zip is damaged, altered (``sha256``), or does not match ``description``.
    """
    path = Path(path)
    if sha256 is not None:
        verify_file(path, sha256, "SB3 model")
    blob = path.read_bytes()
    if sha256 is not None and hashlib.sha256(blob).hexdigest() != sha256:  # the bytes SB3 will parse
        raise CorruptFileError(f"{path}: changed while it was being loaded; its SHA-256 no longer matches its manifest")
    objects = safe_custom_objects(read_zip_data(blob, str(path)), description, algo_cls, str(path))
    try:
        return algo_cls.load(io.BytesIO(blob), device=device, custom_objects=objects)
    except (ValueError, RuntimeError, KeyError, AssertionError) as exc:
        raise CorruptFileError(f"{path}: SB3 could not rebuild the model ({type(exc).__name__}: {exc})") from exc


def load_model_trusted(path: str | os.PathLike[str], algo_cls: type[Any], *, trusted: bool, device: str = "cpu") -> Any:
    """SB3's own ``load`` of a zip the caller trusts (it unpickles the zip's serialized entries).

    Raises:
        UntrustedFileError: without ``trusted=True``.
        FileNotFoundError: no such file.
    """
    require_trusted(path, "SB3 model", trusted)
    if not Path(path).is_file():
        raise FileNotFoundError(f"expected an SB3 model zip at {os.fspath(path)!r}, got no such file")
    try:
        return algo_cls.load(path, device=device)
    except (TypeError, KeyError, ValueError, AttributeError) as exc:
        saved_by = saving_algorithm(path)
        if saved_by is not None and saved_by != algo_cls.__name__.upper():
            raise ValueError(
                f"{os.fspath(path)!r} was saved by {saved_by} (its policy class is {saved_by}'s), not {algo_cls.__name__}: "
                f"pass algo={saved_by!r}"
            ) from exc
        raise


def saving_algorithm(path: str | os.PathLike[str]) -> str | None:
    """The algorithm whose policy an SB3 zip holds, from its ``data`` entry's plain JSON (nothing unpickled).

    SB3 records the policy class's module (``stable_baselines3.sac.policies``): the algorithm is its folder,
    upper-cased (``"SAC"``; ``sb3_contrib.tqc.policies`` gives ``"TQC"``). ``None`` where the zip says nothing
    readable.
    """
    try:
        module = read_zip_data(Path(path).read_bytes(), os.fspath(path))["policy_class"]["__module__"]
    except (OSError, CorruptFileError, KeyError, TypeError):
        return None
    parts = str(module).split(".")
    return parts[-2].upper() if len(parts) >= 3 and parts[-1] == "policies" else None
