"""Network building blocks for fast planning: an exact cheap Mish, precision scopes, blocked forwards.

* :class:`Mish` / :func:`mish` / :func:`mish_` — ``x·tanh(softplus(x))`` in an exp form that
  costs a third of torch's CPU ``F.mish`` and gives the same values to float32 rounding.
* :func:`precision`, :func:`current_precision`, :func:`with_precision` — the ``"fp32"`` /
  ``"bf16"`` setting the package's networks read (``MPPIConfig.precision``).
* :func:`mlp_forward` — a ``Linear``/activation stack for inference in cache-sized row blocks,
  with bfloat16 matmuls under ``"bf16"``.
"""

from residual_mppi_gym.nn.forward import mlp_forward, mlp_heads
from residual_mppi_gym.nn.mish import Mish, mish, mish_
from residual_mppi_gym.nn.scope import (
    MATMUL_DTYPES,
    PRECISIONS,
    Precision,
    check_precision,
    cpu_has_bf16_units,
    current_compile,
    current_precision,
    precision,
    with_precision,
)

__all__ = [
    "MATMUL_DTYPES",
    "PRECISIONS",
    "Mish",
    "Precision",
    "check_precision",
    "cpu_has_bf16_units",
    "current_compile",
    "current_precision",
    "mish",
    "mish_",
    "mlp_forward",
    "mlp_heads",
    "precision",
    "with_precision",
]
