"""The classes and values an SB3 model's parameters may name in plain data (a manifest's JSON).

A model's ``policy_kwargs`` hold classes (``activation_fn``, ``optimizer_class``,
``features_extractor_class``) and its ``data`` names buffer classes; SB3 pickles them. To load a model
with nothing unpickled (:func:`residual_mppi_gym.priors.sb3_files.load_model_safely`) they are written
by name and read back only from these allowlists — a name outside them is refused, so a manifest
cannot make the loader reach any other object.

Example:
    >>> import torch
    >>> plain = policy_kwargs_to_plain({"net_arch": (64, 64), "activation_fn": torch.nn.Tanh})
    >>> plain
    {'net_arch': [64, 64], 'activation_fn': 'torch.nn.Tanh'}
    >>> policy_kwargs_from_plain(plain)["activation_fn"] is torch.nn.Tanh
    True
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Iterator, Mapping
from typing import Any

import numpy as np

from residual_mppi_gym.errors import CorruptFileError


def _named(*classes: type[Any]) -> dict[str, type[Any]]:
    return {f"{c.__module__}.{c.__qualname__}": c for c in classes}


@functools.cache
def _activation_functions() -> dict[str, type[Any]]:
    import torch.nn as nn

    names = ("ReLU", "ReLU6", "LeakyReLU", "ELU", "SELU", "CELU", "GELU", "SiLU", "Mish", "Tanh", "Sigmoid",
             "Softplus", "Softsign", "Hardtanh", "Hardswish", "Hardsigmoid", "Tanhshrink", "Identity")  # fmt: skip
    return {f"torch.nn.{n}": getattr(nn, n) for n in names}


@functools.cache
def _optimizers() -> dict[str, type[Any]]:
    import torch.optim as optim

    out = {f"torch.optim.{n}": getattr(optim, n) for n in ("Adam", "AdamW", "RMSprop", "SGD", "Adamax", "NAdam", "RAdam")}
    from stable_baselines3.common.sb2_compat.rmsprop_tf_like import RMSpropTFLike

    return {**out, **_named(RMSpropTFLike)}


@functools.cache
def _features_extractors() -> dict[str, type[Any]]:
    from stable_baselines3.common.torch_layers import CombinedExtractor, FlattenExtractor, NatureCNN

    return _named(FlattenExtractor, CombinedExtractor, NatureCNN)


@functools.cache
def _buffer_classes() -> dict[str, type[Any]]:
    from stable_baselines3.common.buffers import DictReplayBuffer, DictRolloutBuffer, ReplayBuffer, RolloutBuffer

    out: dict[str, type[Any]] = {c.__name__: c for c in (ReplayBuffer, DictReplayBuffer, RolloutBuffer, DictRolloutBuffer)}
    try:
        from stable_baselines3.common.buffers import NStepReplayBuffer
    except ImportError:  # pragma: no cover - older SB3
        return out
    return {**out, "NStepReplayBuffer": NStepReplayBuffer}


class _Allowlist(Mapping[str, type[Any]]):
    """A read-only name -> class mapping built on first use (SB3 and torch are imported lazily)."""

    def __init__(self, build: Callable[[], dict[str, type[Any]]]) -> None:
        self._build = build

    def __getitem__(self, key: str) -> type[Any]:
        return self._build()[key]

    def __iter__(self) -> Iterator[str]:
        return iter(self._build())

    def __len__(self) -> int:
        return len(self._build())


#: ``policy_kwargs["activation_fn"]`` values plain data may name (``"torch.nn.ReLU"``, ...).
ACTIVATION_FUNCTIONS: Mapping[str, type[Any]] = _Allowlist(_activation_functions)
#: ``policy_kwargs["optimizer_class"]`` values (``"torch.optim.Adam"``, ...).
OPTIMIZERS: Mapping[str, type[Any]] = _Allowlist(_optimizers)
#: ``policy_kwargs["features_extractor_class"]`` values (SB3's own extractors).
FEATURES_EXTRACTORS: Mapping[str, type[Any]] = _Allowlist(_features_extractors)
#: ``replay_buffer_class`` / ``rollout_buffer_class`` values, by class name.
BUFFER_CLASSES: Mapping[str, type[Any]] = _Allowlist(_buffer_classes)

_CLASS_KWARGS = {"activation_fn": ACTIVATION_FUNCTIONS, "optimizer_class": OPTIMIZERS,
                 "features_extractor_class": FEATURES_EXTRACTORS}  # fmt: skip


def to_plain(value: Any, where: str) -> Any:
    """``value`` as JSON data (tuples become lists); raises ``ValueError`` for anything else."""
    if value is None or isinstance(value, (bool, str)):
        return value
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        return float(value)
    if isinstance(value, (list, tuple)):
        return [to_plain(v, f"{where}[{i}]") for i, v in enumerate(value)]
    if isinstance(value, Mapping):
        if not all(isinstance(k, str) for k in value):
            raise ValueError(f"{where} has non-string keys {list(value)}: it cannot be stored as plain data")
        return {k: to_plain(v, f"{where}[{k!r}]") for k, v in value.items()}
    raise ValueError(f"{where} = {value!r} ({type(value).__name__}) cannot be stored as plain data")


def policy_kwargs_to_plain(kwargs: Mapping[str, Any] | None) -> dict[str, Any]:
    """SB3 ``policy_kwargs`` in JSON form: classes by allowlisted name, everything else plain.

    Raises:
        ValueError: a class outside the allowlists, or a value that is not plain data.
    """
    out: dict[str, Any] = {}
    for key, value in dict(kwargs or {}).items():
        if key in _CLASS_KWARGS and isinstance(value, type):
            names = [name for name, cls in _CLASS_KWARGS[key].items() if cls is value]
            if not names:
                raise ValueError(
                    f"policy_kwargs[{key!r}] = {value.__module__}.{value.__qualname__} is not one of the classes plain data "
                    f"may name: {sorted(_CLASS_KWARGS[key])}"
                )
            out[key] = names[0]
        else:
            out[key] = to_plain(value, f"policy_kwargs[{key!r}]")
    return out


def policy_kwargs_from_plain(plain: Mapping[str, Any], source: str = "the manifest") -> dict[str, Any]:
    """Inverse of :func:`policy_kwargs_to_plain`.

    Raises:
        CorruptFileError: a class name outside the allowlists, or a malformed ``net_arch``.
    """
    if not isinstance(plain, Mapping):
        raise CorruptFileError(f"{source}: policy_kwargs should be a dict, got {type(plain).__name__}")
    out: dict[str, Any] = {}
    for key, value in plain.items():
        if key in _CLASS_KWARGS:
            if value not in _CLASS_KWARGS[key]:
                raise CorruptFileError(f"{source}: policy_kwargs[{key!r}] = {value!r} is not one of {sorted(_CLASS_KWARGS[key])}")
            out[key] = _CLASS_KWARGS[key][value]
        else:
            out[key] = value
    arch = out.get("net_arch")

    def ints(v: Any) -> bool:
        return isinstance(v, list) and all(isinstance(x, int) and not isinstance(x, bool) for x in v)

    if arch is not None and not (ints(arch) or (isinstance(arch, Mapping) and all(ints(v) for v in arch.values()))):
        raise CorruptFileError(f"{source}: policy_kwargs['net_arch'] should be a list of ints or a dict of them, got {arch!r}")
    return out
