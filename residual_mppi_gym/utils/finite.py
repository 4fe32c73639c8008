"""Finiteness checks: of every action before it reaches an env, and of data and weights a model learns or keeps.

The package's guarantee — no non-finite action is ever executed — is enforced here, at the
last moment before ``env.step`` in every wrapper, policy, collector and evaluation loop of the
package (``docs/guarantees.md`` lists them and the tests that check each).

Its second half — non-finite data never trains a model, and a model with non-finite weights
is never returned or saved — uses :func:`nonfinite_rows` (datasets, Minari episodes, files),
:func:`nonfinite_tensors` (any payload written by
:func:`~residual_mppi_gym.utils.torch_files.save_payload`) and :func:`require_finite_model`
(the end of every training loop).
"""

from __future__ import annotations

import sys
from collections.abc import Mapping
from typing import Any, Literal

import numpy as np

from residual_mppi_gym.errors import NonFiniteActionError, NonFiniteModelError

#: The largest float32: datasets store float32, so a larger finite value would be stored as inf.
FLOAT32_MAX = float(np.finfo(np.float32).max)
#: What to do with a non-finite row of data: refuse it (the default) or leave it out and count it.
NonFinitePolicy = Literal["raise", "skip"]


def require_finite_action(action: Any, what: str) -> np.ndarray:
    """Return ``action`` as an array, or raise if any entry is NaN or infinite.

    Args:
        action: An action (array-like, ``(m,)`` or ``(B, m)``).
        what: Who produced it, for the message (``"the incoming action"``).

    Raises:
        NonFiniteActionError: naming ``what`` and the offending entries.

    Example:
        >>> require_finite_action([0.5, -1.0], "u")
        array([ 0.5, -1. ])
        >>> require_finite_action([0.5, float("nan")], "u")
        Traceback (most recent call last):
        ...
        residual_mppi_gym.errors.NonFiniteActionError: u is not finite: [0.5 nan] (NaN or inf at index [1]); nothing was executed
    """
    try:
        array = np.asarray(action, dtype=np.float64) if not isinstance(action, np.ndarray) else action
        finite = np.isfinite(array)
    except (TypeError, ValueError) as exc:
        raise NonFiniteActionError(f"{what} is not a numeric array: {action!r} ({exc}); nothing was executed") from exc
    if not finite.all():
        bad = np.argwhere(~finite).tolist()
        where = bad[0] if array.ndim == 1 else bad[:5]
        raise NonFiniteActionError(f"{what} is not finite: {array} (NaN or inf at index {where}); nothing was executed")
    return np.asarray(action)


def check_safe_action(safe_action: Any, space: Any) -> np.ndarray | None:
    """Validate a user's stated safe action (``None`` allowed) against an action ``Box``.

    Raises:
        ValueError: not of the space's shape, not finite, or outside its bounds.
    """
    if safe_action is None:
        return None
    array = np.asarray(safe_action, dtype=space.dtype)
    if array.shape != space.shape:
        raise ValueError(f"safe_action must have the action space's shape {space.shape}, got {array.shape}")
    if not np.all(np.isfinite(array)):
        raise ValueError(f"safe_action must be finite, got {array}")
    if np.any(array < space.low) or np.any(array > space.high):
        raise ValueError(f"safe_action must lie inside the action bounds [{space.low}, {space.high}], got {array}")
    return array


def check_nonfinite_policy(nonfinite: Any) -> NonFinitePolicy:
    """``nonfinite`` itself if it is ``"raise"`` or ``"skip"``.

    Raises:
        ValueError: anything else.
    """
    if nonfinite not in ("raise", "skip"):
        raise ValueError(f'nonfinite must be "raise" or "skip", got {nonfinite!r} — pass nonfinite="skip" to leave such rows out')
    policy: NonFinitePolicy = nonfinite
    return policy


def nonfinite_rows(array: Any) -> np.ndarray:
    """``(N,)`` bool: the rows of an ``(N, ...)`` array holding NaN, inf or a value beyond float32's range.

    Example:
        >>> nonfinite_rows(np.array([[0.0, 1.0], [np.nan, 0.0], [1e39, 0.0]])).tolist()
        [False, True, True]
    """
    values = np.asarray(array)
    if values.dtype.kind not in "fiub":
        raise TypeError(f"expected a numeric array, got dtype {values.dtype}")
    if values.dtype.kind != "f":
        return np.zeros(len(values), bool)
    bad = ~(np.abs(values) <= FLOAT32_MAX)  # NaN compares False: caught with inf and float32 overflow
    rows: np.ndarray = bad.reshape(len(values), -1).any(axis=1) if values.ndim > 1 else bad
    return rows


def nonfinite_tensors(tree: Any, prefix: str = "") -> list[str]:
    """Names of the floating-point tensors and arrays in ``tree`` (nested dicts, lists) holding NaN or inf.

    Args:
        tree: A tensor, an array, or dicts and lists of them (a ``state_dict``, a file's payload).
        prefix: The name of ``tree`` itself, for the names returned (``""``: a dict's keys name its entries).

    Returns:
        Each offending entry's path, e.g. ``["state_dict['net.0.weight']"]``; empty if all are finite.

    Example:
        >>> nonfinite_tensors({"a": np.zeros(2), "b": [np.array([1.0, np.inf])]}, "payload")
        ["payload['b'][0]"]
    """
    torch = sys.modules.get("torch")  # no tensor can exist unless torch was imported
    if torch is not None and isinstance(tree, torch.Tensor):
        finite = not (tree.is_floating_point() or tree.is_complex()) or bool(torch.isfinite(tree).all())
        return [] if finite else [prefix or "tensor"]
    if isinstance(tree, np.ndarray):
        finite = tree.dtype.kind not in "fc" or bool(np.isfinite(tree).all())
        return [] if finite else [prefix or "array"]
    if isinstance(tree, Mapping):
        return [
            name for key, value in tree.items() for name in nonfinite_tensors(value, f"{prefix}[{key!r}]" if prefix else str(key))
        ]
    if isinstance(tree, (list, tuple)):
        return [name for i, value in enumerate(tree) for name in nonfinite_tensors(value, f"{prefix}[{i}]")]
    return []


def require_finite_model(model: Any, what: str) -> None:
    """Raise unless every floating weight and buffer (normalisation statistics) of ``model`` is finite.

    Args:
        model: A ``torch.nn.Module``.
        what: What it is, for the message (``"the trained MLPDynamics"``).

    Raises:
        NonFiniteModelError: naming the tensors that hold NaN or inf.
    """
    bad = [key for key, value in model.state_dict().items() if nonfinite_tensors(value)]
    if bad:
        shown = ", ".join(bad[:6]) + (f" and {len(bad) - 6} more" if len(bad) > 6 else "")
        raise NonFiniteModelError(
            f"{what} has non-finite (NaN or inf) weights or normalisation statistics: {shown}; it is not returned or saved "
            "— check the data for NaN/inf or huge values, or lower the learning rate"
        )
