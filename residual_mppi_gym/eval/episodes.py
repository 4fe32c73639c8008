"""Run full episodes and account for basic, add-on and total rewards, from a reset or from a restored MuJoCo state."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import Any

import gymnasium as gym
import numpy as np

from residual_mppi_gym.rewards.base import transition_reward
from residual_mppi_gym.types import RewardFn
from residual_mppi_gym.utils.finite import require_finite_action
from residual_mppi_gym.wrappers.common import TransitionWrapper, remember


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


def restore_observed_state(env: gym.Env, obs: np.ndarray) -> np.ndarray:
    """Put a MuJoCo env, after its reset, in the state an observation ``qpos[k:], qvel`` describes.

    The ``k`` leading positions the observation leaves out (x, or x and y) are set to 0, and every
    :class:`~residual_mppi_gym.wrappers.common.TransitionWrapper` on ``env`` (the planner, a recorder)
    starts its next step from the restored observation, so an episode goes on from a replayed state.
    A velocity the env clips in its observation (Hopper, Walker2d: ``±10``) comes back clipped.
    Wrappers between them must not change the observation.

    Args:
        env: A Gymnasium MuJoCo env (``set_state``), wrapped or not, reset.
        obs: ``(n,)`` an observation of it, ``n = nq − k + nv`` (``qpos[k:]`` then ``qvel``).

    Returns:
        ``(n,)`` the env's own observation of the restored state.

    Raises:
        TypeError: ``env`` is not a MuJoCo env.
        ValueError: ``obs`` has more entries than ``qpos`` and ``qvel`` together, or fewer than ``qvel``.
    """
    base: Any = env.unwrapped
    if not hasattr(base, "set_state") or not hasattr(base, "model"):
        raise TypeError(f"restore_observed_state needs a MuJoCo env (set_state), got {type(base).__name__}")
    state = np.asarray(obs, dtype=np.float64).ravel()
    nq, nv = int(base.model.nq), int(base.model.nv)
    n_pos = state.size - nv
    if not 0 <= n_pos <= nq:
        raise ValueError(f"expected an observation qpos[k:], qvel of {nv} to {nq + nv} entries, got {state.size}")
    base.set_state(np.concatenate([np.zeros(nq - n_pos), state[:n_pos]]), state[n_pos:])
    restored = np.asarray(base._get_obs())
    layer: Any = env
    while isinstance(layer, gym.Wrapper):
        if isinstance(layer, TransitionWrapper):
            layer.last_obs = remember(restored)
        layer = layer.env
    return restored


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
    start_state: np.ndarray | None = None,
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
        start_state: ``(n,)`` an observation of a MuJoCo env to go on from instead of the reset's
            (:func:`restore_observed_state` after the seeded reset; the episode's steps and its
            time limit count from there).
    """
    obs, _ = env.reset(seed=seed)
    if start_state is not None:
        obs = restore_observed_state(env, start_state)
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
