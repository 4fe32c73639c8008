r"""Data where the plan goes: collect with the customized planner, and measure a model on the states it visits.

A model learned from the prior's own episodes is measured on the prior's own (held-out) states, so its report
cannot see what happens where the add-on leads the plan. This module closes that loop, as the paper's few-shot
variant does online:

* :func:`collect_planned`: transitions of the customized planner itself (a
  :class:`~residual_mppi_gym.ResidualMPPIPolicy` on the current model) with Gaussian exploration noise;
* :func:`plan_coverage`: the model on the planner's own held-out episodes: its open-loop error and add-on ranking
  there, and the share of the planner's state-action pairs that lie **outside the training data**;
* :class:`PlanRounds`: how :func:`~residual_mppi_gym.pipelines.learn_dynamics.learn_dynamics` runs its later rounds
  (collect with the planner on round ``r``'s model, retrain on everything, measure again).

**Outside the data** is measured without a model: for each state-action row ``z = (s, a)``, its distance to the
nearest training row, ``d(z) = min_j ‖(z − z_j)/σ‖ / √dim`` (``σ``: the training rows' std per dimension). The
threshold is the 99th percentile of the training rows' own distance to the nearest row of *another* training
episode (how far a new episode like those trained on lies from the rest; where the data are sparse, as along a
planner's path, so is the threshold's reach). About 1 % of the rows of an episode like the training ones lie beyond
it, and :attr:`PlanCoverage.outside_share` far above that (:data:`OUTSIDE_WARNING`, 5 %) says the planner goes where
the model was not trained.
"""

from __future__ import annotations

import dataclasses
import warnings
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from residual_mppi_gym.dynamics.dataset import TransitionDataset
from residual_mppi_gym.dynamics.ranking import WindowRanking, window_ranking
from residual_mppi_gym.dynamics.training import open_loop_error
from residual_mppi_gym.errors import ResidualMPPIWarning
from residual_mppi_gym.pipelines.collection import collect_transitions
from residual_mppi_gym.pipelines.dynamics_report import zero_model_error
from residual_mppi_gym.planner.config import MPPIConfig
from residual_mppi_gym.policy import ResidualMPPIPolicy
from residual_mppi_gym.spaces.codec import flat_reward

#: :attr:`PlanCoverage.outside_share` above which :func:`warn_outside` warns: five times the ~1 % of rows beyond
#: the threshold in an episode like the training ones.
OUTSIDE_WARNING = 0.05
#: The percentile of the prior's held-out distances that is the threshold.
THRESHOLD_PERCENTILE = 99.0
#: Training rows at most searched for the nearest one (a seeded subset beyond).
MAX_ROWS = 20_000
#: Query rows at most (a seeded subset beyond).
MAX_QUERIES = 5_000


