"""What every builder shares: a frozen config's command line, the command that reproduces a run, one manifest writer.

The builders (``pipelines/build_dynamics.py``, ``pipelines/learn_dynamics.py`` by ``cli/learn.py``, ``pipelines/build_split.py``,
``pipelines/train_prior.py``, ``pipelines/imitation.py``, ``pipelines/fidelity.py``, ``pipelines/dynamics_study.py``)
each read a frozen config from the command line and write a manifest. The mapping between the
two is written once, here:

* :func:`add_config_arguments` gives each field of a frozen dataclass an option: ``--field-name``
  (underscores to dashes, or the name given in ``flags``), its type from the annotation, its
  default from the class, its help from the class docstring's ``Attributes:`` entry. ``bool``
  fields are switches (``--name`` for a ``False`` default, ``--no-name`` for a ``True`` one),
  ``tuple[int, ...]`` fields take several values, ``dict`` fields a JSON object, ``Literal``
  fields their choices, ``X | None`` fields an ``X`` (``None`` unless given);
* a field holding a config of its own (a builder's ``training``, one
  :class:`~residual_mppi_gym.dynamics.training.DynamicsTrainingConfig` composed by every dynamics
  builder) is given options for the nested fields its class lists in ``NESTED_OPTIONS``
  (``{"training": {"max_steps": "train_steps", "horizon": "horizon", ...}}``: nested field -> option
  name), flat, so a builder's command line and its manifest's ``"config"`` (:func:`config_record`)
  read as before the fields were composed;
* :func:`config_from_args` builds the config back from the parsed namespace;
* :func:`reproduce_command` is the command line a manifest records;
* :func:`write_manifest` adds the package versions (:func:`manifest_versions`) and the
  SHA-256 of the files written beside it, and writes ``manifest.json`` atomically.

Example:
    >>> import argparse
    >>> from dataclasses import dataclass
    >>> @dataclass(frozen=True)
    ... class Demo:
    ...     '''A demo.
    ...
    ...     Attributes:
    ...         steps: Steps to take.
    ...         hidden: Hidden widths.
    ...         progress: Show a progress bar.
    ...     '''
    ...     steps: int = 10
    ...     hidden: tuple[int, ...] = (8, 8)
    ...     progress: bool = True
    >>> parser = argparse.ArgumentParser()
    >>> add_config_arguments(parser, Demo)
    >>> config_from_args(Demo, parser.parse_args(["--steps", "3", "--hidden", "4", "--no-progress"]))
    Demo(steps=3, hidden=(4,), progress=False)
"""

from __future__ import annotations

import argparse
import dataclasses
import inspect
import json
import os
import platform
import re
import shlex
import sys
import types
import typing
from collections.abc import Collection, Mapping, Sequence
from pathlib import Path
from typing import Any

from residual_mppi_gym._version import __version__
from residual_mppi_gym.utils.integrity import read_sealed_json, sha256_file
from residual_mppi_gym.utils.io import atomic_write_json

#: Distribution name -> manifest key of the packages a manifest's ``"versions"`` records.
MANIFEST_PACKAGES = {"torch": "torch", "gymnasium": "gymnasium", "stable-baselines3": "stable_baselines3", "numpy": "numpy"}


# -- config <-> command line -------------------------------------------------------------------
def field_docs(cls: type) -> dict[str, str]:
    """``{field: its text}`` from the ``Attributes:`` section of a class's Google-style docstring (one line each)."""
    doc = inspect.getdoc(cls) or ""
    match = re.search(r"^Attributes:\n((?:[ \t]+.*\n?|\n)*)", doc, re.MULTILINE)
    if match is None:
        return {}
    docs: dict[str, str] = {}
    name = None
    for line in match.group(1).splitlines():
        entry = re.match(r"^ {4}(\w+)(?: \([^)]*\))?: ?(.*)$", line)
        if entry:
            name = entry.group(1)
            docs[name] = entry.group(2).strip()
        elif name is not None and line.strip():
            docs[name] += " " + line.strip()
    return docs


