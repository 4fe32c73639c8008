"""``ResidualMPPIPolicy``: the planner behind SB3's ``predict`` interface."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from residual_mppi_gym.planner.config import MPPIConfig
from residual_mppi_gym.planner.core import ResidualMPPI
from residual_mppi_gym.priors.base import PriorPolicy, as_prior, require_box
from residual_mppi_gym.types import RewardFn


class ResidualMPPIPolicy:
    """A customized policy with SB3's ``predict``, batched over VecEnv observations.

    It plugs into code written for SB3 models, ``evaluate_policy`` included. All ``B``
    observations of a VecEnv are planned in one batch of ``B·K`` rollouts.

    Example:
        >>> from stable_baselines3 import SAC
        >>> from stable_baselines3.common.env_util import make_vec_env
        >>> from residual_mppi_gym import MPPIConfig, ResidualMPPIPolicy
        >>> from residual_mppi_gym.dynamics import PendulumDynamics
        >>> from residual_mppi_gym.rewards.pendulum import torque_penalty
        >>> venv = make_vec_env("Pendulum-v1", n_envs=2, seed=0)
        >>> policy = ResidualMPPIPolicy(SAC("MlpPolicy", venv, seed=0), PendulumDynamics(), torque_penalty(),
        ...                             action_space=venv.action_space, config=MPPIConfig(samples=32))
        >>> actions, _ = policy.predict(venv.reset())
        >>> actions.shape
        (2, 1)

    Args:
        prior: A :class:`~residual_mppi_gym.priors.PriorPolicy` or an SB3 model.
        dynamics: ``f(obs, action) -> next_obs`` batched, or a stateful model.
        addon_reward: ``r_R(obs, action, next_obs) -> (N,)``.
        action_space: The env's action ``Box`` (defaults to the prior's).
        config: Planning hyperparameters.
        basic_reward: For guided/full/valued objectives.
        observation_space: The env's observation ``Box`` (defaults to the prior's).
    """

    def __init__(
        self,
        prior: PriorPolicy | Any,
        dynamics: Any,
        addon_reward: RewardFn,
        action_space: gym.Space | None = None,
        config: MPPIConfig | None = None,
        basic_reward: RewardFn | None = None,
        observation_space: gym.Space | None = None,
    ) -> None:
        prior_policy = None if prior is None else as_prior(prior)
        if action_space is None:
            if prior_policy is None:
                raise ValueError("pass action_space when there is no prior")
            action_space = prior_policy.action_space
        if observation_space is None and prior_policy is not None:
            observation_space = prior_policy.observation_space
        self.action_space = require_box(action_space, "action space")
        self.observation_space = observation_space
        self.planner = ResidualMPPI(
            prior=prior_policy,
            dynamics=dynamics,
            addon_reward=addon_reward,
            action_space=self.action_space,
            config=config,
            basic_reward=basic_reward,
            observation_space=observation_space,
        )

    def reset(self, seed: int | None = None) -> None:
        """Reseed the planner."""
        self.planner.reset(seed)

    def predict(
        self,
        observation: np.ndarray,
        state: tuple[np.ndarray, ...] | None = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, tuple[np.ndarray, ...] | None]:
        """Plan actions for one observation ``(n,)`` or a batch ``(B, n)``.

        Args:
            observation: ``(n,)`` or ``(B, n)``.
            state: Unused (the planner is memoryless between steps); returned as is.
            episode_start: Unused, for SB3 compatibility.
            deterministic: Unused: planning always samples (seeded by the config).

        Returns:
            ``((m,) or (B, m)`` actions, ``state)``.
        """
        obs = np.asarray(observation)
        single = obs.ndim == 1
        batch = obs[None] if single else obs
        sequence = self.planner.plan_batch(batch)
        actions = sequence[:, 0].cpu().numpy().astype(self.action_space.dtype, copy=False)
        return (actions[0] if single else actions), state
