"""The file of a :class:`~residual_mppi_gym.ResidualMPPIPolicy`: everything that is data, in one zip.

:meth:`ResidualMPPIPolicy.save <residual_mppi_gym.ResidualMPPIPolicy.save>` writes, and
:meth:`ResidualMPPIPolicy.load <residual_mppi_gym.ResidualMPPIPolicy.load>` reads, through
:func:`write_policy_file` and :func:`read_policy_file`. The rewards are code, not data: they are
recorded by name only (a hint for the reader) and passed again on load.

**One zip, as SB3 saves one.** A policy is a single file (``policy.save("pendulum_policy")``
writes ``pendulum_policy.zip``, as SB3's ``model.save`` does), written atomically as a whole
(:func:`~residual_mppi_gym.utils.io.atomic_path`): a crash leaves the old file or the new one,
never a folder holding half of each, which a folder of several files could not promise. Its
members (read by name, never extracted as paths the file chooses):

* ``manifest.json``: the format tag :data:`POLICY_FORMAT`, the package versions and the SHA-256
  of every other member (:func:`~residual_mppi_gym.utils.pipeline.write_manifest`);
* ``config.json``: the :class:`~residual_mppi_gym.MPPIConfig`, field by field (``dtype`` by name);
* ``policy.json``: the env's observation and action spaces (dtypes included; a ``Dict`` keeps its
  key order), the opt-in ``safe_action``, the rewards' names, how the prior and the model are stored;
* ``prior/model.zip`` (+ ``prior/vecnormalize.npz``): an SB3 prior as SB3 saves it, and the plain
  data that rebuilds every pickled entry of its ``data`` JSON
  (:func:`~residual_mppi_gym.priors.sb3_files.describe_model`), so it loads with nothing
  unpickled (:func:`~residual_mppi_gym.priors.sb3_files.load_model_safely`); its ``VecNormalize``
  statistics as arrays. A prior whose classes cannot be named in plain data (a custom policy
  class, a non-constant schedule) is saved all the same and then needs ``trusted=True`` to load;
* ``dynamics.pt``: a model with a file format of its own (``MLPDynamics``, ``SplitStateDynamics``;
  :func:`~residual_mppi_gym.trust.load_model_file` reads it back by its format tag).
  A model class whose instances hold no parameters of their own (``PendulumDynamics()``) is
  recorded by its import path instead; importing a module outside this package runs its code, so
  such a path needs ``trusted=True``.

**What is refused, and how.** A member that differs from the SHA-256 its manifest records, a
damaged zip, or an entry that reads as nothing this module wrote raises
:class:`~residual_mppi_gym.errors.CorruptFileError` naming the file and the member; an ``env`` of
other spaces than the saved ones :class:`~residual_mppi_gym.errors.SpaceMismatchError`; anything
that would unpickle or import outside the package without ``trusted=True``
:class:`~residual_mppi_gym.errors.UntrustedFileError`, before it is read. Saving refuses, before
anything is written, what is code rather than data: a
:class:`~residual_mppi_gym.priors.TorchPrior` (its distribution function), a model function or a
model class with parameters of its own and no file format.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
import os
import tempfile
import types
import zipfile
import zlib
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from residual_mppi_gym.errors import CorruptFileError, UntrustedFileError
from residual_mppi_gym.planner.config import MPPIConfig
from residual_mppi_gym.priors import sb3_files, statistics_files
from residual_mppi_gym.priors.algorithms import ALGOS, algo_class
from residual_mppi_gym.priors.base import PriorPolicy
from residual_mppi_gym.priors.sb3 import SB3Prior
from residual_mppi_gym.trust import DYNAMICS_CLASS, import_object, load_model_file, model_class
from residual_mppi_gym.utils.integrity import CHECKSUM_KEY, content_digest, verify
from residual_mppi_gym.utils.io import atomic_path
from residual_mppi_gym.utils.pipeline import config_from_args, write_manifest
from residual_mppi_gym.utils.spaces import check_space_dict, space_to_dict
from residual_mppi_gym.utils.torch_files import load_payload

#: The format tag of a policy file's manifest.
POLICY_FORMAT = "residual_mppi_gym.ResidualMPPIPolicy/1"
MANIFEST, CONFIG, POLICY = "manifest.json", "config.json", "policy.json"
PRIOR_ZIP, PRIOR_STATS, DYNAMICS = "prior/model.zip", "prior/vecnormalize.npz", "dynamics.pt"
#: Every member a policy file may have; nothing else is read from it.
MEMBERS = (CONFIG, POLICY, PRIOR_ZIP, PRIOR_STATS, DYNAMICS)


@dataclass(frozen=True)
class PolicyParts:
    """What a policy file holds, ready for ``ResidualMPPIPolicy(...)`` (the rewards aside).

    Attributes:
        prior: The prior (an :class:`~residual_mppi_gym.priors.SB3Prior`), or ``None`` (``objective="full"``).
        dynamics: The planning model.
        config: The planning hyperparameters.
        observation_space: The env's observation ``Box`` or ``Dict`` of Boxes, as saved.
        action_space: The env's action ``Box``.
        safe_action: The opt-in action for a broken prior, ``(m,)``, or ``None``.
        addon_reward: The add-on reward's name when it was saved (a hint: rewards are passed again).
        basic_reward: The basic reward's name, or ``None`` if it had none.
        manifest: The file's manifest (versions, member hashes).
    """

    prior: PriorPolicy | None
    dynamics: Any
    config: MPPIConfig
    observation_space: gym.spaces.Box | gym.spaces.Dict
    action_space: gym.spaces.Box
    safe_action: np.ndarray | None
    addon_reward: str
    basic_reward: str | None
    manifest: dict[str, Any]


def policy_path(path: str | os.PathLike[str]) -> Path:
    """``path`` with ``.zip`` appended when it has no suffix (SB3's convention for ``model.save``)."""
    path = Path(path)
    return path if path.suffix else path.with_suffix(".zip")


def callable_name(fn: Any) -> str | None:
    """A reader's name for a reward: ``module.qualname`` of a function, ``module.repr`` of an object with one."""
    if fn is None:
        return None
    if hasattr(fn, "__qualname__"):
        return f"{getattr(fn, '__module__', '?')}.{fn.__qualname__}"
    cls = type(fn)
    own_repr: bool = getattr(cls, "__repr__") is not object.__repr__  # noqa: B009 - Any: mypy sees no overlap
    shown = repr(fn) if own_repr else cls.__qualname__
    return f"{cls.__module__}.{shown}"


# -- the config ----------------------------------------------------------------------------------
def config_to_json(config: MPPIConfig) -> dict[str, Any]:
    """Every field of ``config`` as JSON data (``noise_std`` a list, ``dtype`` its name, as run identities write it)."""
    out = dataclasses.asdict(config)
    out["noise_std"] = list(config.noise_std)  # type: ignore[arg-type]  # a tuple after __post_init__
    out["dtype"] = str(config.dtype).removeprefix("torch.")
    return out


def config_from_json(stored: Any, source: str) -> MPPIConfig:
    """The :class:`MPPIConfig` :func:`config_to_json` wrote.

    Raises:
        CorruptFileError: not a dict of ``MPPIConfig``'s fields, or values it refuses.
    """
    fields = {f.name for f in dataclasses.fields(MPPIConfig)}
    if not isinstance(stored, Mapping) or not set(stored) <= fields:
        extra = sorted(set(stored) - fields) if isinstance(stored, Mapping) else type(stored).__name__
        raise CorruptFileError(f"{source}: expected MPPIConfig's fields, got {extra} (a file of a newer version?)")
    try:
        config: MPPIConfig = config_from_args(MPPIConfig, stored)
        return config
    except (TypeError, ValueError) as exc:
        raise CorruptFileError(f"{source}: the stored MPPIConfig is refused ({exc})") from exc


# -- the prior -----------------------------------------------------------------------------------
def _save_prior(prior: PriorPolicy | None, stage: Path) -> dict[str, Any] | None:
    """Write an SB3 prior's members into ``stage``; its ``policy.json`` entry (``None``: no prior)."""
    if prior is None:
        return None
    if not isinstance(prior, SB3Prior):
        raise TypeError(
            f"ResidualMPPIPolicy.save stores SB3 priors (an SB3 SAC/TQC/PPO/A2C/TD3/DDPG model, an SB3Prior, a shipped "
            f"prior from load_prior), got a {type(prior).__name__}: a TorchPrior's distribution function is code, not "
            "data. Save its network yourself and build the policy again with ResidualMPPIPolicy(...)"
        )
    model = prior.model
    algo = type(model).__name__
    if algo not in ALGOS:
        raise TypeError(f"ResidualMPPIPolicy.save stores priors of the SB3 algorithms {ALGOS}, got a {algo}")
    zip_path = stage / PRIOR_ZIP
    zip_path.parent.mkdir(parents=True, exist_ok=True)
    model.save(zip_path)
    try:
        description: dict[str, Any] | None = sb3_files.describe_model(model, zip_path)
        unnamed = None
    except ValueError as exc:  # a custom class or schedule: only SB3's own (unpickling) loader rebuilds it
        description, unnamed = None, str(exc)
    vec = prior._vec_normalize  # the statistics SB3Prior normalizes with (None: none)
    if vec is not None:
        statistics_files.save_vec_normalize_npz(vec, stage / PRIOR_STATS)
    return {
        "algo": algo,
        "sb3": description,
        "needs_trust": unnamed,
        "vec_normalize": vec is not None,
        "deterministic_std": prior.deterministic_std,
        "boundary_eps": prior.boundary_eps,
    }


def _load_prior(entry: Any, folder: Path, source: str, *, trusted: bool, device: str) -> SB3Prior | None:
    if entry is None:
        return None
    try:
        algo_cls = algo_class(str(entry["algo"]))
        if entry["sb3"] is None:
            if not trusted:
                raise UntrustedFileError(
                    f"refusing to load the prior of {source} without trusted=True: its SB3 zip pickles what plain data "
                    f"cannot name ({entry['needs_trust']}), and unpickling can execute arbitrary code; pass trusted=True "
                    "only for files you made or trust"
                )
            model = sb3_files.load_model_trusted(folder / PRIOR_ZIP, algo_cls, trusted=True, device=device)
        else:
            model = sb3_files.load_model_safely(folder / PRIOR_ZIP, algo_cls, entry["sb3"], device=device)
        vec = statistics_files.load_vec_normalize(folder / PRIOR_STATS) if entry["vec_normalize"] else None
        return SB3Prior(
            model, vec_normalize=vec, deterministic_std=entry["deterministic_std"], boundary_eps=entry["boundary_eps"]
        )
    except (KeyError, TypeError) as exc:
        raise CorruptFileError(f"{source}: its prior entry is not what ResidualMPPIPolicy.save writes ({exc!r})") from exc
    except CorruptFileError as exc:
        raise CorruptFileError(f"{source} ({PRIOR_ZIP}): {exc}") from exc


# -- the dynamics model --------------------------------------------------------------------------
def _state(obj: Any, depth: int = 0) -> Any:
    """An object's attributes as nested data :func:`content_digest` compares (TypeError: not data)."""
    if obj is None or isinstance(obj, (bool, int, float, str, np.ndarray, torch.Tensor)):
        return obj
    if isinstance(obj, (types.FunctionType, types.MethodType, types.BuiltinFunctionType, functools.partial)):
        raise TypeError(f"{obj!r} is code, not data")
    if isinstance(obj, (list, tuple)):
        return [_state(v, depth + 1) for v in obj]
    if isinstance(obj, Mapping):
        return {str(k): _state(v, depth + 1) for k, v in obj.items()}
    if depth < 4 and hasattr(obj, "__dict__"):
        return {"class": f"{type(obj).__module__}.{type(obj).__qualname__}", **_state(vars(obj), depth + 1)}
    raise TypeError(f"{type(obj).__name__} is not plain data")


def _import_path(dynamics: Any) -> str:
    """``module:qualname`` of a model class whose instance equals ``cls()``; ``TypeError`` saying why not."""
    cls = type(dynamics)
    name = f"{cls.__module__}:{cls.__qualname__}"
    hint = (
        "ResidualMPPIPolicy.save stores a model with a file format (MLPDynamics, SplitStateDynamics), or a model class "
        f"whose instances hold no parameters of their own (PendulumDynamics()) by its import path; got {dynamics!r}"
    )
    if "<" in cls.__qualname__ or cls.__module__ in ("builtins", "__main__") or not hasattr(dynamics, "__dict__"):
        raise TypeError(f"{hint}: a {cls.__qualname__} cannot be imported again by name")
    try:
        fresh = cls()
    except Exception as exc:
        raise TypeError(f"{hint}: {cls.__qualname__}() cannot be built without arguments ({exc})") from exc
    try:
        same = content_digest(_state(dynamics)) == content_digest(_state(fresh))
    except TypeError as exc:
        raise TypeError(f"{hint}: its attributes are not plain data ({exc})") from exc
    if not same:
        raise TypeError(f"{hint}: its attributes differ from {cls.__qualname__}()'s, and those would be lost")
    return name


def _save_dynamics(dynamics: Any, stage: Path) -> dict[str, Any]:
    save = getattr(dynamics, "save", None)
    if isinstance(dynamics, torch.nn.Module) and callable(save):
        path = stage / DYNAMICS
        save(path)
        fmt = str(load_payload(path, "dynamics model").get("format", ""))
        if model_class(fmt) is not type(dynamics):
            raise TypeError(
                f"ResidualMPPIPolicy.save: {type(dynamics).__qualname__} writes files of format {fmt!r}, which load as "
                f"{model_class(fmt).__qualname__}; give the model its own format tag (docs/architecture.md, "
                "'A new model type') to save it"
            )
        return {"file": DYNAMICS, "format": fmt}
    return {"import": _import_path(dynamics)}


def _load_dynamics(entry: Any, folder: Path, source: str, spaces_env: gym.Env[Any, Any], *, trusted: bool, device: str) -> Any:
    if not isinstance(entry, Mapping) or not ({"file", "import"} & set(entry)):
        raise CorruptFileError(f"{source}: its dynamics entry {entry!r} names neither a model file nor a class")
    if "file" in entry:
        try:
            return load_model_file(folder / DYNAMICS, env=spaces_env, map_location=device)
        except CorruptFileError as exc:
            raise CorruptFileError(f"{source} ({DYNAMICS}): {exc}") from exc
    target = import_object(entry["import"], trusted=trusted, purpose=DYNAMICS_CLASS, source=source)
    if not isinstance(target, type):
        raise CorruptFileError(f"{source}: its dynamics entry {entry['import']!r} is not a class")
    return target()


# -- writing and reading -------------------------------------------------------------------------
def write_policy_file(
    path: str | os.PathLike[str],
    *,
    prior: PriorPolicy | None,
    dynamics: Any,
    config: MPPIConfig,
    observation_space: gym.spaces.Box | gym.spaces.Dict,
    action_space: gym.spaces.Box,
    safe_action: np.ndarray | None,
    addon_reward: Any,
    basic_reward: Any = None,
) -> Path:
    """Write a policy file atomically (the module docstring lists its members).

    Args:
        path: The zip (``.zip`` appended when it has no suffix).
        prior: An :class:`~residual_mppi_gym.priors.SB3Prior` or ``None``.
        dynamics: A model with a file format, or an instance of a parameter-free class.
        config: The planning hyperparameters.
        observation_space: The env's observation space (a ``Dict`` as the env has it).
        action_space: The env's action ``Box`` ``(m,)``.
        safe_action: ``(m,)`` or ``None``.
        addon_reward: Recorded by name only.
        basic_reward: Recorded by name only.

    Returns:
        The path written.

    Raises:
        TypeError: the prior or the model is code rather than data (nothing is written).
    """
    target = policy_path(path)
    with tempfile.TemporaryDirectory(prefix="residual_mppi_policy_") as tmp:
        stage = Path(tmp)
        prior_entry = _save_prior(prior, stage)
        dynamics_entry = _save_dynamics(dynamics, stage)
        entries: dict[str, Any] = {
            "observation_space": space_to_dict(observation_space),
            "action_space": space_to_dict(action_space),
            "safe_action": None if safe_action is None else np.asarray(safe_action, np.float64).tolist(),
            "addon_reward": callable_name(addon_reward),
            "basic_reward": callable_name(basic_reward),
            "prior": prior_entry,
            "dynamics": dynamics_entry,
        }
        (stage / CONFIG).write_text(json.dumps(config_to_json(config), indent=2, sort_keys=True) + "\n")
        (stage / POLICY).write_text(json.dumps(entries, indent=2, sort_keys=True) + "\n")
        names = [name for name in MEMBERS if (stage / name).exists()]
        write_manifest(
            stage,
            {"format": POLICY_FORMAT, "what": "a ResidualMPPIPolicy: ResidualMPPIPolicy.load(path, addon_reward, ...)"},
            files=names,
        )
        with atomic_path(target, suffix=".zip") as out, zipfile.ZipFile(out, "w", zipfile.ZIP_DEFLATED) as archive:
            for name in (MANIFEST, *names):
                archive.write(stage / name, name)
    return target


def _read_members(path: Path) -> tuple[dict[str, Any], dict[str, bytes]]:
    """The manifest and every member it lists, each checked against its SHA-256."""
    try:
        with zipfile.ZipFile(path) as archive:
            try:
                manifest = json.loads(archive.read(MANIFEST).decode())
            except KeyError:
                raise CorruptFileError(f"{path}: no {MANIFEST} in the zip: not a file ResidualMPPIPolicy.save wrote") from None
            if not isinstance(manifest, dict) or manifest.get("format") != POLICY_FORMAT:
                got = manifest.get("format") if isinstance(manifest, dict) else type(manifest).__name__
                raise CorruptFileError(f"{path} ({MANIFEST}): expected format {POLICY_FORMAT!r}, got {got!r}")
            files = manifest.get("files")
            if not isinstance(files, Mapping) or not {CONFIG, POLICY} <= set(files) or not set(files) <= set(MEMBERS):
                listed = sorted(files) if isinstance(files, Mapping) else files
                raise CorruptFileError(f"{path} ({MANIFEST}): its 'files' should list {CONFIG}, {POLICY}, ..., got {listed}")
            blobs = {}
            for name, entry in files.items():
                try:
                    blob = archive.read(name)
                except KeyError:
                    raise CorruptFileError(f"{path}: its manifest lists {name}, which the zip lacks") from None
                expected = entry.get("sha256") if isinstance(entry, Mapping) else None
                actual = hashlib.sha256(blob).hexdigest()
                if actual != expected:
                    raise CorruptFileError(
                        f"{path} ({name}): SHA-256 {actual[:16]}… does not match the {str(expected)[:16]}… its manifest "
                        "records; the file was altered or damaged after it was written"
                    )
                blobs[name] = blob
            verify(manifest, f"{path} ({MANIFEST})", "policy file manifest")  # the rest of it: format, versions
            manifest.pop(CHECKSUM_KEY, None)
    except CorruptFileError:
        raise
    except (zipfile.BadZipFile, zipfile.LargeZipFile, zlib.error, EOFError, OSError, NotImplementedError, ValueError) as exc:
        # a damaged zip raises any of these (ValueError covers JSON and Unicode decoding)
        raise CorruptFileError(f"{path} is not a readable ResidualMPPIPolicy file ({type(exc).__name__}: {exc})") from exc
    return manifest, blobs


def _json_member(blobs: Mapping[str, bytes], name: str, source: str) -> Any:
    try:
        return json.loads(blobs[name].decode())
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise CorruptFileError(f"{source} ({name}): not JSON ({exc})") from exc


def read_policy_file(
    path: str | os.PathLike[str],
    *,
    env: gym.Env[Any, Any] | None = None,
    trusted: bool = False,
    device: str | None = None,
) -> PolicyParts:
    """Read a policy file: every member hash-checked, the prior without unpickling, the spaces checked.

    Args:
        path: The zip (tried with ``.zip`` appended when it has no suffix and does not exist).
        env: If given, its observation and action spaces must be the saved ones.
        trusted: Allow a prior that only SB3's own loader rebuilds (it unpickles), and a model
            class outside this package (importing it runs its module).
        device: Torch device of the planner and the networks (default: the saved config's).

    Raises:
        FileNotFoundError: no such file.
        CorruptFileError: damaged, altered after it was written, or not a policy file (the message
            names the file and the member).
        SpaceMismatchError: ``env``'s spaces differ from the saved ones.
        UntrustedFileError: it needs ``trusted=True`` (nothing was unpickled or imported).
    """
    path = Path(path)
    if not path.exists() and not path.suffix and policy_path(path).exists():
        path = policy_path(path)
    if not path.is_file():
        raise FileNotFoundError(f"expected a ResidualMPPIPolicy file (a zip) at {path}, got no such file")
    manifest, blobs = _read_members(path)
    source = str(path)
    config = config_from_json(_json_member(blobs, CONFIG, f"{source} ({CONFIG})"), f"{source} ({CONFIG})")
    if device is not None:
        config = dataclasses.replace(config, device=device)
    entries = _json_member(blobs, POLICY, f"{source} ({POLICY})")
    try:
        obs_space = sb3_files.space_from_description(entries["observation_space"], f"{source}'s observation space")
        act_space = sb3_files.space_from_description(entries["action_space"], f"{source}'s action space")
        safe = entries["safe_action"]
        safe_action = None if safe is None else np.asarray(safe, dtype=act_space.dtype)
        prior_entry, dynamics_entry = entries["prior"], entries["dynamics"]
        names = str(entries["addon_reward"]), entries["basic_reward"]
    except (KeyError, TypeError, ValueError) as exc:
        raise CorruptFileError(f"{source} ({POLICY}): not what ResidualMPPIPolicy.save writes ({exc!r})") from exc
    if not isinstance(act_space, gym.spaces.Box):
        raise CorruptFileError(f"{source} ({POLICY}): the action space should be a Box, got {act_space}")
    if env is not None:
        check_space_dict(env.observation_space, entries["observation_space"], "observations", f"policy {source}")  # type: ignore[arg-type]
        check_space_dict(env.action_space, entries["action_space"], "actions", f"policy {source}")  # type: ignore[arg-type]
    with tempfile.TemporaryDirectory(prefix="residual_mppi_policy_") as tmp:
        folder = Path(tmp)
        for name, blob in blobs.items():  # names from MEMBERS only (checked above), never a path the zip chose
            (folder / name).parent.mkdir(parents=True, exist_ok=True)
            (folder / name).write_bytes(blob)
        prior = _load_prior(prior_entry, folder, source, trusted=trusted, device=config.device)
        spaces_env = env if env is not None else statistics_files.StatsOnlyEnv(obs_space, act_space)
        dynamics = _load_dynamics(dynamics_entry, folder, source, spaces_env, trusted=trusted, device=config.device)
    return PolicyParts(
        prior=prior,
        dynamics=dynamics,
        config=config,
        observation_space=obs_space,
        action_space=act_space,
        safe_action=safe_action,
        addon_reward=names[0],
        basic_reward=None if names[1] is None else str(names[1]),
        manifest=manifest,
    )