def _unwrap_optional(hint: Any) -> tuple[Any, bool]:
    """``(X, True)`` for ``X | None`` / ``Optional[X]``, else ``(hint, False)``."""
    origin = typing.get_origin(hint)
    if origin is typing.Union or origin is types.UnionType:
        args = [a for a in typing.get_args(hint) if a is not type(None)]
        if len(args) == 1 and len(typing.get_args(hint)) == 2:
            return args[0], True
    return hint, False


def json_object(text: str) -> dict[str, Any]:
    """The argparse type of a ``dict`` field: a JSON object (``'{"vehicle": "dynamical"}'``)."""
    try:
        value = json.loads(text)
    except json.JSONDecodeError as exc:
        raise argparse.ArgumentTypeError(f"expected a JSON object, got {text!r} ({exc})") from None
    if not isinstance(value, dict):
        raise argparse.ArgumentTypeError(f"expected a JSON object, got {type(value).__name__} {text!r}")
    return value


def _help(text: str, default: Any, show_default: bool) -> str:
    text = re.sub(r":\w+:`~?([^`]+)`", r"\1", text).replace("``", "").replace("%", "%%")
    if show_default and default is not None and not isinstance(default, bool):
        if isinstance(default, tuple):
            shown = " ".join(map(str, default))
        else:
            shown = json.dumps(default) if isinstance(default, dict) else default
        text = f"{text} (default: {shown})" if text else f"default: {shown}"
    return text


def add_config_arguments(
    parser: argparse.ArgumentParser | argparse._ArgumentGroup,
    cls: type,
    *,
    defaults: Any | None = None,
    flags: Mapping[str, str] | None = None,
    skip: Collection[str] = (),
    only: Collection[str] | None = None,
    choices: Mapping[str, Sequence[Any]] | None = None,
    help: Mapping[str, str] | None = None,
    required: Collection[str] = (),
    show_defaults: bool = True,
) -> None:
    """Add one option per field of the dataclass ``cls`` to ``parser`` (the module docstring says how).

    Args:
        parser: The parser (or an argument group of it).
        cls: A dataclass (frozen: a config).
        defaults: An instance whose values are the defaults (default: the class's own; a field
            without a default is then a required option).
        flags: Field -> option name where it is not ``--field-name`` (e.g. ``{"learning_rate": "--lr"}``).
        skip: Fields left out (set by other options, or not on the command line).
        only: If given, only these fields.
        choices: Field -> allowed values (a ``Literal`` annotation gives them too).
        help: Field -> help text instead of the docstring's.
        required: Fields whose option is required.
        show_defaults: Append ``(default: ...)`` to the help.

    Raises:
        TypeError: ``cls`` is not a dataclass, or a field's type has no command-line form
            (a nested dataclass: add it with its own call).
    """
    if not dataclasses.is_dataclass(cls) or not isinstance(cls, type):
        raise TypeError(f"add_config_arguments needs a dataclass type, got {cls!r}")
    hints = typing.get_type_hints(cls)
    docs = field_docs(cls)
    nested = nested_options(cls)
    flags, choices, help = flags or {}, choices or {}, help or {}
    for f in dataclasses.fields(cls):
        if not f.init:
            continue
        default = _field_default(f) if defaults is None else getattr(defaults, f.name)
        if f.name in nested:
            inner = typing.get_type_hints(type(default))
            inner_docs = field_docs(type(default))
            for sub, name in nested[f.name].items():
                if name in skip or (only is not None and name not in only):
                    continue
                text = help.get(name, docs.get(name, inner_docs.get(sub, "")))
                _add_option(parser, cls, name, inner[sub], getattr(default, sub), text, flags, choices, required, show_defaults)
            continue
        if f.name in skip or (only is not None and f.name not in only):
            continue
        text = help.get(f.name, docs.get(f.name, ""))
        _add_option(parser, cls, f.name, hints[f.name], default, text, flags, choices, required, show_defaults)


def nested_options(cls: type) -> dict[str, dict[str, str]]:
    """``cls.NESTED_OPTIONS``: per field holding a config of its own, its fields -> their option names (``{}``: none)."""
    return {name: dict(fields) for name, fields in getattr(cls, "NESTED_OPTIONS", {}).items()}


def _field_default(f: dataclasses.Field[Any]) -> Any:
    if f.default is not dataclasses.MISSING:
        return f.default
    if f.default_factory is not dataclasses.MISSING:
        return f.default_factory()
    return dataclasses.MISSING


