"""The precision of network forwards: ``"fp32"`` (exact) or ``"bf16"`` (bfloat16 matmuls).

The planner runs every plan inside :func:`precision` with its ``MPPIConfig.precision``. The
package's networks read :func:`current_precision` when they run:
:class:`~residual_mppi_gym.dynamics.MLPDynamics` and
:class:`~residual_mppi_gym.dynamics.SplitStateDynamics` through
:func:`~residual_mppi_gym.nn.forward.mlp_forward`, :class:`~residual_mppi_gym.priors.SB3Prior`
for its actor, critic and value networks, :class:`~residual_mppi_gym.priors.TorchPrior` by
running its function under :func:`torch.autocast`. Everything else the planner computes (noise,
actions, rewards, ``log π``, scores, weights, the update) stays in the planner's dtype: the
scope only tells networks how to multiply, it does not turn on autocast around the planner.

A model of your own (a plain callable) runs as written; read :func:`current_precision` in it,
or wrap it in :func:`torch.autocast`, to make it follow the setting.

The setting is per thread (a planner in one thread does not change another's).

Example:
    >>> current_precision()
    'fp32'
    >>> with precision("bf16"):
    ...     current_precision()
    'bf16'
    >>> current_precision()
    'fp32'
"""

from __future__ import annotations

import functools
import threading
import warnings
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any, Literal, TypeVar

import torch

Precision = Literal["fp32", "bf16"]
PRECISIONS: tuple[str, ...] = ("fp32", "bf16")
#: The torch dtype of the matmuls of each precision.
MATMUL_DTYPES: dict[str, torch.dtype] = {"fp32": torch.float32, "bf16": torch.bfloat16}

_local = threading.local()
F = TypeVar("F", bound=Callable[..., Any])


def check_precision(value: Any, what: str = "precision") -> str:
    """Return ``value`` if it is one of :data:`PRECISIONS`, else raise ``ValueError``."""
    if not isinstance(value, str) or value not in PRECISIONS:
        raise ValueError(f"{what} must be one of {PRECISIONS}, got {value!r}")
    return value


def current_precision() -> str:
    """The precision network forwards run in on this thread (``"fp32"`` outside any scope)."""
    return getattr(_local, "value", "fp32")


@contextmanager
def precision(value: str) -> Iterator[None]:
    """Run the package's network forwards in ``value`` (``"fp32"`` or ``"bf16"``) inside the block.

    Args:
        value: One of :data:`PRECISIONS`.

    Raises:
        ValueError: for another value.
    """
    check_precision(value)
    previous = current_precision()
    _local.value = value
    try:
        yield
    finally:
        _local.value = previous


def with_precision(fn: F, value: str) -> F:
    """``fn`` that runs in :func:`precision` ``(value)``: e.g. a bf16 model for another planner.

    Example:
        >>> step = with_precision(lambda x, u: current_precision(), "bf16")
        >>> step(None, None)
        'bf16'
    """
    check_precision(value)

    @functools.wraps(fn)
    def wrapped(*args: Any, **kwargs: Any) -> Any:
        with precision(value):
            return fn(*args, **kwargs)

    return wrapped  # type: ignore[return-value]


@functools.lru_cache(maxsize=1)
def cpu_has_bf16_units() -> bool | None:
    """Whether this CPU multiplies bfloat16 in hardware (AMX-BF16 or AVX512-BF16); ``None`` if unknown.

    Read from ``/proc/cpuinfo`` (Linux); other systems give ``None``.
    """
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as fh:
            for line in fh:
                if line.startswith("flags"):
                    flags = set(line.split(":", 1)[1].split())
                    return bool(flags & {"amx_bf16", "avx512_bf16"})
    except OSError:
        return None
    return None


def warn_if_slow(value: str, device: torch.device) -> None:
    """Warn when ``"bf16"`` is asked for on a CPU without bfloat16 units (emulated there: slower than fp32).

    Python shows the warning once per call site.
    """
    if value != "bf16" or device.type != "cpu" or cpu_has_bf16_units() is not False:
        return
    warnings.warn(
        "precision='bf16' on a CPU without AMX-BF16 or AVX512-BF16: bfloat16 matmuls are emulated and usually "
        "slower than float32 here; precision='fp32' is likely faster",
        RuntimeWarning,
        stacklevel=3,
    )
