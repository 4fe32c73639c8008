"""Planner latency at the paper's (K, T), fp32 and bf16: Residual-MPPI vs its bare forwards vs pytorch_mppi.

For each torch thread count and setting, these are timed in interleaved rounds (the order
rotates every round, so background load hits all of them alike) and the medians and their
ratios printed as a Markdown table, one row per precision:

* **residual**, **greedy** — one ``ResidualMPPI.plan`` with ``MPPIConfig(precision=p)``, the
  residual objective (``r_R + ω′ log π``) and the greedy one (``r_R`` only, prior nominal);
  a precision written ``bf16+compile`` (or ``fp32+compile``) also sets ``compile=True``
  (``torch.compile`` of the MLP blocks; compiled before timing, in the warm-up);
* **bare** — exactly the network forwards the residual plan makes, in precision ``p``: the
  nominal's ``T`` prior modes and ``T−1`` model steps at batch 1, then ``T`` model forwards at
  batch ``K`` and the prior's log-prob, once at batch 1 for the shared ``x_0`` and ``T−1``
  times at batch ``K``;
* **GEMMs** — the matrix products of the plan's batch-``K`` forwards alone, nothing else: every
  ``Linear`` of the model ``T`` times and of the prior's actor ``T−1`` times, as ``torch.mm`` of
  ``(K, in) @ (in, out)`` in precision ``p`` (bfloat16 operands for bf16), no bias, activation or
  normalisation. ``residual / GEMMs`` is how close the whole plan is to the machine's own matmul
  speed on these shapes (1.0: the plan costs its matmuls and nothing more), on any CPU or GPU;
* **pytorch_mppi fp32 (user)** — pytorch_mppi 0.9.1's plain ``MPPI.command`` as a user runs
  it: float32, the same weights written in plain torch (``nn.Mish``, whole batch;
  ``_shared.UserModel``), under ``torch.inference_mode`` (it never disables autograd itself);
  no ``log π``;
* **pytorch_mppi (same model)** — the same, handed our model in precision ``p``
  (``residual_mppi_gym.nn.with_precision(model, p)``; for fp32 that is our fast-Mish model);
* **before** — the residual planner as it was before issue 15 (fp32, the ``UserModel``: torch's
  ``nn.Mish`` on the whole batch; the prior through SB3's own whole-batch calls,
  ``_shared.whole_batch_prior``), for the speed-up of the fp32 row; the first table checks that
  the fp32 planner plans the same as it, up to float32 rounding.

Settings: the shipped HalfCheetah SAC prior (2×256 ReLU) everywhere; the shipped HalfCheetah
model (4×256 Mish, 17 observations, 6 actions) at the paper's HalfCheetah, Ant/Swimmer and
Hopper ``(K, T)``; a 3×2048 Mish model of the same sizes (random weights) at the racing
``(500, 15)``.

Usage::

    python benchmarks/planner_latency.py [--precision fp32,bf16,bf16+compile] [--threads 1,2] [--rounds 7] \
        [--device cuda] [--only 0 3] [--json out.json]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _shared import UserModel, machine_line, shipped_halfcheetah, whole_batch_prior

from residual_mppi_gym import MPPIConfig, ResidualMPPI
from residual_mppi_gym.dynamics import MLPDynamics
from residual_mppi_gym.nn import precision, with_precision

N_OBS, N_ACT = 17, 6  # HalfCheetah's sizes

SETTINGS = [
    # (K, T, hidden layers (None: the shipped model), label)
    (10_000, 2, None, "HalfCheetah (10000, 2), shipped 4×256 Mish"),
    (5_000, 5, None, "Ant/Swimmer (5000, 5), 4×256 Mish"),
    (10_000, 8, None, "Hopper (10000, 8), 4×256 Mish"),
    (500, 15, (2048,) * 3, "racing (500, 15), 3×2048 Mish"),
]


def addon(x: torch.Tensor, u: torch.Tensor, x1: torch.Tensor) -> torch.Tensor:
    return -10.0 * x1[:, 2].abs()


def sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def timed(fn: Callable[[], object], device: torch.device) -> float:
    sync(device)
    start = time.perf_counter()
    fn()
    sync(device)
    return (time.perf_counter() - start) * 1e3


def pytorch_mppi_available() -> bool:
    try:
        import pytorch_mppi  # noqa: F401
    except ImportError:
        return False
    return True


def make_pytorch_mppi(dynamics, samples: int, horizon: int, device: torch.device):
    from pytorch_mppi import MPPI

    def running_cost(state: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        return 10.0 * state[:, 2].abs()

    ref = MPPI(
        dynamics,
        running_cost,
        N_OBS,
        noise_sigma=0.01 * torch.eye(N_ACT, device=device),
        num_samples=samples,
        horizon=horizon,
        device=str(device),
        lambda_=5e-3,
        u_min=torch.full((N_ACT,), -1.0, device=device),
        u_max=torch.full((N_ACT,), 1.0, device=device),
    )
    return ref


def split_precision(label: str) -> tuple[str, bool]:
    """``"bf16+compile"`` -> ``("bf16", True)``; ``"fp32"`` -> ``("fp32", False)``."""
    prec, _, extra = label.partition("+")
    if extra not in ("", "compile"):
        raise ValueError(f"a precision is fp32 or bf16, optionally +compile; got {label!r}")
    return prec, extra == "compile"


def build_runs(setting, prior, shipped, space, x0, device, precisions, with_pm):
    """``{name: fn}`` of one setting, and the fp32-vs-before plan difference."""
    samples, horizon, hidden, _ = setting
    if hidden is None:
        model = shipped
    else:
        torch.manual_seed(0)
        model = MLPDynamics(shipped.observation_space, shipped.action_space, hidden=hidden).to(device)
    user = UserModel(model).to(device)
    # Algorithm 1's control cost, as pytorch_mppi's, whatever MPPIConfig's default.
    cfg = {"noise_std": 0.1, "temperature": 5e-3, "prior_weight": 1e-2, "control_cost": "quadratic"}
    base = MPPIConfig(horizon=horizon, samples=samples, device=str(device), **cfg)
    xb = torch.as_tensor(x0, device=device).expand(samples, N_OBS).contiguous()
    ub = torch.zeros(samples, N_ACT, device=device)
    x1 = xb[:1]
    runs: dict[str, Callable[[], object]] = {}
    for p in precisions:
        prec, compiled = split_precision(p)
        for objective in ("residual", "greedy"):
            cfg = dataclasses.replace(base, objective=objective, precision=prec, compile=compiled)
            planner = ResidualMPPI(prior, model, addon, space, cfg)
            runs[f"{objective} {p}"] = lambda planner=planner: planner.plan(x0)

        def bare(prec=prec, compiled=compiled) -> None:
            with precision(prec, compile=compiled), torch.inference_mode():
                x = x1
                for t in range(horizon):
                    u = prior.mode(x)
                    if t < horizon - 1:
                        x = model(x, u)
                prior.log_prob_shared(x1, ub[None])
                for t in range(horizon):
                    model(xb, ub)
                    if t > 0:
                        prior.log_prob(xb, ub)

        runs[f"bare {p}"] = bare
        runs[f"gemm {p}"] = gemm_run(model, prior, samples, horizon, prec, device)
        if with_pm:
            ref = make_pytorch_mppi(with_precision(model, prec, compile=compiled), samples, horizon, device)
            state0 = torch.as_tensor(x0, device=device)
            runs[f"pytorch_mppi {p}"] = torch.inference_mode()(lambda ref=ref, s=state0: ref.command(s))
    old_prior = whole_batch_prior(prior)
    before = ResidualMPPI(old_prior, user, addon, space, base)
    runs["before"] = lambda: before.plan(x0)
    if with_pm:
        ref_user = make_pytorch_mppi(user, samples, horizon, device)
        state0 = torch.as_tensor(x0, device=device)
        runs["pytorch_mppi user"] = torch.inference_mode()(lambda: ref_user.command(state0))
    now = ResidualMPPI(prior, model, addon, space, base)
    diff = float(np.abs(now.plan_sequence(x0) - ResidualMPPI(old_prior, user, addon, space, base).plan_sequence(x0)).max())
    return runs, diff


def linear_shapes(module: torch.nn.Module) -> list[tuple[int, int]]:
    """``(in, out)`` of every ``nn.Linear`` in ``module``, in order."""
    return [(layer.in_features, layer.out_features) for layer in module.modules() if isinstance(layer, torch.nn.Linear)]


def gemm_run(model, prior, samples: int, horizon: int, prec: str, device: torch.device) -> Callable[[], object]:
    """The plan's batch-``K`` matmuls alone: the model's layers ``T`` times, the prior actor's ``T−1`` times."""
    dtype = torch.bfloat16 if prec == "bf16" else torch.float32
    actor = getattr(prior.policy, "actor", prior.policy)
    shapes = linear_shapes(model) * horizon + linear_shapes(actor) * (horizon - 1)
    operands = [
        (torch.randn(samples, i, device=device, dtype=dtype), torch.randn(i, o, device=device, dtype=dtype)) for i, o in shapes
    ]

    def run() -> None:
        with torch.inference_mode():
            for a, b in operands:
                torch.mm(a, b)

    return run


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--precision", default="fp32,bf16", help="comma-separated: fp32, bf16, fp32+compile, bf16+compile")
    parser.add_argument("--threads", default="1,2", help="comma-separated torch thread counts")
    parser.add_argument("--rounds", type=int, default=7)
    parser.add_argument("--only", type=int, nargs="*", help="indices of SETTINGS to run")
    parser.add_argument("--json", type=Path, default=None, help="also write every time measured here")
    args = parser.parse_args()
    device = torch.device(args.device)
    precisions = [p.strip() for p in args.precision.split(",") if p.strip()]
    threads = [int(t) for t in args.threads.split(",")]
    with_pm = pytorch_mppi_available()

    import gymnasium as gym

    prior, shipped, _ = shipped_halfcheetah(str(device))
    space = gym.spaces.Box(-1.0, 1.0, (N_ACT,), dtype=np.float32)
    x0 = torch.randn(N_OBS, generator=torch.Generator().manual_seed(0)).numpy()
    chosen = [SETTINGS[i] for i in args.only] if args.only else SETTINGS
    print(machine_line(str(device), f", {args.rounds} rounds, medians"))
    if not with_pm:
        print("pytorch_mppi is not installed (pip install pytorch_mppi==0.9.1): its columns are n/a")

    results: list[dict] = []
    diffs: dict[str, float] = {}
    for n_threads in threads:
        torch.set_num_threads(n_threads)
        for setting in chosen:
            runs, diff = build_runs(setting, prior, shipped, space, x0, device, precisions, with_pm)
            diffs[setting[3]] = diff
            for fn in runs.values():  # warm-up (bf16 weight copies, allocator)
                fn()
                fn()
            names = list(runs)
            times: dict[str, list[float]] = {name: [] for name in names}
            for r in range(args.rounds):
                order = names[r % len(names) :] + names[: r % len(names)]
                for name in order:
                    times[name].append(timed(runs[name], device))
            med = {k: statistics.median(v) for k, v in times.items()}
            results.append({"setting": setting[3], "threads": n_threads, "median_ms": med, "times_ms": times})
            print(f"  measured {setting[3]} at {n_threads} thread(s)", file=sys.stderr, flush=True)

    print("\nfp32 planner vs before (same seed): max |ΔÛ| over the plan")
    print("| setting | max abs difference |\n|---|---|")
    for label, diff in diffs.items():
        print(f"| {label} | {diff:.2e} |")

    def cell(value: float | None, digits: int = 1) -> str:
        return "n/a" if value is None else f"{value:.{digits}f}"

    print(
        "\n| setting | threads | precision | residual ms | greedy ms | bare ms | GEMMs ms | pytorch_mppi fp32 (user) ms | "
        "pytorch_mppi (same model) ms | before ms | residual / bare | residual / GEMMs | residual / pytorch_mppi fp32 | "
        "residual / pytorch_mppi (same model) | before / residual |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for row in results:
        med = row["median_ms"]
        user = med.get("pytorch_mppi user")
        for p in precisions:
            res, same = med[f"residual {p}"], med.get(f"pytorch_mppi {p}")
            print(
                f"| {row['setting']} | {row['threads']} | {p} | {res:.1f} | {med[f'greedy {p}']:.1f} | {med[f'bare {p}']:.1f} | "
                f"{med[f'gemm {p}']:.1f} | {cell(user)} | {cell(same)} | {med['before']:.1f} | {res / med[f'bare {p}']:.2f} | "
                f"{res / med[f'gemm {p}']:.2f} | "
                f"{cell(None if user is None else res / user, 2)} | {cell(None if same is None else res / same, 2)} | "
                f"{med['before'] / res:.2f} |"
            )
    if args.json is not None:
        args.json.write_text(json.dumps({"machine": machine_line(str(device)), "plan_diff": diffs, "results": results}, indent=1))


if __name__ == "__main__":
    main()
