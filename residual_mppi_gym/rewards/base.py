"""Batched rewards: combinators and evaluation on one real transition.

A reward is any callable ``r(obs, action, next_obs) -> (N,)`` on torch tensors (see
:class:`residual_mppi_gym.types.RewardFn`). The planner calls it on ``B·K`` rows at once;
the wrappers call it on the single transition the env actually made.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

import numpy as np
import torch

from residual_mppi_gym.errors import ShapeError
from residual_mppi_gym.types import RewardFn

Tensor = torch.Tensor


class WeightedSum:
    """``Σ_i w_i · r_i``: combine batched rewards.

    Example:
        >>> r = WeightedSum([(2.0, lambda x, u, x1: x1[:, 0]), (-1.0, lambda x, u, x1: (u**2).sum(-1))])
        >>> r(torch.zeros(2, 1), torch.ones(2, 1), torch.ones(2, 1))
        tensor([1., 1.])
    """

    def __init__(self, terms: list[tuple[float, RewardFn]]) -> None:
        if not terms:
            raise ValueError("WeightedSum needs at least one (weight, reward) term")
        self.terms = [(float(w), r) for w, r in terms]

    def __call__(self, obs: Tensor, action: Tensor, next_obs: Tensor) -> Tensor:  # noqa: D102
        total = None
        for weight, reward in self.terms:
            value = weight * reward(obs, action, next_obs)
            total = value if total is None else total + value
        return total  # type: ignore[return-value]


def transition_reward(
    reward: Callable[[Tensor, Tensor, Tensor], Tensor],
    obs: Any,
    action: Any,
    next_obs: Any,
    *,
    name: str = "addon_reward",
    dtype: torch.dtype = torch.float32,
    device: torch.device | str = "cpu",
) -> float:
    """Evaluate a batched reward on one real ``(obs, action, next_obs)`` transition.

    Args:
        reward: The batched reward.
        obs: ``(n,)`` observation before the step, or a ``Dict`` observation
            ``{key: (*shape_k,)}`` (the reward then gets ``{key: (1, *shape_k)}`` tensors).
        action: ``(m,)`` action executed.
        next_obs: ``(n,)`` observation after the step (a dict like ``obs``).
        name: The reward's name for error messages.
        dtype: Torch dtype to evaluate in.
        device: Torch device to evaluate on.

    Returns:
        The reward as a Python float.

    Example:
        >>> transition_reward(lambda x, u, x1: -x1["achieved_goal"].norm(dim=-1), {}, [0.0], {"achieved_goal": [3.0, 4.0]})
        -5.0
    """

    def row(x: Any) -> Any:
        if isinstance(x, Mapping):
            return {key: torch.as_tensor(np.asarray(v), dtype=dtype, device=device).unsqueeze(0) for key, v in x.items()}
        return torch.as_tensor(np.asarray(x), dtype=dtype, device=device).reshape(1, -1)

    with torch.inference_mode():
        out = reward(row(obs), row(action), row(next_obs))
    if not isinstance(out, torch.Tensor) or out.shape != (1,):
        got = tuple(out.shape) if isinstance(out, torch.Tensor) else type(out).__name__
        raise ShapeError(f"{name} must return a tensor of shape (N,) = (1,) for one transition, got {got}")
    return float(out.item())
