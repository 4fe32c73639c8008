"""Fast inference forwards of ``Linear``/activation stacks: row blocks, cheap Mish, optional bfloat16 matmuls.

:func:`mlp_forward` runs an ``nn.Sequential`` of ``nn.Linear`` layers and elementwise
activations (Mish, ReLU, SiLU, Tanh, ELU, Identity) for inference:

* **Row blocks** (CPU): the rows go through *all* layers in blocks of :data:`BLOCK_BYTES`
  of activations per thread (2,048 rows of 256 float32), so each layer's output is still in the L2 cache
  when its activation and the next matmul read it. Mish is computed in place
  (:func:`~residual_mppi_gym.nn.mish.mish_`). On other devices the whole batch goes at once.
* **bf16**: hidden layers multiply in bfloat16 (AMX/AVX512-BF16 on CPU, tensor cores on
  CUDA) with bfloat16 copies of the weights, cached per layer and rebuilt whenever a weight
  changes (its version counter or storage; e.g. after an optimiser step). Activations other
  than ReLU are computed in float32 from the bfloat16 matmul output and rounded to bfloat16
  for the next matmul. The output layer (``head_fp32``) reads those float32 activations and
  runs in float32: it has few columns, so it costs little, and it keeps the output's own
  rounding at float32. The result is in the input's dtype.

* **compile** (opt-in, CPU): each block's whole stack through ``torch.compile``
  (:mod:`residual_mppi_gym.nn.compiled`: measured ~0.7× the eager bf16 time; a few seconds of
  compilation on first use, announced; eager if compilation fails).

Autograd (training) and networks of other modules take the plain path, ``net(x)`` (under
:func:`torch.autocast` for bf16), so a training step sees ordinary modules.
"""

from __future__ import annotations

import weakref
from collections.abc import Sequence
from typing import Any, cast

import torch
from torch import nn

from residual_mppi_gym.nn.compiled import MIN_ROWS, Signature, run_compiled
from residual_mppi_gym.nn.mish import Mish, mish_
from residual_mppi_gym.nn.scope import MATMUL_DTYPES, check_precision, current_compile, current_precision

Tensor = torch.Tensor
F = nn.functional

#: Activations of one row block per torch thread, in bytes (float32 rows of the widest layer):
#: 2,048 rows of 256 per thread. Measured on the development CPU (2 MiB of L2 per core),
#: interleaved, 10,000 rows, the 4×256 Mish model, bf16: 1 thread 27.7 / 26.8 / 39.9 ms in
#: blocks of 1,024 / 2,048 / unblocked; 2 threads 20.7 / 18.7 / 17.8 / 18.5 ms in blocks of
#: 1,024 / 2,048 / 3,072 / 4,096. Scaling with the threads keeps the number of parallel regions
#: down: with both cores also busy with other work, 2 threads took 605 ms in blocks of 2,048
#: and 256 ms in blocks of 4,096 (1 thread: 49 ms; an oversubscribed CPU wants 1 thread).
BLOCK_BYTES = 2048 * 256 * 4

#: Elementwise activations the fast path applies itself (exact types: a subclass may compute otherwise).
ACTIVATIONS: tuple[type, ...] = (Mish, nn.Mish, nn.ReLU, nn.SiLU, nn.Tanh, nn.ELU, nn.Identity)

_KINDS: dict[type, str] = {Mish: "mish", nn.Mish: "mish", nn.ReLU: "relu", nn.SiLU: "silu", nn.Tanh: "tanh",
                           nn.ELU: "elu", nn.Identity: "identity"}  # fmt: skip

_Layer = tuple[nn.Linear, list[nn.Module]]
_plans: weakref.WeakKeyDictionary[nn.Module, tuple[tuple[int, ...], list[_Layer] | None]] = weakref.WeakKeyDictionary()
_bf16: weakref.WeakKeyDictionary[nn.Linear, tuple[tuple[Any, ...], Tensor, Tensor | None]] = weakref.WeakKeyDictionary()
_stacked: weakref.WeakKeyDictionary[nn.Linear, tuple[tuple[Any, ...], nn.Linear]] = weakref.WeakKeyDictionary()