@dataclass(frozen=True)
class PlanRounds:
    """How ``learn_dynamics(..., plan=PlanRounds(...))`` collects where the customized planner goes.

    Round 1 is the paper's offline recipe (the prior's episodes with its own exploration noise). Each round
    after it runs the customized planner on the previous round's model, adds what it collected to the training
    data and trains the model again on all of it. After every round, the model is measured on held-out episodes
    of the planner built on it (:class:`PlanCoverage`, in ``DynamicsReport.coverage``).

    Attributes:
        planner: The customization (``MPPIConfig``) the data are for: the one you will run.
        rounds: ``N >= 1``: 1 trains on the prior's data only (and measures the coverage); 2 adds one round of the
            planner's own data, and so on.
        steps: Transitions each later round collects with the planner (``None``: half of the first round's
            training transitions).
        held_out: The planner's held-out episodes measured after each round: a share of ``steps`` (float in
            (0, 1)) or a number of transitions (int).
        noise: Std of the Gaussian noise added to the planned action, as a share of each action dimension's half
            range (``0``: none).
        basic_reward: The planner's basic reward ``r(obs, action, next_obs) -> (N,)`` (as
            :class:`~residual_mppi_gym.ResidualMPPIPolicy` takes it), or ``None``.
        terminated: The env's termination as a batched predicate, for ``MPPIConfig.termination``, or ``None``.
    """

    planner: MPPIConfig = dataclasses.field(default_factory=MPPIConfig)
    rounds: int = 2
    steps: int | None = None
    held_out: float | int = 0.2
    noise: float = 0.1
    basic_reward: Any | None = None
    terminated: Any | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.planner, MPPIConfig):
            raise TypeError(f"PlanRounds.planner must be an MPPIConfig, got {type(self.planner).__name__}")
        if isinstance(self.rounds, bool) or not isinstance(self.rounds, int) or self.rounds < 1:
            raise ValueError(f"PlanRounds.rounds must be an integer >= 1, got {self.rounds!r}")
        if self.steps is not None and (isinstance(self.steps, bool) or not isinstance(self.steps, int) or self.steps < 1):
            raise ValueError(f"PlanRounds.steps must be an integer >= 1 or None, got {self.steps!r}")
        if isinstance(self.held_out, bool) or not isinstance(self.held_out, (int, float)):
            raise ValueError(f"PlanRounds.held_out must be a share (0 < x < 1) or a number of transitions, got {self.held_out!r}")
        if isinstance(self.held_out, float) and not 0.0 < self.held_out < 1.0:
            raise ValueError(f"PlanRounds.held_out as a share must lie in (0, 1), got {self.held_out}")
        if isinstance(self.held_out, int) and self.held_out < 1:
            raise ValueError(f"PlanRounds.held_out as a number of transitions must be >= 1, got {self.held_out}")
        if not (np.isfinite(self.noise) and self.noise >= 0):
            raise ValueError(f"PlanRounds.noise must be a finite share >= 0 of the action half range, got {self.noise!r}")

    def round_steps(self, first_train: int) -> int:
        """Transitions a later round collects (:attr:`steps`, or half of ``first_train``)."""
        return self.steps if self.steps is not None else max(1, first_train // 2)

    def heldout_steps(self, first_train: int) -> int:
        """Held-out transitions of the planner measured after each round."""
        if isinstance(self.held_out, float):
            return max(1, round(self.held_out * self.round_steps(first_train)))
        return int(self.held_out)

    def noise_std(self, action_space: gym.spaces.Box) -> np.ndarray:
        """``(m,)`` the noise's std in action units: :attr:`noise` × each dimension's half range."""
        half = (np.asarray(action_space.high, dtype=np.float64) - np.asarray(action_space.low, dtype=np.float64)) / 2
        return self.noise * np.where(np.isfinite(half), half, 1.0)


@dataclass(frozen=True)
class PlanCoverage:
    """A model measured on held-out episodes of the planner built on it.

    Attributes:
        round: The model's round (1: trained on the prior's data only).
        train_transitions: Transitions that model was trained on.
        transitions: The planner's held-out transitions.
        episodes: Their episodes.
        terminated_episodes: Of those, the episodes that ended by termination.
        open_loop_error: ``(H,)`` the model's mean open-loop error on the planner's windows
            (``‖(s_t − ŝ_t)/σ_s‖²/n``, as ``DynamicsReport.open_loop_error`` on the prior's).
        zero_model_error: ``(H,)`` the zero-change model's on the same windows.
        windows: Windows of ``H`` steps measured (0 when episodes ended sooner: no error then).
        outside_share: Share of the planner's state-action rows farther from the training data than
            :attr:`threshold` (about 0.01 for rows like the training episodes' own).
        threshold: The 99th percentile of the training rows' distance to the nearest row of *another* training
            episode: how far a new episode like those trained on lies from the rest.
        distance_median: The planner's rows' median distance (the prior's held-out median: :attr:`prior_distance_median`).
        prior_distance_median: The prior's held-out rows' median distance (episodes like the first round's data).
        addon_per_step: The add-on's mean per step on the planner's transitions.
        prior_addon_per_step: The same on the prior's held-out transitions.
        ranking: How the model ranks the planner's windows by their add-on return (``None`` without windows).
    """

    round: int
    train_transitions: int
    transitions: int
    episodes: int
    terminated_episodes: int
    open_loop_error: tuple[float, ...]
    zero_model_error: tuple[float, ...]
    windows: int
    outside_share: float
    threshold: float
    distance_median: float
    prior_distance_median: float
    addon_per_step: float
    prior_addon_per_step: float
    ranking: WindowRanking | None = None

    def to_dict(self) -> dict[str, Any]:
        """The fields as a JSON-able dict."""
        out = dataclasses.asdict(self)
        out["ranking"] = self.ranking.to_dict() if self.ranking is not None else None
        return out

    def summary(self) -> str:
        """One line for humans."""
        error = f"open-loop error at step {len(self.open_loop_error)} {self.open_loop_error[-1]:.4g} " if self.windows else ""
        rank = f", add-on ranking Spearman {self.ranking.spearman:.3f}" if self.ranking is not None else ""
        return (
            f"round {self.round} model on its planner's {self.transitions:,} held-out transitions ({self.episodes} episodes, "
            f"{self.terminated_episodes} terminated): {error}(zero-change "
            f"{self.zero_model_error[-1] if self.windows else float('nan'):.4g}){rank}; "
            f"outside the training data {100 * self.outside_share:.1f} % (an episode like the training ones: ~1 %); "
            f"add-on per step {self.addon_per_step:.4g} (prior {self.prior_addon_per_step:.4g})"
        )


def planner_policy(prior: Any, model: Any, addon: Any, env: gym.Env, plan: PlanRounds) -> Any:
    """The customized planner on ``model``: a :class:`~residual_mppi_gym.ResidualMPPIPolicy`."""
    return ResidualMPPIPolicy(
        prior,
        addon_reward=addon,
        dynamics=model,
        action_space=env.action_space,
        observation_space=env.observation_space,
        config=plan.planner,
        basic_reward=plan.basic_reward,
        terminated=plan.terminated,
    )


def collect_planned(
    env: gym.Env, policy: Any, steps: int, plan: PlanRounds, *, seed: int, progress: bool = True
) -> TransitionDataset:
    """``steps`` transitions of the planner ``policy`` with :attr:`PlanRounds.noise` (reseeded with ``seed``)."""
    policy.reset(seed)
    std = plan.noise_std(env.action_space)  # type: ignore[arg-type]  # a Box: learn_dynamics checked it
    return collect_transitions(env, policy, steps, noise=std, seed=seed, progress=progress)


def _rows(data: TransitionDataset) -> tuple[np.ndarray, np.ndarray]:
    """``(N, n + m)`` the flat state-action rows and ``(N,)`` their episodes."""
    arrays = data.arrays()
    rows = np.concatenate([arrays["obs"].reshape(len(data), -1), arrays["action"].reshape(len(data), -1)], axis=1)
    return rows, np.asarray(arrays["episode"])


def _subset(rows: tuple[np.ndarray, np.ndarray], size: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    if len(rows[0]) <= size:
        return rows
    keep = np.random.default_rng(seed).choice(len(rows[0]), size, replace=False)
    return rows[0][keep], rows[1][keep]


@torch.no_grad()
def nearest_distance(
    queries: np.ndarray,
    data: np.ndarray,
    scale: np.ndarray,
    *,
    query_groups: np.ndarray | None = None,
    data_groups: np.ndarray | None = None,
    chunk: int = 512,
) -> np.ndarray:
    """``(M,)`` each query row's distance to its nearest data row, ``min_j ‖(q − x_j)/σ‖ / √dim``.

    Args:
        queries: ``(M, d)`` rows.
        data: ``(N, d)`` rows.
        scale: ``(d,)`` ``σ`` per dimension (zeros are treated as ones).
        query_groups: ``(M,)`` with ``data_groups``: a query's nearest row is sought among the data rows of
            *other* groups only (episodes: the training data's own leave-one-episode-out distance).
        data_groups: ``(N,)`` the data rows' groups.
        chunk: Query rows per distance matrix.
    """
    sigma = np.where(scale > 0, scale, 1.0)
    x = torch.as_tensor(data / sigma, dtype=torch.float32)
    groups = None if data_groups is None else torch.as_tensor(data_groups)
    out = []
    for start in range(0, len(queries), chunk):
        q = torch.as_tensor(queries[start : start + chunk] / sigma, dtype=torch.float32)
        distances = torch.cdist(q, x)
        if groups is not None and query_groups is not None:
            same = torch.as_tensor(query_groups[start : start + chunk])[:, None] == groups[None, :]
            distances = distances.masked_fill(same, float("inf"))
        out.append(distances.min(dim=1).values)
    return (torch.cat(out) / np.sqrt(data.shape[1])).numpy() if out else np.zeros(0)


def _mean_addon(addon: Any, data: TransitionDataset) -> float:
    arrays = data.arrays()
    obs, act, nxt = (torch.as_tensor(arrays[k], dtype=torch.float32) for k in ("obs", "action", "next_obs"))
    with torch.no_grad():
        return float(torch.as_tensor(flat_reward(addon, data.observation_codec)(obs, act, nxt)).float().mean())


def plan_coverage(
    model: Any,
    train: TransitionDataset,
    prior_heldout: TransitionDataset,
    planned: TransitionDataset,
    addon: Any,
    *,
    round: int,
    horizon: int,
    discount: float = 0.9,
    top_k: int = 10,
    seed: int = 0,
) -> PlanCoverage:
    """Measure ``model`` (trained on ``train``) on the planner's held-out episodes ``planned``.

    Args:
        model: The model, ``(N, n), (N, m) -> (N, n)`` on flat rows with ``scaled_error`` (an ``MLPDynamics`` or an
            ``EnsembleDynamics``).
        train: What it was trained on.
        prior_heldout: The prior's held-out transitions (the in-distribution reference of the distance).
        planned: The planner's held-out transitions.
        addon: ``r_R(obs, action, next_obs) -> (N,)``.
        round: The model's round, for the record.
        horizon: ``H`` of the open-loop error and of the ranking.
        discount: ``γ`` of the ranking.
        top_k: ``k`` of the ranking's top-k gain share.
        seed: Seed of the row subsets.
    """
    data, episodes = _subset(_rows(train), MAX_ROWS, seed)
    scale = data.std(axis=0)
    own, own_episodes = _subset((data, episodes), MAX_QUERIES, seed + 1)
    own_distance = nearest_distance(own, data, scale, query_groups=own_episodes, data_groups=episodes)
    own_distance = own_distance[np.isfinite(own_distance)]  # a row of the only episode has no other
    prior_distance = nearest_distance(_subset(_rows(prior_heldout), MAX_QUERIES, seed + 2)[0], data, scale)
    distance = nearest_distance(_subset(_rows(planned), MAX_QUERIES, seed + 3)[0], data, scale)
    threshold = float(np.percentile(own_distance if len(own_distance) else prior_distance, THRESHOLD_PERCENTILE))
    starts = planned.window_starts(horizon)
    ranking = None
    if len(starts) > 0:
        error = tuple(float(e) for e in open_loop_error(model, planned, horizon, starts))
        zero = tuple(float(e) for e in zero_model_error(model, planned, horizon, starts))
        if len(starts) > 1:
            ranking = window_ranking(model, planned, addon, horizon, discount=discount, top_k=min(top_k, len(starts)), seed=seed)
    else:
        error = zero = (float("nan"),) * horizon
    arrays = planned.arrays()
    ends = arrays["terminated"].astype(bool)
    return PlanCoverage(
        round=round,
        train_transitions=len(train),
        transitions=len(planned),
        episodes=len(planned.episode_ids()),
        terminated_episodes=len(np.unique(arrays["episode"][ends])),
        open_loop_error=error,
        zero_model_error=zero,
        windows=len(starts),
        outside_share=float(np.mean(distance > threshold)),
        threshold=threshold,
        distance_median=float(np.median(distance)),
        prior_distance_median=float(np.median(prior_distance)),
        addon_per_step=_mean_addon(addon, planned),
        prior_addon_per_step=_mean_addon(addon, prior_heldout),
        ranking=ranking,
    )


def warn_outside(coverage: PlanCoverage, rounds: int) -> None:
    """A :class:`~residual_mppi_gym.errors.ResidualMPPIWarning` when the final model's planner leaves its data."""
    if coverage.outside_share <= OUTSIDE_WARNING:
        return
    warnings.warn(
        f"the customized planner's states fall outside the model's training data: {100 * coverage.outside_share:.0f} % "
        f"of its held-out state-action rows lie farther from the data than 99 % of the training episodes' own rows do "
        f"(median distance {coverage.distance_median:.3g} vs {coverage.prior_distance_median:.3g}) after {rounds} "
        "round(s); the model was not trained where the add-on leads. Collect there: "
        f"learn_dynamics(..., plan=PlanRounds(planner=config, rounds={rounds + 1}))",
        ResidualMPPIWarning,
        stacklevel=4,  # learn_dynamics' caller
    )
