"""A prior from any torch function that returns a ``torch.distributions.Distribution``.

**Precision.** Under ``precision("bf16")`` (the planner with ``MPPIConfig(precision="bf16")``)
``fn``, ``mode`` and ``value`` run under ``torch.autocast(bfloat16)``: their matmuls multiply in
bfloat16. ``log_prob`` is then evaluated outside autocast on the (float32) actions, so it is
computed in float32 from the distribution's bfloat16-rounded parameters; every result is
returned in the observations' dtype.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, TypeVar

import gymnasium as gym
import torch

from residual_mppi_gym.errors import ShapeError
from residual_mppi_gym.nn import current_precision
from residual_mppi_gym.priors.base import PriorPolicy, require_box

Tensor = torch.Tensor
_T = TypeVar("_T")


class TorchPrior(PriorPolicy):
    """Wrap ``fn(obs) -> Distribution`` as a prior.

    Example:
        >>> import torch, gymnasium as gym
        >>> from residual_mppi_gym.priors import TorchPrior
        >>> space = gym.spaces.Box(-1.0, 1.0, (2,))
        >>> prior = TorchPrior(lambda x: torch.distributions.Normal(0.5 * x, 0.1), action_space=space)
        >>> prior.mode(torch.ones(3, 2)).shape
        torch.Size([3, 2])
        >>> prior.log_prob(torch.ones(3, 2), torch.full((3, 2), 0.5)).shape
        torch.Size([3])

    Args:
        fn: ``(N, n) -> Distribution`` over ``(N, m)`` actions in the env's units. A
            ``log_prob`` of shape ``(N, m)`` (independent dimensions) is summed over ``m``.
        action_space: The env's action Box.
        mode: ``(N, n) -> (N, m)`` mode of the distribution; defaults to its ``mean``
            (right for Gaussians; give it for skewed or squashed distributions).
        value: Optional ``(N, n) -> (N,)`` state value, for the ``"valued"`` objective.
        observation_space: Optional observation Box, checked against the env's.
    """

    def __init__(
        self,
        fn: Callable[[Tensor], torch.distributions.Distribution],
        action_space: gym.Space[Any],
        mode: Callable[[Tensor], Tensor] | None = None,
        value: Callable[[Tensor], Tensor] | None = None,
        observation_space: gym.Space[Any] | None = None,
    ) -> None:
        if not callable(fn):
            raise TypeError(f"fn must be callable obs -> torch.distributions.Distribution, got {type(fn).__name__}")
        self.action_space = require_box(action_space, "prior action space")
        self.observation_space = observation_space
        self._fn = fn
        self._mode = mode
        self._value = value
        self._low = torch.as_tensor(self.action_space.low)
        self._high = torch.as_tensor(self.action_space.high)

    @staticmethod
    def _run(fn: Callable[[Tensor], _T], obs: Tensor) -> _T:
        """``fn(obs)``, under ``torch.autocast(bfloat16)`` when the precision is ``"bf16"``."""
        if current_precision() != "bf16":
            return fn(obs)
        with torch.autocast(obs.device.type, dtype=torch.bfloat16):
            return fn(obs)

    def _dist(self, obs: Tensor) -> torch.distributions.Distribution:
        # Argument validation off, as under ``python -O``: a broken network's NaN parameters give NaN
        # actions that the planner reports as a PriorError (with the row), instead of torch's ValueError.
        previous = torch.distributions.Distribution._validate_args
        torch.distributions.Distribution.set_default_validate_args(False)
        try:
            dist = self._run(self._fn, obs)
        finally:
            torch.distributions.Distribution.set_default_validate_args(previous)
        if not isinstance(dist, torch.distributions.Distribution):
            raise TypeError(f"TorchPrior's fn must return a torch.distributions.Distribution, got {type(dist).__name__}")
        return dist

    def mode(self, obs: Tensor) -> Tensor:  # noqa: D102
        if self._mode is not None:
            action = self._run(self._mode, obs)
        else:
            try:
                action = self._dist(obs).mean
            except NotImplementedError as exc:
                raise NotImplementedError(
                    "this distribution has no closed-form mean; pass TorchPrior(..., mode=fn) with its mode"
                ) from exc
        action = action.to(obs.dtype)
        low, high = self._low.to(action), self._high.to(action)
        return torch.clamp(action, low, high)

    def log_prob(self, obs: Tensor, action: Tensor) -> Tensor:  # noqa: D102
        lp = self._dist(obs).log_prob(action)
        if lp.dim() == 2:
            lp = lp.sum(-1)
        if lp.shape != (obs.shape[0],):
            raise ShapeError(f"TorchPrior log_prob must have shape (N,) or (N, m) with N={obs.shape[0]}, got {tuple(lp.shape)}")
        return lp.to(obs.dtype)

    @property
    def has_value(self) -> bool:  # noqa: D102
        return self._value is not None

    def value(self, obs: Tensor) -> Tensor:  # noqa: D102
        if self._value is None:
            return super().value(obs)
        return self._run(self._value, obs).to(obs.dtype)
