"""Planning fidelity: does a learned model rank the planner's samples as the true simulator does?

    python -m residual_mppi_gym.eval.fidelity --task ant --models residual_mppi_gym/assets/dynamics/ant_mlp/model.pt

A model's open-loop error says how far its predictions are from the truth; MPPI only needs the
model to *order* its samples right, since a bias shared by all samples cancels in the softmax
weights. This check measures that order on the states a planner meets:

1. The prior acts deterministically for ``episodes`` episodes; every ``every`` steps its state
   is kept with the prior's next ``T`` actions (the nominal sequence).
2. At each kept state, ``K`` sequences ``clip(nominal + σ·ε)`` (the task's ``T``, ``K`` and
   ``σ`` unless overridden) are rolled ``T`` steps through the true simulator
   (:class:`~residual_mppi_gym.dynamics.oracle.MuJoCoSimulatorDynamics`, from the env's own
   physics state) and through each model, and scored with the task's add-on,
   ``R = Σ_t γ^t r_R(x_t, u_t, x_{t+1})``.
3. Per model: the Pearson correlation of the model's and the simulator's ``R`` over the ``K``
   samples, and the *top-k gain share*: the simulator's ``R`` of the model's ``k`` best
   samples above the mean, as a share of the simulator's own ``k`` best (1: the model picks
   what the simulator would; 0: no better than chance). Both averaged over the kept states.

The add-on alone is scored (``log π`` and the basic reward are left out): it is the part of the
objective that the model must get right for the customization to move.
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from tqdm.auto import tqdm

from residual_mppi_gym.tasks import Task, get_task


@dataclass(frozen=True)
class FidelityConfig:
    """What to measure the models on.

    Attributes:
        episodes: Prior episodes (reset seeds ``seed .. seed + episodes − 1``).
        seed: First reset seed.
        every: Steps between kept states (the first at ``every // 2``).
        samples: ``K`` (``None``: the task's).
        horizon: ``T`` (``None``: the task's).
        noise_std: ``σ`` (``None``: the task's first action dimension's).
        top_k: ``k`` of the top-k gain share.
        max_steps: Steps per episode at most (``None``: the env's limit).
        sample_seed: Seed of the action noise.
        prior_weight: ``ω′`` of the prior-term spread (``None``: the task's).
    """

    episodes: int = 3
    seed: int = 0
    every: int = 50
    samples: int | None = None
    horizon: int | None = None
    noise_std: float | None = None
    top_k: int = 10
    max_steps: int | None = None
    sample_seed: int = 0
    prior_weight: float | None = None

    def __post_init__(self) -> None:
        for name in ("episodes", "every", "top_k"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"FidelityConfig.{name} must be an integer >= 1, got {value!r}")


def top_k_gain_share(model_returns: np.ndarray, true_returns: np.ndarray, k: int) -> float:
    """Share of the achievable top-``k`` gain that the model's own top ``k`` samples reach.

    Args:
        model_returns: ``(K,)`` returns predicted by the model.
        true_returns: ``(K,)`` returns of the same samples under the true simulator.
        k: How many samples each side selects.

    Returns:
        ``(mean R_true[model's top k] − mean R_true) / (mean R_true[true top k] − mean R_true)``;
        ``nan`` when every true return is the same.

    Example:
        >>> true = np.arange(10.0)
        >>> top_k_gain_share(true, true, 3), top_k_gain_share(-true, true, 3)
        (1.0, -1.0)
    """
    k = min(k, len(true_returns))
    best = np.sort(true_returns)[-k:].mean() - true_returns.mean()
    if best <= 0:
        return float("nan")
    picked = true_returns[np.argsort(model_returns)[-k:]].mean() - true_returns.mean()
    return float(picked / best)


def _states(task: Task, prior: Any, config: FidelityConfig, horizon: int) -> list[tuple[Any, Any, np.ndarray, np.ndarray]]:
    """``(simulator, physics state (1, d), obs (n,), nominal (T, m))`` along the prior's episodes."""
    from residual_mppi_gym.dynamics.oracle import MuJoCoSimulatorDynamics

    kept = []
    for seed in range(config.seed, config.seed + config.episodes):
        env = task.make_env()
        obs, _ = env.reset(seed=seed)
        sim = MuJoCoSimulatorDynamics(env)
        limit = config.max_steps or (env.spec.max_episode_steps if env.spec and env.spec.max_episode_steps else 1000)
        observations, actions, snapshots = [], [], {}
        for t in range(limit):
            if t % config.every == config.every // 2:
                snapshots[t] = sim.initial_state(torch.as_tensor(obs, dtype=torch.float64)[None], env)
            action = prior.predict(obs, deterministic=True)[0]
            observations.append(obs)
            actions.append(action)
            obs, _, terminated, truncated, _ = env.step(action)
            if terminated or truncated:
                break
        kept += [
            (sim, state, observations[t], np.asarray(actions[t : t + horizon]))
            for t, state in snapshots.items()
            if t + horizon <= len(actions)
        ]
        env.close()
    return kept


def _dtype_of(model: Any) -> torch.dtype:
    """The dtype a model computes in: its first parameter's, its ``dtype`` attribute, else ``float32``."""
    params = getattr(model, "parameters", None)
    first = next(iter(params()), None) if callable(params) else None
    return first.dtype if first is not None else getattr(model, "dtype", torch.float32)


def _score(
    task: Task,
    models: dict[str, Any],
    states: list[tuple[Any, Any, np.ndarray, np.ndarray]],
    prior_policy: Any,
    prior_weight: float,
    samples: int,
    sigma: float,
    space: Any,
    config: FidelityConfig,
    progress: bool,
) -> tuple[list[tuple[float, float]], dict[str, list[tuple[float, float, float]]]]:
    """Per kept state: the two spreads, and per model ``(correlation, top-k gain share, |bias|)``."""
    gamma = task.config.discount
    rng = np.random.default_rng(config.sample_seed)
    spreads: list[tuple[float, float]] = []
    rows: dict[str, list[tuple[float, float, float]]] = {name: [] for name in models}
    for sim, start, obs, nominal in tqdm(states, desc="fidelity", disable=not progress, leave=False):
        horizon = nominal.shape[0]
        u = np.clip(nominal[None] + sigma * rng.standard_normal((samples, *nominal.shape)), space.low, space.high)
        actions = torch.as_tensor(u, dtype=torch.float64)
        state = start.expand(samples, -1).clone()
        x = torch.as_tensor(obs, dtype=torch.float64)[None].expand(samples, -1)
        true = torch.zeros(samples, dtype=torch.float64)
        prior_term = torch.zeros(samples, dtype=torch.float64)
        for t in range(horizon):
            with torch.no_grad():
                prior_term += gamma**t * prior_policy.log_prob(x, actions[:, t]).to(torch.float64)
            state = sim.step(state, actions[:, t])
            nxt = sim.observe(state)
            true += gamma**t * task.addon_reward(x, actions[:, t], nxt).to(torch.float64)
            x = nxt
        spreads.append((float(true.std()), float(prior_weight * prior_term.std())))
        true_np = true.numpy()
        for name, model in models.items():
            dtype = _dtype_of(model)
            x = torch.as_tensor(obs, dtype=dtype)[None].expand(samples, -1)
            ret = torch.zeros(samples, dtype=torch.float64)
            with torch.no_grad():
                for t in range(horizon):
                    a = actions[:, t].to(dtype)
                    nxt = model(x, a)
                    ret += gamma**t * task.addon_reward(x, a, nxt).to(torch.float64)
                    x = nxt
            r = ret.numpy()
            corr = float(np.corrcoef(r, true_np)[0, 1]) if r.std() > 0 and true_np.std() > 0 else float("nan")
            rows[name].append((corr, top_k_gain_share(r, true_np, config.top_k), abs(r.mean() - true_np.mean())))
    return spreads, rows


def measure_fidelity(
    task: Task, models: dict[str, Any], config: FidelityConfig | None = None, progress: bool = True
) -> dict[str, Any]:
    """Correlation and top-k gain share of each model against the true simulator (module docstring).

    Args:
        task: A MuJoCo task preset (its prior, add-on, env and planning row).
        models: Name to Box dynamics model ``(obs (N, n), action (N, m)) -> next_obs (N, n)``.
        config: Where and how to sample.
        progress: Show a tqdm bar over the kept states.

    Returns:
        ``{"states", "addon_spread", "prior_term_spread", "models": {name: {"correlation",
        "top_k_gain_share", "abs_bias"}}}``: means over the kept states (``abs_bias``:
        ``|mean R_model − mean R_true|``; the spreads: std over the samples, see step 4).
    """
    from residual_mppi_gym.priors.adapt import as_prior

    config = config or FidelityConfig()
    prior = task.load_prior()
    prior_policy = as_prior(prior)
    prior_weight = config.prior_weight if config.prior_weight is not None else task.config.prior_weight
    horizon = config.horizon or task.config.horizon
    samples = config.samples or task.config.samples
    sigma = config.noise_std if config.noise_std is not None else float(np.ravel(task.config.noise_std)[0])
    env = task.make_env()
    space = env.action_space
    env.close()
    states = _states(task, prior, config, horizon)
    try:
        spreads, rows = _score(task, models, states, prior_policy, prior_weight, samples, sigma, space, config, progress)
    finally:
        for sim in {id(s[0]): s[0] for s in states}.values():
            sim.close()
    per_model = {}
    for name, values in rows.items():
        arr = np.array(values, dtype=np.float64).reshape(-1, 3)
        per_model[name] = {
            "correlation": float(np.nanmean(arr[:, 0])) if len(arr) else float("nan"),
            "top_k_gain_share": float(np.nanmean(arr[:, 1])) if len(arr) else float("nan"),
            "abs_bias": float(arr[:, 2].mean()) if len(arr) else float("nan"),
        }
    spread = np.array(spreads, dtype=np.float64).reshape(-1, 2)
    return {
        "states": len(states),
        "addon_spread": float(spread[:, 0].mean()) if len(spread) else float("nan"),
        "prior_term_spread": float(spread[:, 1].mean()) if len(spread) else float("nan"),
        "models": per_model,
    }


def main(argv: Sequence[str] | None = None) -> None:
    """Command-line entry point: prints one JSON line per model."""
    from residual_mppi_gym.dynamics.mlp import MLPDynamics

    defaults = FidelityConfig()
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--task", required=True, help="a MuJoCo task preset (halfcheetah, hopper, swimmer, ant)")
    parser.add_argument("--models", nargs="+", required=True, help="MLPDynamics files (model.pt)")
    parser.add_argument("--episodes", type=int, default=defaults.episodes)
    parser.add_argument("--seed", type=int, default=defaults.seed)
    parser.add_argument("--every", type=int, default=defaults.every)
    parser.add_argument("--samples", type=int, default=None, help="K instead of the task's")
    parser.add_argument("--horizon", type=int, default=None, help="T instead of the task's")
    parser.add_argument("--noise-std", type=float, default=None, help="σ instead of the task's")
    parser.add_argument("--prior-weight", type=float, default=None, help="ω′ of the prior-term spread instead of the task's")
    parser.add_argument("--top-k", type=int, default=defaults.top_k)
    parser.add_argument("--max-steps", type=int, default=None)
    parser.add_argument("--no-progress", action="store_true")
    args = parser.parse_args(argv)
    config = FidelityConfig(
        episodes=args.episodes,
        seed=args.seed,
        every=args.every,
        samples=args.samples,
        horizon=args.horizon,
        noise_std=args.noise_std,
        top_k=args.top_k,
        max_steps=args.max_steps,
        prior_weight=args.prior_weight,
    )
    task = get_task(args.task)
    models = {path: MLPDynamics.load(path) for path in args.models}
    result = measure_fidelity(task, models, config, progress=not args.no_progress)
    print(json.dumps({k: round(v, 4) if isinstance(v, float) else v for k, v in result.items() if k != "models"}))
    for name, row in result["models"].items():
        print(json.dumps({"model": name, **{k: round(v, 4) for k, v in row.items()}}))


if __name__ == "__main__":
    main()
