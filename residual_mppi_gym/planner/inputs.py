"""What the planner takes in, checked: its config, the action bounds, observation and action rows.

Each function says what it expected and what arrived; :class:`~residual_mppi_gym.planner.core.ResidualMPPICore`
calls them once per construction (the config, the bounds) or per plan (the rows), and
:func:`in_config_precision` runs a planning method in the precision its config asks for.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any, Concatenate, ParamSpec, Protocol, TypeVar

import numpy as np
import numpy.typing as npt
import torch

from residual_mppi_gym.errors import NonFiniteActionError, ShapeError, SpaceMismatchError
from residual_mppi_gym.nn.scope import precision as network_precision
from residual_mppi_gym.planner.config import MPPIConfig

Tensor = torch.Tensor
Batch = Tensor | npt.ArrayLike
"""Rows the planner converts to ``(B, n)`` or ``(B, m)`` tensors: a tensor, an array or nested lists."""

_P = ParamSpec("_P")
_R = TypeVar("_R")


class _Configured(Protocol):
    config: MPPIConfig
    precision: str


_C = TypeVar("_C", bound=_Configured)


def in_config_precision(method: Callable[Concatenate[_C, _P], _R]) -> Callable[Concatenate[_C, _P], _R]:
    """Run a planning method with the network forwards in ``self.precision`` (``MPPIConfig.precision``, resolved)."""

    @functools.wraps(method)
    def wrapped(self: _C, /, *args: _P.args, **kwargs: _P.kwargs) -> _R:
        with network_precision(self.precision, compile=self.config.compile):
            return method(self, *args, **kwargs)

    return wrapped


def checked_config(config: MPPIConfig | None) -> MPPIConfig:
    """``config``, or the default :class:`MPPIConfig` for ``None``; a ``TypeError`` for anything else."""
    config = config if config is not None else MPPIConfig()
    if not isinstance(config, MPPIConfig):
        raise TypeError(f"config must be an MPPIConfig, got {type(config).__name__}")
    return config


def _as_tensor(rows: Batch) -> Tensor:
    return torch.as_tensor(np.asarray(rows) if not isinstance(rows, torch.Tensor) else rows)


def action_bounds(low: Batch, high: Batch, factory: dict[str, Any]) -> tuple[Tensor, Tensor]:
    """Validated ``(m,)`` action bounds as tensors of the planner's device and dtype (``factory``)."""
    low_t = _as_tensor(low).to(**factory)
    high_t = _as_tensor(high).to(**factory)
    if low_t.dim() != 1 or high_t.shape != low_t.shape or low_t.shape[0] == 0:
        raise SpaceMismatchError(
            f"the action bounds must be 1-D (m,) of one shape, got low {tuple(low_t.shape)} and high {tuple(high_t.shape)}"
        )
    if bool(torch.isnan(low_t).any() | torch.isnan(high_t).any()) or not bool((low_t <= high_t).all()):
        raise ValueError(f"the action bounds must satisfy low <= high (no NaN), got low={low_t.tolist()}, high={high_t.tolist()}")
    return low_t, high_t


def observation_rows(obs: Batch, factory: dict[str, Any], observation_size: int | None, single: bool = False) -> Tensor:
    """``(B, n)`` (or, with ``single``, ``(n,)``) finite observations -> a ``(B, n)`` tensor of ``factory``'s device and dtype."""
    obs_t = _as_tensor(obs).to(**factory)
    if single:
        if obs_t.dim() != 1:
            raise ShapeError(f"plan() takes one observation of shape (n,), got {tuple(obs_t.shape)}; use plan_batch")
        obs_t = obs_t.unsqueeze(0)
    if obs_t.dim() != 2:
        raise ShapeError(f"observations must have shape (B, n), got {tuple(obs_t.shape)}")
    if observation_size is not None and obs_t.shape[1] != observation_size:
        raise SpaceMismatchError(f"observations have shape {tuple(obs_t.shape[1:])}, the observation space {(observation_size,)}")
    if not torch.isfinite(obs_t).all():
        raise ValueError("the observation given to the planner contains NaN or inf")
    return obs_t


def action_rows(action: Batch, batch: int, m: int, factory: dict[str, Any]) -> Tensor:
    """``batch`` finite actions (any shape of ``batch·m`` values) -> a ``(batch, m)`` tensor of ``factory``'s."""
    act = _as_tensor(action).to(**factory).reshape(batch, -1)
    if act.shape[1] != m:
        raise SpaceMismatchError(f"first_action has {act.shape[1]} dimensions, the action space {m}")
    if not bool(torch.isfinite(act).all()):
        raise NonFiniteActionError(
            f"first_action (the incoming action that becomes the nominal's first) is not finite: {act.cpu().numpy()}"
        )
    return act
