"""The entropy weight α at which a shipped prior is the Boltzmann policy of its own Q (Residual-SAC's ω′ = ω·α).

A prior that is max-ent optimal for its reward with entropy weight α satisfies
``Q(x, u) − V(x) = α·log π(u|x)`` for every action. For each of ``--states`` states visited by the
prior (its stochastic policy, every 7th step), ``--actions`` actions are sampled from it and ``Q``
is estimated two ways; the within-state deviations of ``Q`` are regressed on those of ``log π``
through the origin, and the slope is the estimate (a 90% bootstrap interval over states beside it):

* **critic** (SAC priors only): the prior's own critic ``min_i Q_i(x, u)``. This checks the method:
  SAC's actor is fit to be the Boltzmann policy of this critic at its ``ent_coef``.
* **one step**: ``r(x, u) + γ·V(x′)`` from one simulator step out of the saved MuJoCo state,
  with the prior's value (PPO: its value head; SAC: ``min_i Q_i(x′, mode)``). This is the only
  estimate a PPO prior (no Q critic) allows.

The last column, ``α / r̄``, is the entropy weight per unit of the mean per-step reward ``r̄`` of the
prior's own stochastic policy on those steps. docs/rl_baselines.md, "ω′ for a PPO prior", reads this
table.

Usage::

    python benchmarks/entropy_weight_probe.py [--tasks halfcheetah,hopper,swimmer,ant] [--states 1000]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _shared import machine_line

from residual_mppi_gym.pipelines.train_rl_baseline import prior_entropy_coefficient
from residual_mppi_gym.priors.adapt import as_prior
from residual_mppi_gym.tasks import get_task


def _fit(rows: list[tuple[np.ndarray, np.ndarray]], rng: np.random.Generator) -> tuple[float, float, float, float]:
    """``(slope, R², 5th, 95th percentile)`` of within-state ``Q`` on within-state ``log π``."""

    def slope(idx: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
        dq = np.concatenate([rows[i][0] - rows[i][0].mean() for i in idx])
        dl = np.concatenate([rows[i][1] - rows[i][1].mean() for i in idx])
        return float(dq @ dl / (dl @ dl)), dq, dl

    alpha, dq, dl = slope(np.arange(len(rows)))
    res = dq - alpha * dl
    r2 = 1.0 - float(res @ res) / float(dq @ dq)
    boot = [slope(rng.integers(len(rows), size=len(rows)))[0] for _ in range(2000)]
    return alpha, r2, float(np.percentile(boot, 5)), float(np.percentile(boot, 95))


def probe(name: str, n_states: int, n_actions: int, seed: int) -> dict[str, object]:
    """One task's estimates (see the module docstring)."""
    task = get_task(name)
    model = task.load_prior()
    prior = as_prior(model)
    sb3 = getattr(model, "model", model)
    gamma = float(sb3.gamma)
    ent_coef = prior_entropy_coefficient(model)
    env = gym.make(task.env_id, **task.env_kwargs).unwrapped
    rng = np.random.default_rng(seed)
    torch.manual_seed(seed)  # SB3's sampled actions

    def tensor(a: np.ndarray) -> torch.Tensor:
        return torch.as_tensor(np.asarray(a), dtype=torch.float32)

    one_step: list[tuple[np.ndarray, np.ndarray]] = []
    critic: list[tuple[np.ndarray, np.ndarray]] = []
    rewards: list[float] = []
    obs, _ = env.reset(seed=seed)
    t = 0
    while len(one_step) < n_states:
        obs, r, terminated, _, _ = env.step(model.predict(obs, deterministic=False)[0])
        rewards.append(float(r))
        t += 1
        if terminated or t >= 1000:
            obs, _ = env.reset(seed=int(rng.integers(1_000_000)))
            t = 0
            continue
        if t % 7:
            continue
        qpos, qvel, x = env.data.qpos.copy(), env.data.qvel.copy(), obs.copy()
        actions = tensor(np.array([model.predict(x, deterministic=False)[0] for _ in range(n_actions)]))
        xs = tensor(x)[None].repeat(n_actions, 1)
        log_pi = prior.log_prob(xs, actions).numpy()
        reward, nxt, done = [], [], []
        for u in actions.numpy():
            env.set_state(qpos, qvel)
            o2, r2, t2, _, _ = env.step(u)
            reward.append(r2)
            nxt.append(o2)
            done.append(float(t2))
        value = prior.value(tensor(np.array(nxt))).numpy()
        one_step.append((np.array(reward) + gamma * value * (1.0 - np.array(done)), log_pi))
        if prior.kind == "squashed":
            with torch.no_grad():
                q = prior.policy.critic(prior._obs(xs), prior.to_sb3(actions))
            critic.append((torch.cat(q, dim=1).min(dim=1).values.numpy(), log_pi))
        env.set_state(qpos, qvel)
    env.close()
    return {
        "algo": type(sb3).__name__,
        "gamma": gamma,
        "ent_coef": ent_coef,
        "reward": float(np.mean(rewards)),
        "one_step": _fit(one_step, rng),
        "critic": _fit(critic, rng) if critic else None,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--tasks", default="halfcheetah,hopper,swimmer,ant")
    parser.add_argument("--states", type=int, default=1000)
    parser.add_argument("--actions", type=int, default=16)
    parser.add_argument("--seed", type=int, default=123)
    args = parser.parse_args()
    torch.set_num_threads(1)
    print(machine_line("cpu", f", {args.states} states × {args.actions} sampled actions per task"))
    print("| task | prior | γ | ent_coef | r̄ | critic α̂ (90%), R² | one-step α̂ (90%), R² | ent_coef / r̄ |")
    print("|---|---|---|---|---|---|---|---|")
    for name in args.tasks.split(","):
        start = time.perf_counter()
        out = probe(name, args.states, args.actions, args.seed)

        def cell(fit: tuple[float, float, float, float] | None) -> str:
            return "—" if fit is None else f"{fit[0]:.4f} [{fit[2]:.4f}, {fit[3]:.4f}], {fit[1]:.3f}"

        ent = out["ent_coef"]
        ratio = "—" if ent is None else f"{ent / out['reward']:.4f}"
        ent_s = "—" if ent is None else f"{ent:.4f}"
        print(
            f"| {name} | {out['algo']} | {out['gamma']} | {ent_s} | {out['reward']:.3f} | {cell(out['critic'])} "
            f"| {cell(out['one_step'])} | {ratio} |",
            flush=True,
        )
        print(f"  ({name}: {time.perf_counter() - start:.0f} s)", file=sys.stderr)


if __name__ == "__main__":
    main()
