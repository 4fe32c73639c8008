"""Run full episodes and account for basic, add-on and total rewards."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import Any

import gymnasium as gym
import numpy as np

from residual_mppi_gym.rewards.base import transition_reward
from residual_mppi_gym.types import RewardFn
from residual_mppi_gym.utils.finite import require_finite_action


@dataclass(frozen=True)
class EpisodeResult:
    """One episode's accounting.

    Attributes:
        seed: The reset seed.
        steps: Steps taken.
        basic: Sum of the env's own reward ``r``.
        addon: Sum of the add-on ``r_R`` on the executed transitions.
        total: ``ω·basic + addon``.
        metric: Mean of the task's add-on metric per step (``nan`` if none).
        planning_ms: Mean planning time per step (0 for a plain policy).
        terminated: Whether the env ended the episode by termination (a fall, a goal), not by
            truncation or a step limit (``None``: not recorded, in files written before it was).
        deadline_misses: Planned steps whose plan overran ``MPPIConfig.deadline_ms``
            (``PlanDiagnostics.deadline_met`` false; ``None``: no deadline, or not recorded).
        samples_used_median: Median over planned steps of the samples each plan scored (``None``:
            no deadline, every plan scored its ``K``, or not recorded).
        samples_used_min: The fewest samples a plan scored (0: a step fell back to the prior's plan).
        effort: ``Σ_t Σ_i u_t,i²`` of the executed actions, in action units (``None``: not recorded, in
            files written before it was): the control effort beside the add-on.
    """

    seed: int
    steps: int
    basic: float
    addon: float
    total: float
    metric: float
    planning_ms: float
    terminated: bool | None = None
    deadline_misses: int | None = None
    samples_used_median: float | None = None
    samples_used_min: int | None = None
    effort: float | None = None

    @property
    def deadline_miss_rate(self) -> float | None:
        """``deadline_misses / steps`` (``None`` without a deadline)."""
        return None if self.deadline_misses is None else self.deadline_misses / max(self.steps, 1)

    def as_dict(self) -> dict[str, Any]:  # noqa: D102
        return asdict(self)


def run_episode(
    env: gym.Env,
    act: Callable[[np.ndarray], np.ndarray] | None,
    addon_reward: RewardFn,
    *,
    seed: int,
    basic_weight: float = 1.0,
    metric: Callable[[Any, Any, Any, dict[str, Any]], float] | None = None,
    step_addon: Callable[[Any, Any, Any, dict[str, Any]], float] | None = None,
    on_step: Callable[[Any, Any, Any, dict[str, Any]], None] | None = None,
) -> EpisodeResult:
    """Run one episode of ``act`` in ``env`` (which may be a ``ResidualMPPIWrapper``).

    The add-on is evaluated on the action the env actually executed
    (``info["executed_action"]`` under a ``ResidualMPPIWrapper``): by ``step_addon`` from the
    simulator's own quantities when given, else by the batched ``addon_reward``.

    Args:
        env: The env (plain, or wrapped by the planner).
        act: ``obs -> action`` of the policy, or ``None`` when ``env`` plans its own action (a
            :class:`~residual_mppi_gym.ResidualMPPIWrapper`: ``step(None)``, checked there).
        addon_reward: The batched add-on ``r_R``.
        seed: The reset seed.
        basic_weight: ``ω`` of the total ``ω·basic + addon``.
        metric: Per-step add-on metric of ``(obs, action, next_obs, info)``, averaged.
        step_addon: Exact per-step add-on of ``(obs, action, next_obs, info)``.
        on_step: Called after every step with ``(obs, action, next_obs, info)``.
    """
    obs, _ = env.reset(seed=seed)
    basic = addon = 0.0
    metric_sum, steps, planning = 0.0, 0, 0.0
    effort = 0.0
    met: list[bool] = []  # per planned step under a deadline
    used: list[int] = []
    done = False
    while not done:
        action = None if act is None else require_finite_action(act(obs), "the evaluated policy's action")
        next_obs, reward, terminated, truncated, info = env.step(action)
        executed = info.get("executed_action", action)
        effort += float(np.square(np.asarray(executed, dtype=np.float64)).sum())
        basic += float(info.get("basic_reward", reward))
        if step_addon is not None:
            addon += float(step_addon(obs, executed, next_obs, info))
        elif "addon_reward" in info:
            addon += float(info["addon_reward"])
        else:
            addon += transition_reward(addon_reward, obs, executed, next_obs)
        if metric is not None:
            metric_sum += metric(obs, executed, next_obs, info)
        if on_step is not None:
            on_step(obs, executed, next_obs, info)
        plan = info.get("plan")
        planning += plan.planning_ms if plan is not None else 0.0
        if plan is not None and getattr(plan, "deadline_met", None) is not None:
            met.append(bool(plan.deadline_met))
            used.append(int(plan.samples_used))
        steps += 1
        obs, done = next_obs, terminated or truncated
    return EpisodeResult(
        seed=seed,
        steps=steps,
        basic=basic,
        addon=addon,
        total=basic_weight * basic + addon,
        metric=metric_sum / steps if metric is not None else float("nan"),
        planning_ms=planning / steps,
        terminated=bool(terminated),
        deadline_misses=met.count(False) if met else None,
        samples_used_median=float(np.median(used)) if used else None,
        samples_used_min=min(used) if used else None,
        effort=effort,
    )
