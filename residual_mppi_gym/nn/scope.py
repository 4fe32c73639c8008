"""The precision of network forwards: ``"fp32"`` (exact) or ``"bf16"`` (bfloat16 matmuls).

The planner runs every plan inside :func:`precision` with its ``MPPIConfig.precision``. The
package's networks read :func:`current_precision` when they run:
:class:`~residual_mppi_gym.dynamics.MLPDynamics` and
:class:`~residual_mppi_gym.racing.split.SplitStateDynamics` through
:func:`~residual_mppi_gym.nn.forward.mlp_forward`, :class:`~residual_mppi_gym.priors.SB3Prior`
for its actor, critic and value networks, :class:`~residual_mppi_gym.priors.TorchPrior` by
running its function under :func:`torch.autocast`. Everything else the planner computes (noise,
actions, rewards, ``log π``, scores, weights, the update) stays in the planner's dtype: the
scope only tells networks how to multiply, it does not turn on autocast around the planner.

A model of your own (a plain callable) runs as written; read :func:`current_precision` in it,
or wrap it in :func:`torch.autocast`, to make it follow the setting.

The scope also carries ``MPPIConfig.compile`` (:func:`current_compile`): whether those MLP
forwards run through ``torch.compile`` on CPU (:mod:`residual_mppi_gym.nn.compiled`).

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
import logging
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


def current_compile() -> bool:
    """Whether the package's CPU forwards run ``torch.compile``-d on this thread (``False`` outside any scope)."""
    return getattr(_local, "compile", False)


@contextmanager
def precision(value: str, *, compile: bool | None = None) -> Iterator[None]:
    """Run the package's network forwards in ``value`` (``"fp32"`` or ``"bf16"``) inside the block.

    Args:
        value: One of :data:`PRECISIONS`.
        compile: Run the package's MLP forwards on CPU through ``torch.compile``
            (:func:`~residual_mppi_gym.nn.forward.mlp_forward`); ``None`` keeps the current setting.

    Raises:
        ValueError: for another value.
    """
    check_precision(value)
    if compile is not None and not isinstance(compile, bool):
        raise ValueError(f"compile must be True, False or None, got {compile!r}")
    previous, previous_compile = current_precision(), current_compile()
    _local.value = value
    _local.compile = previous_compile if compile is None else compile
    try:
        yield
    finally:
        _local.value, _local.compile = previous, previous_compile


def with_precision(fn: F, value: str, *, compile: bool | None = None) -> F:
    """``fn`` that runs in :func:`precision` ``(value, compile=compile)``: e.g. a bf16 model for another planner.

    Example:
        >>> step = with_precision(lambda x, u: current_precision(), "bf16")
        >>> step(None, None)
        'bf16'
    """
    check_precision(value)

    @functools.wraps(fn)
    def wrapped(*args: Any, **kwargs: Any) -> Any:
        with precision(value, compile=compile):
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


#: What ``precision="auto"`` may resolve to, and the probe that decides (:func:`resolve_precision`).
AUTO = "auto"


def resolve_precision(value: str, device: torch.device) -> str:
    """The precision a planner multiplies in: ``value`` itself, or for ``"auto"`` the fastest one here.

    ``"auto"`` is ``"bf16"`` where the hardware has bfloat16 matrix units — a CUDA device for
    which ``torch.cuda.is_bf16_supported()``, a CPU whose flags (``/proc/cpuinfo``,
    :func:`cpu_has_bf16_units`) include AMX-BF16 or AVX512-BF16 — and ``"fp32"`` elsewhere (an
    AVX2-only CPU multiplies bfloat16 ~47× slower than float32, docs/benchmarks.md), including where
    the probe cannot tell.
    """
    if value != AUTO:
        return check_precision(value)
    if device.type == "cuda":
        return "bf16" if torch.cuda.is_available() and torch.cuda.is_bf16_supported() else "fp32"
    if device.type == "cpu":
        return "bf16" if cpu_has_bf16_units() is True else "fp32"
    return "fp32"


def check_network_setting(value: str, device: torch.device, compile: bool = False) -> None:
    """Warn about a precision that is slow here; announce a ``compile=True`` warm-up (a planner calls this once).

    * ``"bf16"`` on a CPU without bfloat16 units (AMX-BF16, AVX512-BF16) is emulated there and
      usually slower than ``"fp32"``: a ``RuntimeWarning`` (Python shows it once per call site).
    * ``compile=True`` on CPU: a ``logging`` warning that the first plan compiles the networks
      (:mod:`residual_mppi_gym.nn.compiled`), so that time does not land in a first step unannounced.
    """
    if value == "bf16" and device.type == "cpu" and cpu_has_bf16_units() is False:
        warnings.warn(
            "precision='bf16' on a CPU without AMX-BF16 or AVX512-BF16: bfloat16 matmuls are emulated here and slower "
            "than float32 (a HalfCheetah plan ran 7.5x slower on an AVX2-only CPU, docs/benchmarks.md); "
            "use precision='fp32'",
            RuntimeWarning,
            stacklevel=3,
        )
    if compile and device.type == "cpu":
        logging.getLogger("residual_mppi_gym.nn").warning(
            "residual_mppi_gym: compile=True: the first plan compiles the model's and the prior's MLP forwards with "
            "torch.compile (a few seconds per network, once per process); later plans run the compiled code"
        )
