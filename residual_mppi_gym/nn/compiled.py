"""``torch.compile`` of a row block's whole layer stack (opt-in: ``MPPIConfig(compile=True)``).

Measured on the development CPU (``benchmarks/compile_probe.py``, 1 thread, interleaved):
compiling ``F.mish`` or the exp-form Mish alone gains nothing over the eager in-place form on
L2-sized blocks, but compiling a block's *whole* stack (matmuls, bias, Mish, the bfloat16
casts between layers) lets inductor fuse every elementwise pass into the matmuls' epilogues:
the shipped 4×256 Mish model's bf16 forward at 10,000 rows takes ~0.65–0.7× the eager time,
fp32 ~0.85–0.9×, the SAC actor's bf16 trunk ~0.75×.

What it costs and how it fails:

* **Warm-up.** The first call for a network architecture compiles (~2–6 s per architecture
  on the development CPU, once per process); it is announced with a ``logging`` warning
  (``residual_mppi_gym.nn``) naming the network, and :meth:`ResidualMPPI.__init__` announces
  ``compile=True`` too. Shapes are dynamic (one compile for every batch size ≥ 2); blocks of
  fewer than :data:`MIN_ROWS` rows (the nominal's batch-1 calls) run eager.
* **No hard requirement.** If compilation fails (no C++ compiler, an unsupported torch), a
  warning says so once and that architecture runs eager from then on: plans are the same
  up to float rounding either way.
* CPU only; other devices run their fused eager kernels.
"""

from __future__ import annotations

import logging
import time
import warnings
from collections.abc import Callable, Sequence
from typing import Any

import torch
from torch import nn

Tensor = torch.Tensor
F = nn.functional
logger = logging.getLogger("residual_mppi_gym.nn")

#: Blocks with fewer rows than this run eager (batch-1 nominal calls; no recompile for size 1).
MIN_ROWS = 64

#: One layer: its activations as ``(kind, parameter)`` (``parameter``: ELU's alpha, else 0.0).
Signature = tuple[tuple[tuple[str, float], ...], ...]

_compiled: dict[tuple[Any, ...], Callable[..., Tensor]] = {}
_failed: set[tuple[Any, ...]] = set()


def _activation(kind: str, alpha: float, x: Tensor) -> Tensor:
    if kind == "mish":
        n = torch.exp(x)
        return x / (1.0 + 1.0 / (n + 0.5 * n * n))  # the exact exp form of residual_mppi_gym.nn.mish
    if kind == "relu":
        return torch.relu(x)
    if kind == "silu":
        return F.silu(x)
    if kind == "tanh":
        return torch.tanh(x)
    if kind == "elu":
        return F.elu(x, alpha)
    return x


def _stack(signature: Signature, bf16: bool, head_fp32: bool) -> Callable[[Tensor, list[Tensor], list[Tensor | None]], Tensor]:
    """The block forward of :func:`~residual_mppi_gym.nn.forward.mlp_forward` as a function of tensors only."""
    last = len(signature) - 1

    def stack(h: Tensor, weights: list[Tensor], biases: list[Tensor | None]) -> Tensor:
        dtype = h.dtype
        x = h
        for i, acts in enumerate(signature):
            narrow = bf16 and not (i == last and head_fp32)
            x = F.linear(x.to(torch.bfloat16) if narrow else x, weights[i], biases[i]).to(dtype)
            for kind, alpha in acts:
                x = _activation(kind, alpha, x)
        return x

    # A code object of its own per architecture: torch.compile keeps its compiled graphs (and its
    # recompile limit) per code object, so networks do not evict each other.
    stack.__code__ = stack.__code__.replace(co_name=f"mlp_block_{abs(hash((signature, bf16, head_fp32))):x}")
    return stack


def run_compiled(
    signature: Signature,
    bf16: bool,
    head_fp32: bool,
    block: Tensor,
    weights: Sequence[Tensor],
    biases: Sequence[Tensor | None],
    what: str,
) -> Tensor | None:
    """The compiled block forward's output, or ``None`` when compilation is unavailable for it (run eager)."""
    key = (signature, bf16, head_fp32)
    if key in _failed:
        return None
    fn = _compiled.get(key)
    first = fn is None
    if fn is None:
        logger.warning(
            "residual_mppi_gym: torch.compile of %s (%s, %d layers): the first call compiles, a few seconds, "
            "once per process and architecture",
            what,
            "bf16" if bf16 else "fp32",
            len(signature),
        )
        fn = torch.compile(_stack(signature, bf16, head_fp32), dynamic=True)
        _compiled[key] = fn
    started = time.perf_counter()
    try:
        out = fn(block, list(weights), list(biases))
    except Exception as exc:  # any compiler failure: fall back to eager, planning is unchanged
        _failed.add(key)
        _compiled.pop(key, None)
        warnings.warn(
            f"torch.compile of {what} failed ({type(exc).__name__}: {str(exc)[:200]}); running it eager",
            RuntimeWarning,
            stacklevel=3,
        )
        return None
    if first:
        logger.warning("residual_mppi_gym: compiled %s in %.1f s", what, time.perf_counter() - started)
    return out


def reset() -> None:
    """Forget every compiled forward and failure (tests; after changing torch's compile settings)."""
    _compiled.clear()
    _failed.clear()
