"""Does a learned model order what the planner compares as the real dynamics do? With and without a simulator.

MPPI weighs its samples by their returns through a softmax: a bias shared by every sample
cancels, an error that reorders them picks the wrong ones. So beside the open-loop error, what
matters is whether the model *ranks* action sequences by their add-on return
``R = Σ_t γ^t r_R(x_t, u_t, x_{t+1})`` as the real dynamics do. Two measures:

* :func:`window_ranking`, **no simulator needed**: on held-out windows of real transitions
  (``s_0``, the executed ``u_0 … u_{T−1}``, the real ``s_1 … s_T``) it compares the model's
  ``R`` (rolled open-loop from ``s_0`` through the same actions) with the real one. The windows
  start at *different* states, so part of any agreement comes from the start state alone; the
  **zero-change model** (``s_t = s_0`` throughout) is scored alongside as the reference for that
  part, and ``change_spearman`` ranks only what each model adds to it (``R − R_zero``). This is
  not MPPI's comparison (K sequences from one state), which needs a simulator to replay.
* :func:`simulator_ranking`, **with the true simulator** (MuJoCo envs,
  :class:`~residual_mppi_gym.dynamics.simulator.MuJoCoSimulatorDynamics`): at states of the
  prior's own episodes, ``K`` sequences ``clip(nominal + σ·ε)`` around the prior's next ``T``
  actions go through the simulator (from the env's physics state) and through each model;
  the correlation of the two ``R`` over the ``K`` samples and the top-k gain share
  (:func:`top_k_gain_share`) are averaged over the states. :mod:`residual_mppi_gym.pipelines.fidelity`
  runs it for the task presets.

Both score the add-on alone (``log π`` and the basic reward are left out): it is the part of
the objective the model must get right for the customization to move.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
import torch
from tqdm.auto import tqdm

from residual_mppi_gym.dynamics.dataset import TransitionDataset
from residual_mppi_gym.spaces.codec import flat_reward
from residual_mppi_gym.types import DictRewardFn, RewardFn
from residual_mppi_gym.utils.finite import require_finite_action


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


def _ranks(values: np.ndarray) -> np.ndarray:
    """Ranks ``0 … N−1`` of ``values``, ties sharing their mean rank (as Spearman's coefficient needs)."""
    order = np.argsort(values, kind="mergesort")
    _, first, counts = np.unique(values[order], return_index=True, return_counts=True)
    ranks = np.empty(len(values))
    ranks[order] = np.repeat(first + (counts - 1) / 2.0, counts)
    return ranks


def spearman(a: np.ndarray, b: np.ndarray) -> float:
    """Spearman's rank correlation of two ``(N,)`` arrays (ties: mean ranks); ``nan`` if either is constant.

    Example:
        >>> spearman(np.array([1.0, 2.0, 3.0]), np.array([10.0, 40.0, 90.0])), spearman(np.ones(3), np.arange(3.0))
        (1.0, nan)
    """
    ra, rb = _ranks(np.asarray(a, np.float64)), _ranks(np.asarray(b, np.float64))
    if len(ra) < 2 or ra.std() == 0 or rb.std() == 0:
        return float("nan")
    return float(np.corrcoef(ra, rb)[0, 1])


@dataclass(frozen=True)
class WindowRanking:
    """How a model ranks held-out windows of real transitions by their add-on return (:func:`window_ranking`).

    Attributes:
        horizon: ``T``, steps per window.
        discount: ``γ`` of the return.
        windows: Windows scored.
        spearman: Rank correlation of the model's and the real return over the windows.
        zero_model_spearman: The same for the zero-change model (``s_t = s_0``): what the start
            states alone explain.
        change_spearman: Rank correlation of ``R_model − R_zero`` with ``R_real − R_zero``: how
            well the model ranks what the dynamics add to the start state (``nan`` when the add-on
            does not depend on the states reached, e.g. a torque penalty: then any model ranks
            the windows exactly as the real dynamics do).
        top_k_gain_share: :func:`top_k_gain_share` of the model's ``top_k`` best windows.
        top_k: ``k``.
        abs_bias: ``|mean R_model − mean R_real|``.
    """

    horizon: int
    discount: float
    windows: int
    spearman: float
    zero_model_spearman: float
    change_spearman: float
    top_k_gain_share: float
    top_k: int
    abs_bias: float

    def to_dict(self) -> dict[str, Any]:
        """The fields as a JSON-able dict."""
        return asdict(self)


@torch.no_grad()
def window_ranking(
    model: Callable[[torch.Tensor, torch.Tensor], torch.Tensor],
    heldout: TransitionDataset,
    addon: RewardFn | DictRewardFn,
    horizon: int,
    *,
    discount: float = 0.9,
    top_k: int = 10,
    max_windows: int = 4096,
    seed: int = 0,
) -> WindowRanking:
    """Rank held-out windows by their add-on return with the model, the zero-change model and the real data.

    Args:
        model: ``(N, n), (N, m) -> (N, n)`` on the dataset's (flat) rows.
        heldout: Real transitions the model was not trained on.
        addon: ``r_R(obs, action, next_obs) -> (N,)`` on flat rows, or on Dict observations for a
            Dict dataset (:func:`~residual_mppi_gym.spaces.flat_reward`).
        horizon: ``T``.
        discount: ``γ``.
        top_k: ``k`` of the top-k gain share.
        max_windows: Windows at most (a seeded random subset of all).
        seed: Seed of that subset.

    Raises:
        ValueError: the data hold no window of ``horizon`` steps.
    """
    starts = heldout.window_starts(horizon)
    if len(starts) == 0:
        raise ValueError(f"the held-out data ({len(heldout)} transitions) hold no window of {horizon} steps")
    if len(starts) > max_windows:
        starts = np.sort(np.random.default_rng(seed).choice(starts, max_windows, replace=False))
    batch = heldout.windows(starts, horizon)
    reward = flat_reward(addon, heldout.observation_codec)
    real = torch.zeros(len(starts), dtype=torch.float64)
    predicted, zero = torch.zeros_like(real), torch.zeros_like(real)
    x_real, x_model, x_zero = batch.obs, batch.obs, batch.obs
    for t in range(horizon):
        action, real_next = batch.actions[:, t], batch.next_obs[:, t]
        model_next = model(x_model, action)
        real += discount**t * reward(x_real, action, real_next).to(torch.float64)
        predicted += discount**t * reward(x_model, action, model_next).to(torch.float64)
        zero += discount**t * reward(x_zero, action, x_zero).to(torch.float64)
        x_real, x_model = real_next, model_next
    r, p, z = real.numpy(), predicted.numpy(), zero.numpy()
    return WindowRanking(
        horizon=horizon,
        discount=discount,
        windows=len(starts),
        spearman=spearman(p, r),
        zero_model_spearman=spearman(z, r),
        change_spearman=spearman(p - z, r - z),
        top_k_gain_share=top_k_gain_share(p, r, top_k),
        top_k=top_k,
        abs_bias=float(abs(p.mean() - r.mean())),
    )


# -- with the true simulator ---------------------------------------------------------------------
State = tuple[Any, Any, np.ndarray, np.ndarray]


def prior_states(
    make_env: Callable[[], Any], prior: Any, horizon: int, *, episodes: int, seed: int, every: int, max_steps: int | None
) -> list[State]:
    """``(simulator, physics state (1, d), obs (n,), nominal (T, m))`` every ``every`` steps of the prior's episodes.

    The prior acts deterministically; episode ``i`` resets with seed ``seed + i``; the first state
    is kept at step ``every // 2``. The simulators stay open (close them when done).
    """
    from residual_mppi_gym.dynamics.simulator import MuJoCoSimulatorDynamics

    kept = []
    for reset_seed in range(seed, seed + episodes):
        env = make_env()
        obs, _ = env.reset(seed=reset_seed)
        sim = MuJoCoSimulatorDynamics(env)
        limit = max_steps or (env.spec.max_episode_steps if env.spec and env.spec.max_episode_steps else 1000)
        observations, actions, snapshots = [], [], {}
        for t in range(limit):
            if t % every == every // 2:
                snapshots[t] = sim.initial_state(torch.as_tensor(obs, dtype=torch.float64)[None], env)
            action = prior.predict(obs, deterministic=True)[0]
            observations.append(obs)
            actions.append(action)
            obs, _, terminated, truncated, _ = env.step(require_finite_action(action, "the ranking probe's action"))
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
    dtype: torch.dtype = first.dtype if first is not None else getattr(model, "dtype", torch.float32)
    return dtype


def score_samples(
    states: list[State],
    models: Mapping[str, Any],
    addon: RewardFn,
    *,
    samples: int,
    noise_std: float,
    discount: float,
    low: np.ndarray,
    high: np.ndarray,
    prior_policy: Any | None = None,
    prior_weight: float | None = None,
    top_k: int = 10,
    sample_seed: int = 0,
    progress: bool = False,
) -> tuple[list[tuple[float, float]], dict[str, list[tuple[float, float, float]]]]:
    """Per kept state: the two spreads, and per model ``(correlation, top-k gain share, |bias|)``.

    The spreads are the std over the ``K`` samples of the simulator's add-on return and of
    ``ω′·Σ_t γ^t log π(u_t|x_t)`` (``nan`` without ``prior_policy`` and ``prior_weight``).
    """
    rng = np.random.default_rng(sample_seed)
    spreads: list[tuple[float, float]] = []
    rows: dict[str, list[tuple[float, float, float]]] = {name: [] for name in models}
    with_prior = prior_policy is not None and prior_weight is not None
    for sim, start, obs, nominal in tqdm(states, desc="fidelity", disable=not progress, leave=False):
        horizon = nominal.shape[0]
        u = np.clip(nominal[None] + noise_std * rng.standard_normal((samples, *nominal.shape)), low, high)
        actions = torch.as_tensor(u, dtype=torch.float64)
        state = start.expand(samples, -1).clone()
        x = torch.as_tensor(obs, dtype=torch.float64)[None].expand(samples, -1)
        true = torch.zeros(samples, dtype=torch.float64)
        prior_term = torch.zeros(samples, dtype=torch.float64)
        for t in range(horizon):
            if prior_policy is not None and prior_weight is not None:
                with torch.no_grad():
                    prior_term += discount**t * prior_policy.log_prob(x, actions[:, t]).to(torch.float64)
            state = sim.step(state, actions[:, t])
            nxt = sim.observe(state)
            true += discount**t * addon(x, actions[:, t], nxt).to(torch.float64)
            x = nxt
        spread = float(prior_weight * prior_term.std()) if with_prior and prior_weight is not None else float("nan")
        spreads.append((float(true.std()), spread))
        true_np = true.numpy()
        for name, model in models.items():
            dtype = _dtype_of(model)
            x = torch.as_tensor(obs, dtype=dtype)[None].expand(samples, -1)
            ret = torch.zeros(samples, dtype=torch.float64)
            with torch.no_grad():
                for t in range(horizon):
                    a = actions[:, t].to(dtype)
                    nxt = model(x, a)
                    ret += discount**t * addon(x, a, nxt).to(torch.float64)
                    x = nxt
            r = ret.numpy()
            corr = float(np.corrcoef(r, true_np)[0, 1]) if r.std() > 0 and true_np.std() > 0 else float("nan")
            rows[name].append((corr, top_k_gain_share(r, true_np, top_k), abs(r.mean() - true_np.mean())))
    return spreads, rows


def summarize_samples(
    states: int, spreads: list[tuple[float, float]], rows: Mapping[str, list[tuple[float, float, float]]]
) -> dict[str, Any]:
    """Means over the kept states: ``{"states", "addon_spread", "prior_term_spread", "models": {name: {...}}}``."""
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
        "states": states,
        "addon_spread": float(spread[:, 0].mean()) if len(spread) else float("nan"),
        "prior_term_spread": float(spread[:, 1].mean()) if len(spread) else float("nan"),
        "models": per_model,
    }


