"""A hazard add-on for goal-conditioned mazes: keep the ball out of discs on the floor.

``r_R = −c·Σ_j ReLU(r_j − ‖p − centre_j‖)``, the depth of the position reached ``p`` (the
ball's ``x, y``: ``next_obs["achieved_goal"]`` of gymnasium-robotics' PointMaze) inside each
hazard disc ``j``, summed over discs: zero outside every disc, ``−c·r`` at a disc's centre,
falling linearly towards its rim, so a sample that only grazes a disc pays little and the
planner gets a gradient of cost towards the nearest rim.

**The weight.** ``c = 1`` per metre of depth by default. The prior was trained on PointMaze's
sparse reward: 1 on the one step that reaches the goal (the episode then ends), 0 otherwise,
so its returns and critic values lie in ``[0, 1]``. One step at the centre of the task's 0.6 m
disc costs 0.6, the same order as the prior's whole success reward; a straight crossing through
the disc's centre at the ball's top speed of ~5 m/s (0.05 m per 10 ms step: 24 steps inside
at a mean depth of 0.3) costs ~7, and more at lower speed. So the full task ``ω·r + r_R`` ranks a detour that still
reaches the goal (basic 1, add-on ~0) above the straight route (basic 1, add-on ~−7), and the
straight route below giving up (basic 0): the hazard is a hard requirement, as the paper's
add-ons are, while the per-step values stay of order one beside ``ω′·log π`` in the planner's
objective (see :mod:`residual_mppi_gym.tasks.pointmaze` for ``ω′``).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import torch

from residual_mppi_gym.utils.registry import REWARD, registered

Tensor = torch.Tensor

#: The key of the position in a goal-conditioned observation (PointMaze: the ball's ``x, y``).
POSITION_KEY = "achieved_goal"


def _discs(centres: Any, radii: Any) -> tuple[np.ndarray, np.ndarray]:
    """Validated ``(D, 2)`` centres and ``(D,)`` radii from one disc or a sequence of them."""
    c = np.asarray(centres, dtype=np.float64)
    if c.ndim == 1:
        c = c[None]
    if c.ndim != 2 or c.shape[1] != 2 or c.shape[0] == 0:
        raise ValueError(f"expected centres of shape (2,) or (D, 2) with D >= 1, got shape {np.shape(centres)}")
    r = np.asarray(radii, dtype=np.float64)
    r = np.full(c.shape[0], float(r)) if r.ndim == 0 else r
    if r.shape != (c.shape[0],):
        raise ValueError(f"expected one radius or {c.shape[0]} radii (one per centre), got shape {np.shape(radii)}")
    if not (np.isfinite(c).all() and np.isfinite(r).all() and (r > 0).all()):
        raise ValueError(f"expected finite centres and finite positive radii, got centres {c.tolist()} and radii {r.tolist()}")
    return c, np.array(r)


@registered(REWARD)
class HazardPenalty:
    """``r_R = −c·Σ_j ReLU(r_j − ‖p − centre_j‖)`` of the position ``p`` reached, batched.

    Args:
        centre: One disc's centre ``(x, y)`` [m], or ``D`` centres ``(D, 2)``.
        radius: The radius [m] of every disc, or ``D`` radii.
        weight: ``c`` [1/m], non-negative.
        key: The observation key holding ``p`` (``(N, 2)``; only its first two entries are
            read when it is longer).

    Attributes:
        centres: ``(D, 2)`` disc centres.
        radii: ``(D,)`` radii.
        weight: ``c``.

    Example:
        >>> r = HazardPenalty((0.0, 0.0), 0.6, weight=1.0)
        >>> nxt = {"achieved_goal": torch.tensor([[0.0, 0.0], [0.3, 0.0], [1.0, 0.0]])}
        >>> r(nxt, torch.zeros(3, 2), nxt)
        tensor([-0.6000, -0.3000,  0.0000])
        >>> r.inside([0.0, 0.5]), r.inside([0.0, 0.7])
        (True, False)
    """

    def __init__(
        self,
        centre: Sequence[float] | Sequence[Sequence[float]] = (0.0, 0.0),
        radius: float | Sequence[float] = 0.6,
        weight: float = 1.0,
        key: str = POSITION_KEY,
    ) -> None:
        if isinstance(weight, bool) or not isinstance(weight, (int, float)) or not (math.isfinite(weight) and weight >= 0):
            raise ValueError(f"expected a finite weight c >= 0, got {weight!r}")
        if not isinstance(key, str) or not key:
            raise ValueError(f"expected the observation key of the position (a non-empty str), got {key!r}")
        self.centres, self.radii = _discs(centre, radius)
        self.weight, self.key = float(weight), key
        self._cache: dict[tuple[torch.dtype, torch.device], tuple[Tensor, Tensor]] = {}

    def _position(self, next_obs: Mapping[str, Tensor] | Tensor) -> Tensor:
        if isinstance(next_obs, Mapping):
            if self.key not in next_obs:
                raise KeyError(f"expected next_obs to hold {self.key!r} (the position), got keys {sorted(next_obs)}")
            p = next_obs[self.key]
        else:
            p = next_obs
        if not isinstance(p, torch.Tensor) or p.ndim != 2 or p.shape[1] < 2:
            got = tuple(p.shape) if isinstance(p, torch.Tensor) else type(p).__name__
            raise ValueError(f"expected next_obs[{self.key!r}] of shape (N, >= 2), got {got}")
        return p[:, :2]

    def _tensors(self, dtype: torch.dtype, device: torch.device) -> tuple[Tensor, Tensor]:
        found = self._cache.get((dtype, device))
        if found is None:
            found = (
                torch.as_tensor(self.centres, dtype=dtype, device=device),
                torch.as_tensor(self.radii, dtype=dtype, device=device),
            )
            self._cache[(dtype, device)] = found
        return found

    def _signed(self, next_obs: Mapping[str, Tensor] | Tensor) -> Tensor:
        """``(N, D)`` distances to the rims, ``‖p − centre_j‖ − r_j`` (negative inside disc ``j``)."""
        p = self._position(next_obs)
        centres, radii = self._tensors(p.dtype, p.device)
        depth: Tensor = torch.linalg.vector_norm(p[:, None, :] - centres, dim=-1) - radii
        return depth

    def depth(self, next_obs: Mapping[str, Tensor] | Tensor) -> Tensor:
        """``Σ_j ReLU(r_j − ‖p − centre_j‖)`` [m], ``(N,)``, from a dict of ``(N, ...)`` tensors or ``(N, >= 2)`` positions."""
        return torch.relu(-self._signed(next_obs)).sum(dim=-1)

    def __call__(self, obs: Any, action: Tensor, next_obs: Mapping[str, Tensor] | Tensor) -> Tensor:
        """``r_R`` of ``(N,)`` transitions; only ``next_obs``'s position is read."""
        return self.weight * torch.clamp(self._signed(next_obs), max=0.0).sum(dim=-1)  # = −c·Σ ReLU(r − d), no −0

    def depth_at(self, position: Any) -> float:
        """The depth [m] of one position ``(x, y)`` (numpy, list or a longer vector: its first two entries)."""
        p = np.asarray(position, dtype=np.float64).reshape(-1)
        if p.size < 2:
            raise ValueError(f"expected a position (x, y), got {np.shape(position)}")
        distance = np.linalg.norm(p[:2] - self.centres, axis=-1)
        return float(np.maximum(self.radii - distance, 0.0).sum())

    def inside(self, position: Any) -> bool:
        """Whether one position ``(x, y)`` lies strictly inside a hazard disc."""
        return self.depth_at(position) > 0.0

    def step(self, obs: Any, action: Any, next_obs: Any, info: Mapping[str, Any] | None = None) -> float:
        """``r_R`` of one real transition (numpy dicts as the env returns them), a float.

        The harness's ``Task.step_addon`` hook: ``(obs, action, next_obs, info) -> float``.
        """
        position = next_obs[self.key] if isinstance(next_obs, Mapping) else next_obs
        return 0.0 - self.weight * self.depth_at(position)  # 0.0, not −0.0, outside

    def __repr__(self) -> str:
        discs = ", ".join(f"({x:g}, {y:g}; r={r:g})" for (x, y), r in zip(self.centres, self.radii))
        return f"HazardPenalty([{discs}], weight={self.weight}, key={self.key!r})"


