"""``ResidualMPPI``: the tensor planner built from Gymnasium ``Box`` spaces, with NumPy I/O.

A thin adapter over :class:`~residual_mppi_gym.planner.core.ResidualMPPICore`: it checks the
action ``Box`` (and the prior's) and turns its bounds into tensors, checks observations
against an optional observation ``Box``, plans from NumPy observations (:meth:`ResidualMPPI.plan`,
:meth:`ResidualMPPI.plan_sequence`) and asks a stateful model for its state from a live env
(:meth:`ResidualMPPI.initial_state`).
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import torch

from residual_mppi_gym.errors import SpaceMismatchError
from residual_mppi_gym.planner.config import MPPIConfig
from residual_mppi_gym.planner.core import ResidualMPPICore
from residual_mppi_gym.planner.inputs import Batch, checked_config, in_config_precision
from residual_mppi_gym.priors.base import PriorPolicy, check_same_box, require_box
from residual_mppi_gym.types import DynamicsFn, RewardFn, StatefulDynamics, TerminationFn

Tensor = torch.Tensor


class ResidualMPPI(ResidualMPPICore):
    """The Residual-MPPI planner, for an env's action ``Box``.

    Example:
        >>> import torch, gymnasium as gym
        >>> from residual_mppi_gym import MPPIConfig, ResidualMPPI
        >>> from residual_mppi_gym.priors import TorchPrior
        >>> space = gym.spaces.Box(-1.0, 1.0, (1,))
        >>> prior = TorchPrior(lambda x: torch.distributions.Normal(-0.5 * x, 0.3), action_space=space)
        >>> planner = ResidualMPPI(
        ...     prior=prior,
        ...     dynamics=lambda x, u: x + 0.1 * u,
        ...     addon_reward=lambda x, u, x1: -((x1 - 1.0) ** 2).sum(-1),
        ...     action_space=space,
        ...     config=MPPIConfig(horizon=4, samples=256, noise_std=0.3, temperature=0.1, prior_weight=0.1),
        ... )
        >>> planner.plan([0.0]).shape, planner.plan_sequence([0.0]).shape
        ((1,), (4, 1))

    Args:
        prior: The prior policy (``None`` only for ``objective="full"``); its action ``Box``
            must equal ``action_space``.
        dynamics: ``f(obs, act) -> next_obs`` on ``(N, n), (N, m)``, or a
            :class:`~residual_mppi_gym.types.StatefulDynamics`.
        addon_reward: ``r_R(obs, act, next_obs) -> (N,)``.
        action_space: The env's action ``Box`` ``(m,)``; samples are clipped to its bounds.
        config: Planning hyperparameters.
        basic_reward: ``r(obs, act, next_obs) -> (N,)``, needed by guided/full/valued.
        observation_space: Optional observation ``Box`` ``(n,)`` to check observations against.
        terminated: The env's termination as a batched predicate, for ``MPPIConfig.termination``.

    Raises:
        UnsupportedSpaceError: ``action_space`` is not a ``Box``.
        SpaceMismatchError: a space is not 1-D, or the prior's spaces differ from these.
    """

    def __init__(
        self,
        prior: PriorPolicy | None,
        dynamics: DynamicsFn | StatefulDynamics,
        addon_reward: RewardFn,
        action_space: gym.Space[Any],
        config: MPPIConfig | None = None,
        basic_reward: RewardFn | None = None,
        observation_space: gym.Space[Any] | None = None,
        terminated: TerminationFn | None = None,
    ) -> None:
        config = checked_config(config)
        self.action_space = require_box(action_space, "env action space")
        if len(self.action_space.shape) != 1:
            raise SpaceMismatchError(f"the action space must be 1-D (m,), got shape {self.action_space.shape}")
        if isinstance(prior, PriorPolicy):  # anything else is refused by the core
            prior_obs = prior.observation_space  # the observations first: a mismatch there is another env's prior
            if observation_space is not None and prior_obs is not None and prior_obs.shape != observation_space.shape:
                raise SpaceMismatchError(
                    f"the prior was made for observations of shape {prior_obs.shape}, but the env's observation space "
                    f"has shape {observation_space.shape}: is it the prior of another env?"
                )
            check_same_box(self.action_space, prior.action_space, "the prior's action space is not the env's",
                           names=("the env's:", "the prior's:"))  # fmt: skip
        observation_size = None
        if observation_space is not None:
            shape = observation_space.shape
            if shape is None or len(shape) != 1:
                raise SpaceMismatchError(
                    f"the observation space must be a 1-D Box (n,), got {observation_space}; flatten a Dict space "
                    "(residual_mppi_gym.spaces.ObservationCodec, as the wrappers do)"
                )
            observation_size = int(shape[0])
        self.observation_space = observation_space
        super().__init__(
            prior,
            dynamics,
            addon_reward,
            self.action_space.low,
            self.action_space.high,
            config=config,
            basic_reward=basic_reward,
            observation_size=observation_size,
            terminated=terminated,
        )

    @in_config_precision
    @torch.inference_mode()
    def initial_state(self, obs: Batch, env: gym.Env[Any, Any] | None = None) -> Tensor | None:
        """The model's state at observations ``(n,)`` or ``(B, n)``, read from the live ``env``.

        What a wrapper passes as ``plan(obs, state=...)``: a stateful model's
        ``initial_state(obs, env)`` (a simulator copies the env's physics state).

        Returns:
            ``(B, d)`` states (``B = 1`` for one observation), or ``None`` for a model whose
            state is the observation (the planner then starts from ``obs`` itself).
        """
        if self._state_is_observation:
            return None
        single = (obs.dim() if isinstance(obs, torch.Tensor) else np.ndim(obs)) == 1
        return self.dynamics.initial_state(self._as_batch(obs, single=single), env)

    def plan(
        self,
        obs: Batch,
        *,
        state: Batch | None = None,
        first_action: Batch | None = None,
    ) -> np.ndarray:
        """Plan from one observation ``(n,)``; return the action to execute, ``(m,)``.

        Keyword arguments are those of :meth:`plan_batch`, for one row.
        """
        sequence = self.plan_sequence(obs, state=state, first_action=first_action)
        first: np.ndarray = sequence[0]
        return first

    def plan_sequence(
        self,
        obs: Batch,
        *,
        state: Batch | None = None,
        first_action: Batch | None = None,
    ) -> np.ndarray:
        """Plan from one observation ``(n,)``; return the updated sequence ``Û``, ``(T, m)``."""
        obs_t = self._as_batch(obs, single=True)
        first = None if first_action is None else self._as_actions(first_action, 1)
        sequence = self.plan_batch(obs_t, state=state, first_action=first)
        result: np.ndarray = sequence[0].cpu().numpy()
        return result

    def plan_batch(
        self,
        obs: Batch,
        *,
        state: Batch | None = None,
        first_action: Batch | None = None,
    ) -> Tensor:
        """Plan from ``B`` observations at once (:meth:`ResidualMPPICore.plan_batch`).

        Args:
            obs: ``(B, n)`` observations.
            state: Optional ``(B, d)`` model states, overriding ``initial_state``.
            first_action: Optional ``(B, m)`` actions replacing the nominal's first action.

        Returns:
            ``(B, T, m)`` updated action sequences ``Û``. Diagnostics are in :attr:`last_info`.
        """
        return super().plan_batch(obs, state=state, first_action=first_action)