def simulator_ranking(
    make_env: Callable[[], Any],
    prior: Any,
    addon: RewardFn,
    models: Mapping[str, Any],
    *,
    horizon: int,
    samples: int,
    noise_std: float,
    discount: float,
    prior_weight: float | None = None,
    episodes: int = 3,
    seed: int = 0,
    every: int = 50,
    max_steps: int | None = None,
    top_k: int = 10,
    sample_seed: int = 0,
    progress: bool = True,
) -> dict[str, Any]:
    """Correlation and top-k gain share of each model against the true MuJoCo simulator (module docstring).

    Args:
        make_env: Builds a fresh env of the task (a Gymnasium MuJoCo env).
        prior: An SB3 model (``predict``) acting deterministically in it; with ``prior_weight``
            also its ``log π`` spread is reported.
        addon: ``r_R`` on ``(N, n)`` observations.
        models: Name -> Box dynamics model ``(obs (N, n), action (N, m)) -> next_obs (N, n)``.
        horizon: ``T``.
        samples: ``K``.
        noise_std: ``σ`` of the samples around the prior's nominal actions.
        discount: ``γ``.
        prior_weight: ``ω′`` of the prior-term spread (``None``: not measured).
        episodes: Prior episodes (reset seeds ``seed .. seed + episodes − 1``).
        seed: First reset seed.
        every: Steps between kept states.
        max_steps: Steps per episode at most (``None``: the env's limit).
        top_k: ``k``.
        sample_seed: Seed of the action noise.
        progress: Show a tqdm bar over the kept states (on stderr; ``False``: none).

    Returns:
        :func:`summarize_samples`'s dict.

    Raises:
        TypeError: the env is not a MuJoCo env the simulator can replay.
    """
    prior_policy = None
    if prior_weight is not None:
        from residual_mppi_gym.priors.adapt import as_prior

        prior_policy = as_prior(prior)
    env = make_env()
    space = env.action_space
    env.close()
    states = prior_states(make_env, prior, horizon, episodes=episodes, seed=seed, every=every, max_steps=max_steps)
    try:
        spreads, rows = score_samples(
            states, models, addon, samples=samples, noise_std=noise_std, discount=discount, low=space.low, high=space.high,
            prior_policy=prior_policy, prior_weight=prior_weight, top_k=top_k, sample_seed=sample_seed, progress=progress,
        )  # fmt: skip
    finally:
        for sim in {id(s[0]): s[0] for s in states}.values():
            sim.close()
    return summarize_samples(len(states), spreads, rows)
