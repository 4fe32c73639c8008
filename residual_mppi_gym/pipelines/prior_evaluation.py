"""How well a trained prior does alone, as a prior's manifest records it.

:func:`evaluate_prior`: mean return and episode length over deterministic episodes; for the racing case also
:func:`lap_summary`, the lap times and off-course steps of those episodes.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import gymnasium as gym
import numpy as np

from residual_mppi_gym.utils.finite import require_finite_action


def _stats(values: Sequence[float]) -> dict[str, float | None]:
    return {"mean": float(np.mean(values)), "std": float(np.std(values))} if len(values) else {"mean": None, "std": None}


def lap_summary(laps: Sequence[tuple[int, float, int]]) -> dict[str, Any]:
    """Mean and std (ddof=0) of lap time and off-course steps, over all laps and the flying ones.

    Args:
        laps: ``(lap index in its episode, lap time [s], off-course steps)`` of each finished lap.
    """
    out: dict[str, Any] = {}
    for name, chosen in (("all", laps), ("flying", [lap for lap in laps if lap[0] > 0])):
        out[name] = {
            "laps": len(chosen),
            "lap_time": _stats([lap[1] for lap in chosen]),
            "off_course_steps": _stats([lap[2] for lap in chosen]),
        }
    return out


def evaluate_prior(
    model: Any,
    env_id: str,
    env_kwargs: dict[str, Any],
    episodes: int,
    seed: int,
    vec_normalize: Any | None = None,
    laps: list[tuple[int, float, int]] | None = None,
    successes: list[bool] | None = None,
    wrap_env: Callable[[gym.Env], gym.Env] | None = None,
) -> tuple[float, float]:
    """Mean and std of the deterministic policy's undiscounted return over ``episodes``.

    Args:
        model: An SB3 model.
        env_id: Gymnasium id.
        env_kwargs: Keyword arguments of ``gym.make``.
        episodes: Episodes, reset seeds ``seed + 10_000 + i``.
        seed: The training seed.
        vec_normalize: The ``VecNormalize`` the model was trained with; observations are
            normalized with it (frozen) before ``model.predict``.
        laps: If given, receives ``(lap index, lap time, off-course steps)`` of every lap the
            env reports in its infos (``lap_time``, ``lap_off_course_steps``).
        successes: If given, receives each episode's last ``info["success"]`` (or
            ``"is_success"``), for envs that report one (goal-conditioned envs).
        wrap_env: Wraps the env (the return is then of the wrapped env's reward).
    """
    env = gym.make(env_id, **env_kwargs)
    if wrap_env is not None:
        env = wrap_env(env)
    returns = []
    for i in range(episodes):
        obs, _ = env.reset(seed=seed + 10_000 + i)
        done, total, lap = False, 0.0, 0
        while not done:
            seen = vec_normalize.normalize_obs(obs) if vec_normalize is not None else obs
            action, _ = model.predict(seen, deterministic=True)
            obs, reward, terminated, truncated, info = env.step(require_finite_action(action, "the evaluated policy's action"))
            total += float(reward)
            done = terminated or truncated
            if laps is not None and "lap_time" in info:
                laps.append((lap, float(info["lap_time"]), int(info["lap_off_course_steps"])))
                lap += 1
        returns.append(total)
        flag = info.get("success", info.get("is_success"))
        if successes is not None and flag is not None:
            successes.append(bool(flag))
    env.close()
    return float(np.mean(returns)), float(np.std(returns))
