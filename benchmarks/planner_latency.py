"""Planner latency at the paper's (K, T): Residual-MPPI vs its bare network forwards vs pytorch_mppi.

For each setting the three are timed in interleaved rounds (so background load hits all of
them alike) and the medians and their ratios are printed as a Markdown table:

* **planner** — one ``ResidualMPPI.plan`` (nominal, sampling, rollout with ``r_R`` and
  ``ω′ log π``, weighting, update);
* **bare** — exactly the network forwards that plan makes: the nominal's ``T`` prior modes
  and ``T−1`` model steps at batch 1, then ``T`` model forwards at batch ``K`` and the
  prior's log-prob: once at batch 1 for the shared ``x_0`` (evaluated for ``K`` actions),
  then ``T−1`` times at batch ``K``;
* **pytorch_mppi** — its plain ``MPPI.command`` with the same model, ``K`` and ``T`` (no
  ``log π``), under ``torch.inference_mode`` (it never disables autograd itself);
* **pytorch_mppi + log π** — the same, doing Residual-MPPI's extra work: its running cost
  only sees the post-transition state, so the model call is wrapped to evaluate
  ``log π(u_t|x_t)`` on the pre-transition state and hand it to the running cost.

Usage::

    python benchmarks/planner_latency.py [--device cuda] [--rounds 7] [--threads 2]
"""

from __future__ import annotations

import argparse
import platform
import statistics
import time

import gymnasium as gym
import numpy as np
import torch
from torch import nn

from residual_mppi_gym import MPPIConfig, ResidualMPPI
from residual_mppi_gym.priors import SB3Prior

N_OBS, N_ACT = 17, 6  # HalfCheetah's sizes

SETTINGS = [
    # (K, T, hidden layers, label)
    (10_000, 2, (256,) * 4, "HalfCheetah (10000, 2), 4×256 Mish"),
    (5_000, 5, (256,) * 4, "Ant/Swimmer (5000, 5), 4×256 Mish"),
    (10_000, 8, (256,) * 4, "Hopper (10000, 8), 4×256 Mish"),
    (500, 15, (2048,) * 3, "racing (500, 15), 3×2048 Mish"),
]


def mlp(hidden: tuple[int, ...], device: torch.device) -> nn.Module:
    layers: list[nn.Module] = []
    width = N_OBS + N_ACT
    for h in hidden:
        layers += [nn.Linear(width, h), nn.Mish()]
        width = h
    layers.append(nn.Linear(width, N_OBS))
    return nn.Sequential(*layers).to(device).eval()


class DeltaModel:
    """``x + net([x, u])``: the paper's Δobs model."""

    def __init__(self, net: nn.Module) -> None:
        self.net = net

    def __call__(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        return x + self.net(torch.cat([x, u], dim=-1))


def addon(x: torch.Tensor, u: torch.Tensor, x1: torch.Tensor) -> torch.Tensor:
    return -10.0 * x1[:, 2].abs()


def sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def timed(fn, device: torch.device) -> float:
    sync(device)
    start = time.perf_counter()
    fn()
    sync(device)
    return (time.perf_counter() - start) * 1e3


def bench_setting(samples, horizon, hidden, label, prior, x0, space, device, rounds) -> str:
    """Time one setting; return its Markdown table row."""
    from pytorch_mppi import MPPI

    dev = "cuda" if device.type == "cuda" else "cpu"
    model = DeltaModel(mlp(hidden, device))
    cfg = MPPIConfig(horizon=horizon, samples=samples, noise_std=0.1, temperature=5e-3, prior_weight=1e-2, device=dev)
    planner = ResidualMPPI(prior, model, addon, space, cfg)
    xb = torch.as_tensor(x0, device=device).expand(samples, N_OBS).contiguous()
    ub = torch.zeros(samples, N_ACT, device=device)
    x1 = xb[:1]

    @torch.inference_mode()
    def bare() -> None:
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

    def running_cost(state: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        return 10.0 * state[:, 2].abs()

    stash: dict[str, torch.Tensor] = {}

    def model_with_log_prob(x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        stash["log_prob"] = prior.log_prob(x, u)
        return model(x, u)

    def running_cost_with_log_prob(state: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        return 10.0 * state[:, 2].abs() - 1e-2 * stash["log_prob"]

    def make_ref(dynamics, cost) -> MPPI:
        return MPPI(
            dynamics,
            cost,
            N_OBS,
            noise_sigma=0.01 * torch.eye(N_ACT, device=device),
            num_samples=samples,
            horizon=horizon,
            device=dev,
            lambda_=5e-3,
            u_min=torch.full((N_ACT,), -1.0, device=device),
            u_max=torch.full((N_ACT,), 1.0, device=device),
        )

    ref, ref_lp = make_ref(model, running_cost), make_ref(model_with_log_prob, running_cost_with_log_prob)
    state0 = torch.as_tensor(x0, device=device)
    runs = {
        "planner": lambda: planner.plan(x0),
        "bare": bare,
        "pytorch_mppi": torch.inference_mode()(lambda: ref.command(state0)),
        "pytorch_mppi + log π": torch.inference_mode()(lambda: ref_lp.command(state0)),
    }
    for fn in runs.values():  # warm-up
        fn()
    times: dict[str, list[float]] = {name: [] for name in runs}
    for _ in range(rounds):
        for name, fn in runs.items():
            times[name].append(timed(fn, device))
    med = {k: statistics.median(v) for k, v in times.items()}
    p = med["planner"]
    return (
        f"| {label} | {p:.1f} | {med['bare']:.1f} | {med['pytorch_mppi']:.1f} | {med['pytorch_mppi + log π']:.1f} | "
        f"{p / med['bare']:.2f} | {p / med['pytorch_mppi']:.2f} | {p / med['pytorch_mppi + log π']:.2f} |"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--rounds", type=int, default=7)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--only", type=int, nargs="*", help="indices of SETTINGS to run")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    device = torch.device(args.device)

    from stable_baselines3 import SAC

    space = gym.spaces.Box(-1.0, 1.0, (N_ACT,), dtype=np.float32)
    obs_space = gym.spaces.Box(-np.inf, np.inf, (N_OBS,), dtype=np.float32)

    class Dummy(gym.Env):
        observation_space, action_space = obs_space, space

    sac = SAC("MlpPolicy", Dummy(), device=device, seed=0)
    prior = SB3Prior(sac)
    x0 = torch.randn(N_OBS, generator=torch.Generator().manual_seed(0)).numpy()
    dev = "cuda" if device.type == "cuda" else "cpu"
    print(
        f"machine: {platform.machine()} {platform.processor()}, torch {torch.__version__}, device {dev}, threads {args.threads}"
    )
    print(
        "| setting | planner ms | bare forwards ms | pytorch_mppi ms | pytorch_mppi + log π ms | "
        "planner / bare | planner / pytorch_mppi | planner / (pytorch_mppi + log π) |"
    )
    print("|---|---|---|---|---|---|---|---|")
    chosen = [SETTINGS[i] for i in args.only] if args.only else SETTINGS
    for samples, horizon, hidden, label in chosen:
        print(bench_setting(samples, horizon, hidden, label, prior, x0, space, device, args.rounds), flush=True)


if __name__ == "__main__":
    main()