def _add_option(
    parser: argparse.ArgumentParser | argparse._ArgumentGroup,
    cls: type,
    name: str,
    annotation: Any,
    default: Any,
    doc: str,
    flags: Mapping[str, str],
    choices: Mapping[str, Sequence[Any]],
    required: Collection[str],
    show_defaults: bool,
) -> None:
    """One option ``--name`` (``dest=name``) of the type ``annotation`` (see :func:`add_config_arguments`)."""
    hint, _ = _unwrap_optional(annotation)
    text = _help(doc, None if default is dataclasses.MISSING else default, show_defaults)
    flag = flags.get(name, "--" + name.replace("_", "-"))
    kwargs: dict[str, Any] = {"dest": name, "help": text}
    if default is dataclasses.MISSING or name in required:
        kwargs["required"] = True
    else:
        kwargs["default"] = default
    origin = typing.get_origin(hint)
    if hint is bool:
        if default is True and name not in flags:
            flag = "--no-" + name.replace("_", "-")
        kwargs["action"] = "store_false" if default is True else "store_true"
        kwargs.pop("required", None)
        kwargs["default"] = bool(default) if default is not dataclasses.MISSING else False
    elif origin is tuple:
        item = typing.get_args(hint)[0]
        kwargs.update(type=item, nargs="+")
    elif hint is dict or origin is dict:
        kwargs.update(type=json_object, metavar="JSON")
    elif origin is typing.Literal:
        values = typing.get_args(hint)
        kwargs.update(type=type(values[0]), choices=values)
    elif hint in (int, float, str):
        kwargs["type"] = hint
    elif dataclasses.is_dataclass(hint):
        raise TypeError(f"{cls.__name__}.{name} is a nested {hint!r}: list its fields in NESTED_OPTIONS, or add them with "
                        "their own call")  # fmt: skip
    else:
        raise TypeError(f"{cls.__name__}.{name}: no command-line form for its type {annotation!r}")
    if name in choices:
        kwargs["choices"] = tuple(choices[name])
    if kwargs.get("action") is None and "choices" not in kwargs:
        kwargs.setdefault("metavar", flag.lstrip("-").replace("-", "_").upper())
    parser.add_argument(flag, **kwargs)


def config_from_args(cls: type, args: argparse.Namespace | Mapping[str, Any], **overrides: Any) -> Any:
    """An instance of the dataclass ``cls`` from parsed options (those :func:`add_config_arguments` added).

    Fields without an option in ``args`` keep their defaults; ``overrides`` win over both.
    Lists given for ``tuple`` fields become tuples.
    """
    values = dict(vars(args)) if isinstance(args, argparse.Namespace) else dict(args)
    hints = typing.get_type_hints(cls)
    nested = nested_options(cls)
    kwargs: dict[str, Any] = {}
    for f in dataclasses.fields(cls):
        if not f.init:
            continue
        if f.name in nested:
            inner = overrides.pop(f.name, _field_default(f))
            given = {sub: values[name] for sub, name in nested[f.name].items() if name in values}
            kwargs[f.name] = dataclasses.replace(inner, **_tuples(type(inner), given))
            continue
        if f.name not in values:
            continue
        value = values[f.name]
        hint, _ = _unwrap_optional(hints[f.name])
        if typing.get_origin(hint) is tuple and isinstance(value, list):
            value = tuple(value)
        kwargs[f.name] = value
    kwargs.update(overrides)
    return cls(**kwargs)


def _tuples(cls: type, values: Mapping[str, Any]) -> dict[str, Any]:
    """``values`` with lists given for ``tuple`` fields of ``cls`` as tuples."""
    hints = typing.get_type_hints(cls)
    out = {}
    for name, value in values.items():
        hint, _ = _unwrap_optional(hints[name])
        out[name] = tuple(value) if typing.get_origin(hint) is tuple and isinstance(value, list) else value
    return out