#: The env's success distance [m] (``MazeEnv.compute_reward`` / ``compute_terminated``).
GOAL_DISTANCE = 0.45


@registered(REWARD)
def sparse_reward(obs: Any, action: Tensor, next_obs: Mapping[str, Tensor] | Tensor) -> Tensor:
    """The env's sparse reward ``1[‖achieved_goal − desired_goal‖ ≤ 0.45]`` of ``next_obs``, ``(N,)``.

    **How exact.** The env's own formula on the observed goals (``MazeEnv.compute_reward``):
    exact on real transitions, up to float32 rounding of the distance within ~1e-7 m of 0.45.

    Args:
        obs: Unused (dict of ``(N, ...)`` tensors).
        action: Unused ``(N, 2)``.
        next_obs: Dict of ``(N, 2)`` tensors ``achieved_goal`` and ``desired_goal``.

    Example:
        >>> nxt = {"achieved_goal": torch.zeros(2, 2), "desired_goal": torch.tensor([[0.4, 0.0], [0.5, 0.0]])}
        >>> sparse_reward(nxt, torch.zeros(2, 2), nxt)
        tensor([1., 0.])
    """
    if not isinstance(next_obs, Mapping) or not {"achieved_goal", "desired_goal"} <= set(next_obs):
        got = sorted(next_obs) if isinstance(next_obs, Mapping) else type(next_obs).__name__
        raise ValueError(f"expected next_obs as a dict with 'achieved_goal' and 'desired_goal', got {got}")
    distance = torch.linalg.vector_norm(next_obs["achieved_goal"] - next_obs["desired_goal"], dim=-1)
    reward: Tensor = (distance <= GOAL_DISTANCE).to(next_obs["achieved_goal"].dtype)
    return reward
