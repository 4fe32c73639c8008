"""``AddonRewardWrapper``: score an env on the full task ``ω·r + r_R``."""

from __future__ import annotations

from typing import Any, SupportsFloat

import gymnasium as gym

from residual_mppi_gym.types import DictRewardFn, RewardFn
from residual_mppi_gym.utils.finite import require_finite_action
from residual_mppi_gym.wrappers.common import AddonTransitionWrapper


class AddonRewardWrapper(AddonTransitionWrapper, gym.utils.RecordConstructorArgs):
    """Return ``weight·r + r_R`` as the reward; report both parts in ``info``.

    Example:
        >>> import gymnasium as gym
        >>> from residual_mppi_gym import AddonRewardWrapper
        >>> env = AddonRewardWrapper(gym.make("Pendulum-v1"), lambda x, u, x1: -(u**2).sum(-1), weight=1.0)
        >>> _ = env.reset(seed=0)
        >>> _, total, _, _, info = env.step(env.action_space.high)
        >>> bool(abs(total - (info["basic_reward"] + info["addon_reward"])) < 1e-6), info["addon_reward"]
        (True, -4.0)

    Args:
        env: The env.
        addon_reward: ``r_R(obs, action, next_obs) -> (N,)``, batched torch; evaluated here on
            one transition at a time. In a Dict env it receives dicts ``{key: (N, *shape_k)}``
            of tensors, as in :class:`~residual_mppi_gym.wrappers.ResidualMPPIWrapper`.
        weight: ``ω``, the weight of the env's own reward.
    """

    def __init__(self, env: gym.Env[Any, Any], addon_reward: RewardFn | DictRewardFn, weight: float = 1.0) -> None:
        gym.utils.RecordConstructorArgs.__init__(self, addon_reward=addon_reward, weight=weight)
        gym.Wrapper.__init__(self, env)
        if not callable(addon_reward):
            raise TypeError(f"addon_reward must be callable (obs, action, next_obs) -> (N,), got {type(addon_reward).__name__}")
        self.set_addon_reward(addon_reward)
        self.weight = float(weight)

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:  # noqa: D102
        obs = self.step_start()
        if action is not None:  # None: the env below acts on its own (a planning wrapper)
            require_finite_action(action, "the action given to AddonRewardWrapper.step")
        next_obs, reward, terminated, truncated, info = self.env.step(action)
        addon = self.transition_addon(obs, action, next_obs)
        self.step_end(next_obs)
        info = dict(info)
        info.update(basic_reward=float(reward), addon_reward=addon)
        return next_obs, self.weight * float(reward) + addon, terminated, truncated, info