def _plan(net: nn.Module) -> list[_Layer] | None:
    """``[(linear, [activations after it])]`` of a supported Sequential, else ``None`` (cached per module list)."""
    if not isinstance(net, nn.Sequential):
        return None
    modules = list(net)
    key = tuple(id(m) for m in modules)
    cached = _plans.get(net)
    if cached is not None and cached[0] == key:
        return cached[1]
    layers: list[_Layer] = []
    supported = True
    for module in modules:
        if isinstance(module, nn.Linear):
            layers.append((module, []))
        elif type(module) in ACTIVATIONS and layers:
            layers[-1][1].append(module)
        elif type(module) is nn.Identity:
            continue
        else:
            supported = False
            break
    plan = layers if supported and layers else None
    _plans[net] = (key, plan)
    return plan


def activate_(module: nn.Module, x: Tensor) -> Tensor:
    """Apply the elementwise activation ``module`` (one of :data:`ACTIVATIONS`) to float32/float64 ``x`` in place."""
    kind = type(module)
    if kind is Mish or kind is nn.Mish:
        return mish_(x)
    if kind is nn.ReLU:
        return x.relu_()
    if kind is nn.SiLU:
        return F.silu(x, inplace=True)
    if kind is nn.Tanh:
        return x.tanh_()
    if kind is nn.ELU:
        return F.elu_(x, cast(nn.ELU, module).alpha)
    return x


def _activate(module: nn.Module, x: Tensor) -> Tensor:
    """Apply an elementwise activation out of place (other devices: their fused kernels)."""
    kind = type(module)
    if kind is Mish or kind is nn.Mish:
        return F.mish(x)
    return x if kind is nn.Identity else module(x)


def tensor_version(t: Tensor) -> int:
    """``t``'s in-place version counter (-1 for an inference tensor, which has none): a cache key that changes with ``t``."""
    try:
        return t._version
    except RuntimeError:  # an inference tensor has no version counter (and cannot be changed in place outside one)
        return -1


def _bf16_weights(layer: nn.Linear) -> tuple[Tensor, Tensor | None]:
    """Cached bfloat16 copies of a layer's weight and bias, rebuilt when either changes."""
    w, b = layer.weight, layer.bias
    key = (w.data_ptr(), tensor_version(w), w.device) + ((b.data_ptr(), tensor_version(b)) if b is not None else ())
    cached = _bf16.get(layer)
    if cached is not None and cached[0] == key:
        return cached[1], cached[2]
    with torch.inference_mode(False), torch.no_grad():  # normal tensors, usable outside inference mode too
        wb = w.detach().to(torch.bfloat16)
        bb = b.detach().to(torch.bfloat16) if b is not None else None
    _bf16[layer] = (key, wb, bb)
    return wb, bb


def _param_key(layer: nn.Linear) -> tuple[Any, ...]:
    w, b = layer.weight, layer.bias
    return (id(layer), w.data_ptr(), tensor_version(w), w.device) + ((b.data_ptr(), tensor_version(b)) if b is not None else ())


def _stacked_head(heads: Sequence[nn.Linear]) -> nn.Linear:
    """One ``nn.Linear`` whose outputs are those of ``heads`` side by side (cached while their weights are unchanged)."""
    if len(heads) == 1:
        return heads[0]
    key = tuple(_param_key(layer) for layer in heads)
    cached = _stacked.get(heads[0])
    if cached is None or cached[0] != key:
        with torch.inference_mode(False), torch.no_grad():
            first = heads[0].weight
            stacked = nn.Linear(first.shape[1], sum(h.out_features for h in heads), device=first.device, dtype=first.dtype)
            stacked.weight.copy_(torch.cat([h.weight.detach() for h in heads]))
            stacked.bias.copy_(torch.cat([h.bias.detach() if h.bias is not None else first.new_zeros(h.out_features)
                                          for h in heads]))  # fmt: skip
            stacked.requires_grad_(False)
        cached = (key, stacked)
        _stacked[heads[0]] = cached
    return cached[1]


def _needs_autograd(net: nn.Module, x: Tensor) -> bool:
    if not torch.is_grad_enabled():
        return False
    return x.requires_grad or any(p.requires_grad for p in net.parameters())


