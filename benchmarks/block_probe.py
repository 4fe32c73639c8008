"""Row-block size of ``mlp_forward``: the shipped HalfCheetah model at 10,000 rows, per thread count and block size.

Interleaved medians (ms) of ``residual_mppi_gym.nn.mlp_forward`` in fp32 and bf16 for each
``--blocks`` size (``0``: the default, ``BLOCK_BYTES`` per thread; ``10000``: one block) at
each ``--threads`` count, beside torch's own forward of the same weights (``nn.Mish``, whole
batch). Run it on an idle machine and on a busy one: with the cores taken by other work, many
short parallel regions (small blocks × threads) cost far more than on an idle machine.

Usage::

    python benchmarks/block_probe.py [--threads 1,2] [--blocks 0,2048,4096,10000] [--rounds 7]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _shared import UserModel, machine_line, shipped_halfcheetah

from residual_mppi_gym.nn import mlp_forward


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--threads", default="1,2")
    parser.add_argument("--blocks", default="0,2048,4096,10000")
    parser.add_argument("--rounds", type=int, default=7)
    args = parser.parse_args()
    print(machine_line("cpu", f", {args.rounds} rounds, medians"))
    _, model, _ = shipped_halfcheetah()
    user = UserModel(model)
    z = torch.randn(10_000, 23, generator=torch.Generator().manual_seed(0))
    runs = {}
    for threads in (int(t) for t in args.threads.split(",")):
        runs[(threads, "torch nn.Mish, whole batch")] = lambda: user.net(z)
        for rows in (int(b) for b in args.blocks.split(",")):
            label = "default" if rows == 0 else str(rows)
            for prec in ("fp32", "bf16"):
                block = None if rows == 0 else rows
                runs[(threads, f"{prec}, blocks {label}")] = lambda p=prec, b=block: mlp_forward(model.net, z, p, block_rows=b)
    times = {k: [] for k in runs}
    keys = list(runs)
    with torch.inference_mode():
        for r in range(args.rounds + 1):
            for key in keys[r % len(keys) :] + keys[: r % len(keys)]:
                torch.set_num_threads(key[0])
                start = time.perf_counter()
                runs[key]()
                if r:  # the first round warms up
                    times[key].append((time.perf_counter() - start) * 1e3)
    print("| threads | forward | ms |\n|---|---|---|")
    for key in keys:
        print(f"| {key[0]} | {key[1]} | {statistics.median(times[key]):.1f} |")


if __name__ == "__main__":
    main()
