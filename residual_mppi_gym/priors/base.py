"""The prior-policy interface the planner consumes.

A prior supplies the nominal actions (its mode, Algorithm 1 lines 1–3) and the
log-likelihood ``log π(u|x)`` that carries its unknown reward into the planner's score.
Everything is batched torch: ``(N, n)`` observations, ``(N, m)`` actions in the env's units.
"""

from __future__ import annotations

import abc
from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

import numpy as np
import torch

from residual_mppi_gym.errors import MissingComponentError, SpaceMismatchError, UnsupportedSpaceError

if TYPE_CHECKING:  # the interface loads without gymnasium (the planner's core uses it)
    import gymnasium as gym

    from residual_mppi_gym.spaces.codec import ObservationCodec

Tensor = torch.Tensor
Observation = Tensor | Mapping[str, Tensor]
"""A batch of observations: flat ``(N, n)`` rows, or (Dict priors) ``{key: (N, *shape_k)}``."""


def require_box(space: object, what: str) -> gym.spaces.Box:
    """Return ``space`` if it is a ``Box``, else raise a clear ``UnsupportedSpaceError``.

    Args:
        space: The space to check.
        what: What the space belongs to, for the message (e.g. ``"env action space"``).
    """
    import gymnasium as gym

    if not isinstance(space, gym.spaces.Box):
        raise UnsupportedSpaceError(
            f"Residual-MPPI plans in continuous spaces: the {what} must be a gymnasium.spaces.Box, "
            f"got {type(space).__name__} ({space}). Discrete or MultiDiscrete actions cannot be perturbed by Gaussian noise."
        )
    return space


def check_same_box(
    expected: gym.spaces.Box, got: gym.spaces.Box, what: str, names: tuple[str, str] = ("expected", "got")
) -> None:
    """Raise ``SpaceMismatchError`` unless two Boxes have the same shape and bounds.

    Args:
        expected: The space ``got`` must equal.
        got: The space checked.
        what: What is compared, the message's head.
        names: How the message calls each side (``("the env's", "the prior's")``).
    """
    first, second = names
    if expected.shape != got.shape:
        raise SpaceMismatchError(f"{what}: {first} shape {expected.shape}, {second} {got.shape}")
    if not (np.allclose(expected.low, got.low) and np.allclose(expected.high, got.high)):
        raise SpaceMismatchError(
            f"{what}: bounds differ: {first} low={expected.low}, high={expected.high}; {second} low={got.low}, high={got.high}"
        )


class PriorPolicy(abc.ABC):
    """A stochastic policy ``π(u|x)`` usable as a Residual-MPPI prior.

    Attributes:
        action_space: Box of the actions the prior emits, in the env's units.
        observation_space: Box of the observations it reads, or ``None`` if unknown.
        observation_codec: For a prior of a Dict observation space, how its flat
            ``(N, n)`` rows split into keys (``observation_space`` is then the flat Box);
            ``None`` for a Box prior.
    """

    action_space: gym.spaces.Box
    observation_space: gym.spaces.Space[Any] | None = None
    observation_codec: ObservationCodec | None = None

    @abc.abstractmethod
    def mode(self, obs: Tensor) -> Tensor:
        """``argmax_u π(u|x)``.

        Args:
            obs: ``(N, n)`` observations.

        Returns:
            ``(N, m)`` actions in the env's units, inside the action bounds.
        """

    @abc.abstractmethod
    def log_prob(self, obs: Tensor, action: Tensor) -> Tensor:
        """``log π(u|x)``, finite for every action inside the bounds.

        Args:
            obs: ``(N, n)`` observations.
            action: ``(N, m)`` actions in the env's units.

        Returns:
            ``(N,)`` log-densities (up to an action-independent constant, which cancels in
            MPPI's weights).
        """

    def log_prob_shared(self, obs: Tensor, action: Tensor) -> Tensor:
        """``log π(u_k|x_b)`` for ``K`` actions per observation (the planner's first step).

        All ``K`` samples of a row share ``x_0``, so a prior can evaluate its network once per
        row instead of once per sample. The default repeats the observations and calls
        :meth:`log_prob`; adapters override it.

        Args:
            obs: ``(B, n)`` observations.
            action: ``(B, K, m)`` actions, ``K`` per observation.

        Returns:
            ``(B, K)`` log-densities.
        """
        batch, samples, m = action.shape
        rows = obs.repeat_interleave(samples, dim=0)
        return self.log_prob(rows, action.reshape(batch * samples, m)).view(batch, samples)

    @property
    def has_value(self) -> bool:
        """Whether :meth:`value` is available (needed by the ``"valued"`` objective)."""
        return False

    def value(self, obs: Tensor) -> Tensor:
        """The prior's state value ``V(x)`` on its own task: ``(N, n) -> (N,)``."""
        raise MissingComponentError(
            f"{type(self).__name__} has no value function; the 'valued' objective needs a prior with a critic "
            "(SB3 SAC/TQC/TD3/DDPG/PPO/A2C, or TorchPrior(value=...))"
        )

    def to(self, device: torch.device | str | None = None) -> PriorPolicy:
        """Move the prior's networks to ``device`` (no-op by default); returns ``self``."""
        return self
