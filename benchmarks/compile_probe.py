"""Does ``torch.compile`` make the Mish MLP faster than the eager exp-form Mish in row blocks? (issue 15, item 2)

Interleaved medians, per 10,000 rows of 256, of: the eager exp-form Mish
(:func:`residual_mppi_gym.nn.mish_`) against its compiled form, in float32 and bfloat16 (float32
arithmetic, bfloat16 in and out), on 2,048-row blocks; and the shipped HalfCheetah model's
whole bf16 forward, eager (:func:`residual_mppi_gym.nn.mlp_forward`) against the same per-block
layer stack compiled. Compile times are printed too (they would land in a first plan).

Usage::

    python benchmarks/compile_probe.py [--threads 1] [--rounds 15]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import torch
import torch.nn.functional as F

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _shared import machine_line, shipped_halfcheetah

from residual_mppi_gym.nn import mish_, mlp_forward

ROWS, BLOCK = 10_000, 2048


def exp_mish(x: torch.Tensor) -> torch.Tensor:
    """The exp form, out of place, float32 arithmetic, in x's dtype out (what torch.compile fuses)."""
    y = x.float()
    n = torch.exp(y)
    q = n + 0.5 * n * n
    return (y / (1.0 + 1.0 / q)).to(x.dtype)


def eager_bf16_mish(x: torch.Tensor) -> torch.Tensor:
    return mish_(x.float()).to(torch.bfloat16)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--rounds", type=int, default=15)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    print(machine_line("cpu", f", {args.threads} thread(s), {args.rounds} rounds, medians"))
    _, model, _ = shipped_halfcheetah()
    net = model.net
    block = torch.randn(BLOCK, 256) * 3
    block16 = block.bfloat16()
    z = torch.randn(ROWS, 23)
    layers = [m for m in net if isinstance(m, torch.nn.Linear)]
    weights = [(w.weight.detach().bfloat16(), w.bias.detach().bfloat16()) for w in layers[:-1]]
    head = (layers[-1].weight.detach(), layers[-1].bias.detach())

    def stack(h: torch.Tensor) -> torch.Tensor:
        h = h.bfloat16()
        for w, b in weights[:-1]:
            h = exp_mish(F.linear(h, w, b))
        y = F.linear(h, *weights[-1]).float()
        n = torch.exp(y)
        y = y / (1.0 + 1.0 / (n + 0.5 * n * n))
        return F.linear(y, *head)

    compiled: dict[str, object] = {}
    for name, fn, arg in (("mish fp32", exp_mish, block), ("mish bf16", exp_mish, block16), ("stack bf16", stack, z[:BLOCK])):
        started = time.perf_counter()
        c = torch.compile(fn, dynamic=False)
        with torch.inference_mode():
            c(arg)
        compiled[name] = c
        print(f"compile {name}: {time.perf_counter() - started:.1f} s (first call)")

    def blocked(fn):
        def run() -> torch.Tensor:
            out = torch.empty(ROWS, 17)
            for s in range(0, ROWS, BLOCK):
                out[s : s + BLOCK] = fn(z[s : s + BLOCK])
            return out

        return run

    scale = ROWS / BLOCK
    runs = {
        "mish fp32 eager (mish_)": (lambda: mish_(block.clone()), scale),
        "mish fp32 compiled": (lambda: compiled["mish fp32"](block), scale),
        "mish bf16 eager (cast, mish_, cast)": (lambda: eager_bf16_mish(block16), scale),
        "mish bf16 compiled": (lambda: compiled["mish bf16"](block16), scale),
        "clone (subtract from mish fp32 eager)": (lambda: block.clone(), scale),
        "model bf16 eager (mlp_forward)": (lambda: mlp_forward(net, z, "bf16"), 1.0),
        "model bf16 compiled per block": (blocked(compiled["stack bf16"]), 1.0),
        "model fp32 eager (mlp_forward)": (lambda: mlp_forward(net, z, "fp32"), 1.0),
    }
    times: dict[str, list[float]] = {k: [] for k in runs}
    with torch.inference_mode():
        for fn, _ in runs.values():
            fn()
        names = list(runs)
        for r in range(args.rounds):
            for name in names[r % len(names) :] + names[: r % len(names)]:
                fn, factor = runs[name]
                start = time.perf_counter()
                fn()
                times[name].append((time.perf_counter() - start) * 1e3 * factor)
        ref = mlp_forward(net, z, "bf16")
        err = ((blocked(compiled["stack bf16"])() - ref).norm() / ref.norm()).item()
    print("| what (per 10,000 rows) | ms |\n|---|---|")
    for name in names:
        print(f"| {name} | {statistics.median(times[name]):.2f} |")
    print(f"compiled vs eager bf16 model output: relative difference {err:.1e}")


if __name__ == "__main__":
    main()
