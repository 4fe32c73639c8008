"""Are the rewards in their roles? The add-on is the new requirement, the basic reward the env's own.

Both are rewards of the same signature, so nothing in their kinds tells them apart: an add-on and a basic reward
given the other way round (or the env's own reward given as the add-on) plan and score without an error, and the
customization re-weights the task the prior already does. What does tell them apart is the env: its reward is the
basic reward (the one the prior was trained on). :class:`RewardRoles` collects, on real transitions, the env's
reward beside each reward's value and :meth:`RewardRoles.advice` says when the add-on follows the env's reward
(Pearson correlation at least :data:`ADDON_FOLLOWS`) more closely than the basic reward does, or when the basic
reward runs against the env's (:data:`BASIC_AGAINST`: a cost given where a reward is expected).

The presets' add-ons correlate with their env's reward at most +0.861 (Pendulum, the prior's first 200 steps of
seeds 0 and 1; every other preset between −0.42 and +0.34), their basic rewards at +0.987 or more
(``results/own_env/reward_roles.md``): the threshold leaves room on both sides.

Example:
    >>> import numpy as np
    >>> roles = RewardRoles(steps=3)
    >>> for r in (0.0, 1.0, 3.0):
    ...     roles.add(env_reward=r, addon=2 * r + 1, basic=-r)
    >>> print(roles.advice("ResidualMPPIWrapper")[:96])
    ResidualMPPIWrapper: addon_reward and basic_reward look swapped: over 3 real steps the add-on fo
"""

from __future__ import annotations

import math

import numpy as np

#: The add-on follows the env's reward when their correlation over the collected steps is at least this.
ADDON_FOLLOWS = 0.98
#: The basic reward runs against the env's when their correlation is at most minus this (a cost given as a reward).
BASIC_AGAINST = 0.9
#: Real steps collected before the roles are judged (once).
ROLE_STEPS = 50


def _correlation(x: np.ndarray, y: np.ndarray) -> float:
    """Pearson's correlation, ``nan`` where either does not vary (or is not finite)."""
    if not (np.all(np.isfinite(x)) and np.all(np.isfinite(y))):
        return math.nan
    sx, sy = float(np.std(x)), float(np.std(y))
    scale = max(1.0, float(np.max(np.abs(y))))
    if sx <= 1e-9 * max(1.0, float(np.max(np.abs(x)))) or sy <= 1e-9 * scale:
        return math.nan
    return float(np.mean((x - x.mean()) * (y - y.mean())) / (sx * sy))


class RewardRoles:
    """The env's reward and each reward's value on real transitions, and whether they look swapped.

    Args:
        steps: Transitions to collect before :meth:`advice` judges (:data:`ROLE_STEPS`).
    """

    def __init__(self, steps: int = ROLE_STEPS) -> None:
        self.steps = int(steps)
        self._env: list[float] = []
        self._addon: list[float] = []
        self._basic: list[float] = []

    @property
    def collected(self) -> int:
        """Transitions collected so far."""
        return len(self._env)

    @property
    def full(self) -> bool:
        """Whether ``steps`` transitions are collected."""
        return self.collected >= self.steps

    def add(self, *, env_reward: float, addon: float, basic: float | None = None) -> None:
        """One real transition's env reward, add-on and (if there is one) basic reward."""
        if self.full:
            return
        self._env.append(float(env_reward))
        self._addon.append(float(addon))
        if basic is not None:
            self._basic.append(float(basic))

    def correlations(self) -> tuple[float, float]:
        """``(corr(add-on, env reward), corr(basic, env reward))`` over the collected steps (``nan``: none, or flat)."""
        env = np.asarray(self._env, dtype=np.float64)
        addon = _correlation(np.asarray(self._addon, dtype=np.float64), env) if len(env) >= 3 else math.nan
        basic = math.nan
        if len(self._basic) == len(env) and len(env) >= 3:
            basic = _correlation(np.asarray(self._basic, dtype=np.float64), env)
        return addon, basic

    def advice(self, owner: str) -> str | None:
        """The warning's text when a reward looks out of its role, ``None`` when the roles look right.

        The basic reward runs against the env's (a correlation of ``-BASIC_AGAINST`` or less): a cost given as the
        reward. The add-on follows the env's reward (``ADDON_FOLLOWS``): swapped when a basic reward is given and
        follows the env's reward less closely than the add-on does; else the add-on is (a multiple of) the env's own
        reward, with or without a basic reward beside it.
        """
        addon, basic = self.correlations()
        if basic <= -BASIC_AGAINST and not addon >= ADDON_FOLLOWS:
            return (
                f"{owner}: over {self.collected} real steps basic_reward runs against the env's own reward (correlation "
                f"{basic:+.3f}): a cost where a reward is expected? basic_reward is the env's own reward, the one the "
                "prior was trained on, as the env returns it (README, step 2)"
            )
        if not (addon >= ADDON_FOLLOWS):  # also nan: the env's reward or the add-on did not vary
            return None
        seen = f"over {self.collected} real steps the add-on follows the env's own reward (correlation {addon:+.3f})"
        if math.isfinite(basic) and basic < addon:
            return (
                f"{owner}: addon_reward and basic_reward look swapped: {seen} and the basic reward does not "
                f"({basic:+.3f}). The add-on is the new requirement alone; basic_reward is the env's own reward, the "
                "one the prior was trained on (README, step 2)"
            )
        return (
            f"{owner}: {seen}: the add-on should be the new requirement alone, not the task the prior already does "
            "(planning would re-weight the prior's own reward); the env's reward is basic_reward's (README, step 2)"
        )