def _block_rows(layers: list[_Layer]) -> int:
    """Rows per CPU block: :data:`BLOCK_BYTES` of float32 activations of the widest layer per torch thread."""
    widest = max(max(layer.in_features, layer.out_features) for layer, _ in layers)
    return max(16, BLOCK_BYTES * max(1, torch.get_num_threads()) // (4 * widest))


def _run_fp(layers: list[_Layer], h: Tensor) -> Tensor:
    """One block in the input's dtype, activations in place."""
    for layer, acts in layers:
        h = F.linear(h, layer.weight, layer.bias)
        for act in acts:
            h = activate_(act, h)
    return h


def _run_bf16(layers: list[_Layer], h: Tensor, head_fp32: bool) -> Tensor:
    """One block with bfloat16 matmuls, in ``h``'s dtype (float32/float64) out.

    Activations are computed in ``h``'s dtype from the bfloat16 matmul output and rounded to
    bfloat16 only for the next matmul; ReLU between bfloat16 layers stays in bfloat16 (exact).
    """
    dtype = h.dtype
    wide: Tensor | None = h  # the current activations in ``dtype`` (None: only the bfloat16 copy exists)
    narrow: Tensor | None = None  # … in bfloat16, made when a bfloat16 matmul needs them
    last = len(layers) - 1
    for i, (layer, acts) in enumerate(layers):
        if i == last and head_fp32:
            x = wide if wide is not None else narrow.to(dtype)  # type: ignore[union-attr]
            out = F.linear(x, layer.weight.to(dtype), None if layer.bias is None else layer.bias.to(dtype))
            for act in acts:
                out = activate_(act, out)
            return out
        if narrow is None:
            narrow = wide.to(torch.bfloat16)  # type: ignore[union-attr]
        y = F.linear(narrow, *_bf16_weights(layer))
        if i < last and all(type(a) in (nn.ReLU, nn.Identity) for a in acts):  # exact in bfloat16
            for act in acts:
                y = activate_(act, y)
            narrow, wide = y, None
            continue
        wide, narrow = y.to(dtype), None  # the last layer's output is cast anyway: its ReLU is cheaper in float32
        for act in acts:
            wide = activate_(act, wide)
    return wide  # type: ignore[return-value]


def _run_device(layers: list[_Layer], h: Tensor, bf16: bool, head_fp32: bool) -> Tensor:
    """Whole batch on a non-CPU device (fused activation kernels; bf16 activations in bf16)."""
    dtype = h.dtype
    last = len(layers) - 1
    h = h.to(torch.bfloat16) if bf16 else h
    for i, (layer, acts) in enumerate(layers):
        if bf16 and not (i == last and head_fp32):
            weight, bias = _bf16_weights(layer)
        else:
            h = h.to(dtype)
            weight, bias = layer.weight.to(dtype), None if layer.bias is None else layer.bias.to(dtype)
        h = F.linear(h, weight, bias)
        for act in acts:
            h = _activate(act, h)
    return h.to(dtype)


def _signature(layers: list[_Layer]) -> Signature:
    return tuple(tuple((_KINDS[type(a)], float(getattr(a, "alpha", 0.0))) for a in acts) for _, acts in layers)


def _describe(layers: list[_Layer]) -> str:
    widths = [layers[0][0].in_features] + [layer.out_features for layer, _ in layers]
    return "MLP " + "→".join(map(str, widths))


def _block_weights(
    layers: list[_Layer], bf16: bool, head_fp32: bool, dtype: torch.dtype
) -> tuple[list[Tensor], list[Tensor | None]]:
    """The weights and biases each layer of a compiled block multiplies with (bfloat16 copies where it runs bf16)."""
    weights, biases = [], []
    last = len(layers) - 1
    for i, (layer, _) in enumerate(layers):
        if bf16 and not (i == last and head_fp32):
            w, b = _bf16_weights(layer)
        else:
            w = layer.weight.detach().to(dtype)
            b = None if layer.bias is None else layer.bias.detach().to(dtype)
        weights.append(w)
        biases.append(b)
    return weights, biases


def mlp_forward(
    net: nn.Module,
    x: Tensor,
    precision: str | None = None,
    *,
    head_fp32: bool = True,
    block_rows: int | None = None,
    compile: bool | None = None,
) -> Tensor:
    """``net(x)`` for inference, blocked and (for ``"bf16"``) with bfloat16 matmuls.

    Args:
        net: Usually an ``nn.Sequential`` of ``nn.Linear`` and elementwise activations; any
            other module runs as ``net(x)`` (under :func:`torch.autocast` for ``"bf16"``).
        x: ``(N, d_in)`` inputs (float32 or float64).
        precision: ``"fp32"`` or ``"bf16"``; ``None``: :func:`~residual_mppi_gym.nn.scope.current_precision`.
        head_fp32: For ``"bf16"``, run the last ``Linear`` in float32: an output layer has few
            columns, so this costs little and keeps the output's own rounding at float32.
        block_rows: Rows per block on CPU (``None``: :data:`BLOCK_BYTES` of the widest layer per thread).
        compile: Run each CPU block through ``torch.compile`` (:mod:`residual_mppi_gym.nn.compiled`);
            ``None``: :func:`~residual_mppi_gym.nn.scope.current_compile`.

    Returns:
        ``(N, d_out)`` in ``x``'s dtype: the same values as ``net(x)`` up to float32 rounding
        for ``"fp32"``; from bfloat16-rounded hidden activations for ``"bf16"``.

    Example:
        >>> import torch
        >>> from torch import nn
        >>> net = nn.Sequential(nn.Linear(3, 64), nn.Mish(), nn.Linear(64, 2))
        >>> x = torch.randn(1000, 3)
        >>> with torch.no_grad():
        ...     torch.allclose(mlp_forward(net, x), net(x), atol=1e-6)
        True
    """
    return _mlp(net, x, (), precision, head_fp32, block_rows, compile)


def mlp_heads(
    net: nn.Module,
    x: Tensor,
    heads: Sequence[nn.Linear],
    precision: str | None = None,
    *,
    head_fp32: bool = True,
    block_rows: int | None = None,
    compile: bool | None = None,
) -> tuple[Tensor, ...]:
    """``tuple(head(net(x)) for head in heads)``, with the heads inside :func:`mlp_forward`'s blocks.

    The heads (SAC's ``mu`` and ``log_std``, PPO's ``action_net``, a ``value_net``) run as one
    stacked matmul on each block's trunk output while it is still in the cache, in float32
    (``head_fp32``) for ``"bf16"``: a skinny float32 matmul costs about the same for 6 or 12
    columns, so two heads cost one, and the trunk's output is never written out whole.

    Args:
        net: The trunk (as for :func:`mlp_forward`).
        x: ``(N, d_in)`` inputs.
        heads: ``nn.Linear`` layers reading the trunk's output.
        precision: As for :func:`mlp_forward`.
        head_fp32: Run the stacked heads in float32 under ``"bf16"``.
        block_rows: As for :func:`mlp_forward`.
        compile: As for :func:`mlp_forward`.

    Returns:
        One ``(N, out_i)`` tensor per head, in ``x``'s dtype.
    """
    if not heads:
        raise ValueError("mlp_heads needs at least one head; use mlp_forward")
    out = _mlp(net, x, tuple(heads), precision, head_fp32, block_rows, compile)
    return tuple(out.split([head.out_features for head in heads], dim=1))


def _mlp(
    net: nn.Module,
    x: Tensor,
    heads: tuple[nn.Linear, ...],
    precision: str | None,
    head_fp32: bool,
    block_rows: int | None,
    compile: bool | None,
) -> Tensor:
    """:func:`mlp_forward` / :func:`mlp_heads` (their outputs side by side)."""
    value = check_precision(current_precision() if precision is None else precision)
    bf16 = value == "bf16"
    layers = _plan(net)
    plain = layers is None or _needs_autograd(net, x) or any(_needs_autograd(h, x) for h in heads)
    if layers is None or plain or x.dim() != 2 or x.dtype not in (torch.float32, torch.float64):
        if bf16:
            with torch.autocast(x.device.type, dtype=MATMUL_DTYPES[value]):
                out = net(x)
            out = out.to(x.dtype)
        else:
            out = net(x)
        return torch.cat([head(out) for head in heads], dim=1) if heads else out
    if heads:
        layers = [*layers, (_stacked_head(heads), [])]
    return _forward(layers, x, bf16, head_fp32, block_rows, current_compile() if compile is None else compile)


def _forward(layers: list[_Layer], x: Tensor, bf16: bool, head_fp32: bool, block_rows: int | None, compile: bool) -> Tensor:
    """:func:`mlp_forward` of a supported stack: the whole batch off CPU, else row blocks (compiled or eager)."""
    if x.device.type != "cpu":
        return _run_device(layers, x, bf16, head_fp32)
    rows = x.shape[0]
    step = block_rows if block_rows is not None else _block_rows(layers)
    compiled = compile and rows >= MIN_ROWS
    if compiled:
        signature, (weights, biases) = _signature(layers), _block_weights(layers, bf16, head_fp32, x.dtype)

    def run(block: Tensor) -> Tensor:
        if compiled and block.shape[0] >= MIN_ROWS:
            out = run_compiled(signature, bf16, head_fp32, block, weights, biases, _describe(layers))
            if out is not None:
                return out
        return _run_bf16(layers, block, head_fp32) if bf16 else _run_fp(layers, block)

    if rows <= step:
        return run(x)
    out = torch.empty((rows, layers[-1][0].out_features), dtype=x.dtype, device=x.device)
    for start in range(0, rows, step):
        out[start : start + step] = run(x[start : start + step])
    return out
