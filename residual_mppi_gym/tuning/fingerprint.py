"""What a tuning study's trials were scored with: one digest per component, so a study resumes only with the same ones.

A stored study (``tune_config(storage=...)``) keeps its trials' scores. They hold for the prior, the model
and the rewards they were scored with, so :func:`~residual_mppi_gym.tuning.tune_config` records a digest of
each in the study's settings and refuses to resume it with another (a retrained model, a prior without the
observation statistics it had, an edited add-on).
"""

from __future__ import annotations

import dataclasses
import functools
import types
from collections.abc import Mapping
from typing import Any

import numpy as np
import torch

from residual_mppi_gym.utils.integrity import content_digest

#: Hex digits of a component's digest in the settings (enough to tell two apart, short enough to read).
DIGEST_DIGITS = 12

_PLAIN = (bool, int, float, str, bytes, type(None))
#: How deep lists and dicts inside a component are followed (deeper ones count by their class).
_CONTAINER_DEPTH = 3


def component_digest(component: Any) -> str | None:
    """A digest of what ``component`` computes with; ``None`` for ``None``.

    * A torch module: its class, its ``state_dict`` (weights and buffers, e.g. a model's stored normalisation) and
      its public attributes (an analytic model's constants), as an object's below.
    * A function: its module, qualified name and code (bytecode and plain constants), and the plain values or
      objects its closure holds; a bound method adds its object; a ``functools.partial`` its arguments.
    * Any other object (a :class:`~residual_mppi_gym.priors.PriorPolicy`, a reward object): its class, and of
      its attributes the torch modules, arrays, tensors and plain values, and lists and dicts of them (an SB3
      prior's policy weights and observation statistics); an attribute of another kind counts by its class alone.

    Args:
        component: A prior, a dynamics model, a reward or a termination predicate.

    Returns:
        ``DIGEST_DIGITS`` hex digits of SHA-256, or ``None``.
    """
    if component is None:
        return None
    return content_digest(_describe(component, depth=0))[:DIGEST_DIGITS]


def _describe(obj: Any, depth: int) -> Any:
    """``obj`` as nested plain data for :func:`~residual_mppi_gym.utils.integrity.content_digest`."""
    if isinstance(obj, _PLAIN):
        return obj
    if isinstance(obj, np.ndarray) or isinstance(obj, torch.Tensor):
        return obj
    if isinstance(obj, (list, tuple)) and all(isinstance(item, _PLAIN) for item in obj):
        return list(obj)
    if isinstance(obj, (list, tuple)) and depth < _CONTAINER_DEPTH:  # e.g. per-key statistics, member weights
        return [_describe(item, depth + 1) for item in obj]
    if isinstance(obj, Mapping) and depth < _CONTAINER_DEPTH:
        return {str(key): _describe(value, depth + 1) for key, value in obj.items()}
    if isinstance(obj, torch.nn.Module):  # its weights and buffers, and its own settings (an analytic model's constants)
        settings = {k: v for k, v in vars(obj).items() if not k.startswith("_") and k != "training"}
        return {"class": _name(type(obj)), "state": dict(obj.state_dict()),
                "fields": {k: _describe(v, depth + 1) for k, v in sorted(settings.items())}}  # fmt: skip
    if isinstance(obj, functools.partial):
        return {"partial": _describe(obj.func, depth), "args": [_describe(a, depth + 1) for a in obj.args],
                "keywords": {k: _describe(v, depth + 1) for k, v in obj.keywords.items()}}  # fmt: skip
    if isinstance(obj, types.MethodType):
        return {"method": _describe(obj.__func__, depth), "self": _describe(obj.__self__, depth)}
    if isinstance(obj, types.FunctionType):
        code = obj.__code__
        cells = [cell.cell_contents for cell in obj.__closure__ or () if _filled(cell)]
        return {
            "function": f"{obj.__module__}.{obj.__qualname__}",
            "code": code.co_code,
            "constants": [c for c in code.co_consts if isinstance(c, _PLAIN)],
            "closure": [_describe(value, depth + 1) for value in cells] if depth == 0 else len(cells),
        }
    if depth > 0:
        return {"class": _name(type(obj))}
    if dataclasses.is_dataclass(obj):
        fields = {field.name: getattr(obj, field.name) for field in dataclasses.fields(obj)}
    else:
        fields = vars(obj) if hasattr(obj, "__dict__") else {}
    return {"class": _name(type(obj)), "fields": {name: _describe(value, depth + 1) for name, value in sorted(fields.items())}}


def _filled(cell: types.CellType) -> bool:
    try:
        cell.cell_contents  # noqa: B018  (an empty cell raises)
    except ValueError:
        return False
    return True


def _name(kind: type) -> str:
    return f"{kind.__module__}.{kind.__qualname__}"