def config_record(config: Any) -> dict[str, Any]:
    """A builder's config as its manifest's ``"config"`` records it: flat, one key an option.

    :func:`dataclasses.asdict`, but a nested config's fields listed in ``NESTED_OPTIONS`` under their option names
    (and its other fields left out), as they were recorded before the fields were composed.
    """
    nested = nested_options(type(config))
    record: dict[str, Any] = {}
    for f in dataclasses.fields(config):
        value = getattr(config, f.name)
        if f.name in nested:
            record.update({name: getattr(value, sub) for sub, name in nested[f.name].items()})
        else:
            is_config = dataclasses.is_dataclass(value) and not isinstance(value, type)
            record[f.name] = dataclasses.asdict(value) if is_config else value
    return record


def reproduce_command(program: str, argv: Sequence[str] | None) -> str:
    """``program`` followed by ``argv`` (default: this process's arguments), shell-quoted: a manifest's ``"reproduce"``.

    Example:
        >>> reproduce_command("python -m residual_mppi_gym.pipelines.build_dynamics", ["--task", "swimmer", "--out", "a b"])
        "python -m residual_mppi_gym.pipelines.build_dynamics --task swimmer --out 'a b'"
    """
    argv_list = list(argv) if argv is not None else sys.argv[1:]
    return f"{program} {shlex.join(argv_list)}"


# -- manifests ---------------------------------------------------------------------------------
def package_versions(distributions: Mapping[str, str]) -> dict[str, str]:
    """``{key: installed version}`` of each distribution (``"not installed"`` when absent).

    Args:
        distributions: Distribution name (as pip knows it) -> the key to record it under.
    """
    from importlib.metadata import PackageNotFoundError, version

    out = {}
    for name, key in distributions.items():
        try:
            out[key] = version(name)
        except PackageNotFoundError:
            out[key] = "not installed"
    return out


def manifest_versions() -> dict[str, str]:
    """A manifest's ``"versions"``: this package, Python, and :data:`MANIFEST_PACKAGES`."""
    return {"residual_mppi_gym": __version__, "python": platform.python_version(), **package_versions(MANIFEST_PACKAGES)}


def file_hashes(folder: str | os.PathLike[str], names: Sequence[str]) -> dict[str, dict[str, str]]:
    """``{name: {"sha256": ...}}`` of files in ``folder`` (a manifest's ``"files"``)."""
    return {name: {"sha256": sha256_file(Path(folder) / name)} for name in names}


def write_manifest(
    folder: str | os.PathLike[str],
    manifest: Mapping[str, Any],
    *,
    files: Sequence[str] = (),
    command: str | None = None,
    versions: bool = True,
) -> dict[str, Any]:
    """Write ``folder/manifest.json`` atomically: ``manifest`` plus what every builder's manifest records.

    Args:
        folder: Where the built files are (and the manifest goes).
        manifest: The builder's own entries (what was built, from what, how well it does).
        files: Files in ``folder`` whose SHA-256 is recorded under ``"files"`` (what the loaders
            check, e.g. :func:`~residual_mppi_gym.assets.load_dynamics`).
        command: The command that reproduces the build (``"reproduce"``; ``""`` when ``None``).
        versions: Record :func:`manifest_versions` under ``"versions"``.

    Returns:
        The manifest as written (without its own ``"sha256"``, the checksum of the rest that the
        file carries; :func:`read_manifest` checks it).
    """
    written = dict(manifest)
    if files:
        written["files"] = file_hashes(folder, files)
    written["reproduce"] = command or ""
    if versions:
        written["versions"] = manifest_versions()
    atomic_write_json(Path(folder) / "manifest.json", written, sealed=True)
    return written


def read_manifest(path: str | os.PathLike[str], what: str = "manifest") -> dict[str, Any]:
    """A ``manifest.json`` :func:`write_manifest` wrote, its own checksum checked and removed.

    The manifest records the SHA-256 of the files beside it, and how they were made (an SB3 prior's
    plain-data ``"sb3"`` section rebuilds the model): so it is sealed like every file the package
    writes, and one without a checksum is refused (except inside
    :func:`~residual_mppi_gym.utils.integrity.allow_unverified`).

    Raises:
        FileNotFoundError: no such file.
        CorruptFileError: not a JSON object, altered after it was written, or carrying no checksum.
    """
    return read_sealed_json(path, what, "remake it with the command its 'reproduce' entry records")
