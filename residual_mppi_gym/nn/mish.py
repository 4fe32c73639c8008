"""An exact Mish that is cheap on CPUs: ``mish(x) = x / (1 + 1/q)`` with ``q = n + n²/2``, ``n = eˣ``.

``mish(x) = x·tanh(softplus(x))`` and, with ``n = eˣ``, ``tanh(log(1 + n)) = n(n + 2)/(n(n + 2) + 2)``;
dividing by ``n(n + 2)`` gives ``1/(1 + 1/q)`` with ``q = n + n²/2``. It is the same function, not
an approximation: it matches :func:`torch.nn.functional.mish` to float32 rounding (a few ulp;
``tests/test_precision.py``). It needs no clamp: for large ``x``, ``q`` overflows to ``inf``,
``1/q`` is 0 and the result is ``x``; for very negative ``x``, ``1/q`` is huge or ``inf`` and the
result is ``x·q`` to full relative precision, or ``−0`` (no ``1 − …`` cancellation anywhere).

Why: torch's CPU ``F.mish`` costs ~10 ms on a (10000, 256) float32 tensor on the development
CPU, as long as the 256×256 float32 matmul before it and ~7× SiLU. This form is one ``exp``
and four cheap in-place passes (~2.5 ms on row blocks that stay in L2,
:func:`~residual_mppi_gym.nn.forward.mlp_forward`). On other devices (CUDA) ``F.mish`` is one
fused kernel already and is used as is.

Gradients: :func:`mish` under autograd uses a custom function whose backward is the closed form
``tanh(sp(x)) + x·σ(x)·(1 − tanh²(sp(x)))`` (what torch's ``mish_backward`` computes), from the
same ``q``; it saves only the input. It is differentiable once (no double backward).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import torch
from torch import nn
from torch.autograd.function import once_differentiable

Tensor = torch.Tensor

#: The backward clamps ``x`` here (``tanh(softplus(x))`` is 1 to float32 and float64 rounding above it).
_CLAMP = 20.0
_WIDE = (torch.float32, torch.float64)


def _inverse_ratio_(n: Tensor) -> Tensor:
    """``n = eˣ`` -> ``1 + 1/q`` with ``q = n + n²/2``, in place."""
    n.addcmul_(n, n, value=0.5)
    return n.reciprocal_().add_(1.0)


def _mish_value(x: Tensor) -> Tensor:
    """Exact Mish of a float32/float64 tensor, out of place, no autograd."""
    return x / _inverse_ratio_(torch.exp(x))


def mish_(x: Tensor) -> Tensor:
    """Exact Mish in place (no autograd): ``x ← x/(1 + 1/q)``; returns ``x``.

    Args:
        x: A float32 or float64 tensor (any shape) not needing gradients.

    Returns:
        ``x``, overwritten with ``mish(x)``.

    Example:
        >>> import torch
        >>> x = torch.tensor([-1.0, 0.0, 2.0])
        >>> torch.allclose(mish_(x.clone()), torch.nn.functional.mish(x))
        True
    """
    if x.dtype not in _WIDE:
        raise TypeError(f"mish_ computes in float32 or float64, got {x.dtype}; use mish(x) for other dtypes")
    return x.div_(_inverse_ratio_(torch.exp(x)))


class _MishFunction(torch.autograd.Function):
    """Exact Mish with the closed-form backward; saves only the input."""

    @staticmethod
    def forward(ctx: Any, x: Tensor) -> Tensor:
        ctx.save_for_backward(x)
        return _mish_value(x)

    @staticmethod
    @once_differentiable
    def backward(ctx: Any, grad: Tensor) -> Tensor:
        (x,) = ctx.saved_tensors
        n = torch.clamp(x, max=_CLAMP).exp_()
        q = torch.addcmul(n, n, n, value=0.5)
        inv = (q + 1.0).reciprocal_()  # 1 − t, t = tanh(softplus(x)) = q/(q + 1)
        t = q.mul_(inv)
        sigmoid = n.div_(n + 1.0)
        # t + x·σ·(1 − t)(1 + t)
        slope = (t + 1.0).mul_(inv).mul_(sigmoid).mul_(x).add_(t)
        return grad * slope


#: ``_MishFunction.apply`` with its type (torch leaves ``Function.apply`` unannotated).
_mish_autograd: Callable[[Tensor], Tensor] = _MishFunction.apply


def mish(x: Tensor) -> Tensor:
    """Exact Mish, ``x·tanh(softplus(x))``, the same values as :func:`torch.nn.functional.mish`.

    On CPU it is computed in the exp form of the module docstring (float32 for ``bfloat16``
    and ``float16`` inputs, rounded back to their dtype); on other devices it is ``F.mish``.
    Differentiable (custom backward on CPU).

    Args:
        x: Any floating tensor.

    Returns:
        A new tensor of ``x``'s shape and dtype.

    Example:
        >>> import torch
        >>> x = torch.linspace(-30.0, 30.0, 101)
        >>> torch.allclose(mish(x), torch.nn.functional.mish(x), rtol=1e-6, atol=1e-7)
        True
    """
    if x.device.type != "cpu":
        return nn.functional.mish(x)
    if x.dtype not in _WIDE:
        return mish(x.float()).to(x.dtype)
    if torch.is_grad_enabled() and x.requires_grad:
        return _mish_autograd(x)
    return _mish_value(x)


class Mish(nn.Module):
    """``nn.Mish`` with the cheap exact CPU form (:func:`mish`); no parameters, same state dict.

    Example:
        >>> import torch
        >>> Mish()(torch.zeros(2, 3)).shape
        torch.Size([2, 3])
    """

    def forward(self, x: Tensor) -> Tensor:
        """``(...) -> (...)``: Mish of ``x``."""
        return mish(x)
