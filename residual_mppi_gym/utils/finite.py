"""The one check every acting path runs before an action reaches an env: it must be finite.

The package's guarantee — no non-finite action is ever executed — is enforced here, at the
last moment before ``env.step`` in every wrapper, policy, collector and evaluation loop of the
package (``docs/guarantees.md`` lists them and the tests that check each).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from residual_mppi_gym.errors import NonFiniteActionError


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
