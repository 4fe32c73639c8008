"""A goal-conditioned customization task: PointMaze, and a hazard the prior never saw.

gymnasium-robotics' ``PointMaze_Open-v3`` with its own 3×5 open maze (:data:`MAZE_MAP`): the
ball starts in the left column (``'r'`` cells), the goal lies in the right column (``'g'``
cells), both drawn by the reset seed; reaching the goal (within 0.45 m) ends the episode
(``continuing_task=False``), and the reward is the env's sparse one (1 on that step, else 0),
what HER trains on. A prior trained here for it (``pointmaze_sac``: SB3 SAC with
``MultiInputPolicy`` and ``HerReplayBuffer``) heads straight for the goal; the new requirement
is a hazard disc on the floor across the straight routes in the middle of the maze.

=================  ===========================================================================
env                ``PointMaze_Open-v3``, :data:`MAZE_MAP` (walls round a 5×3 m floor,
                   x ∈ [−2.5, 2.5], y ∈ [−1.5, 1.5]), sparse reward, terminates on success,
                   300 steps of 10 ms at most; observations ``{observation: (x, y, vx, vy),
                   achieved_goal: (x, y), desired_goal: (x, y)}``, actions: forces in [−1, 1]²
basic ``r``        the env's sparse reward ``1[‖achieved − desired‖ ≤ 0.45]`` (``rewards.maze.sparse_reward``)
add-on ``r_R``     ``−1·ReLU(0.6 − ‖p − (0, 0)‖)`` of the ball's position ``p``
                   (:class:`~residual_mppi_gym.rewards.maze.HazardPenalty`; why ``c = 1``: there)
metric             fraction of steps inside the hazard; per episode: success (1/0), steps to
                   the goal (successful episodes), steps inside the hazard
planning           T=30, K=400, σ=0.6, λ=0.01, ω′=0.001, γ=0.95, no control cost (below)
models             learned: ``pointmaze_mlp`` (:class:`~residual_mppi_gym.dynamics.MLPDynamics`
                   predicting ``observation`` and ``achieved_goal``, ``desired_goal`` copied)
=================  ===========================================================================

**Geometry.** Cell ``(i, j)`` of the map is centred at ``x = j − 3``, ``y = 2 − i`` (1 m cells,
the map 7×5 cells with its walls): starts near ``(−2, y₀)``, goals near ``(2, y₁)`` with
``y₀, y₁ ∈ {−1, 0, 1}`` plus uniform noise of ±0.25 m on each coordinate. The hazard (centre
``(0, 0)``, radius 0.6 m) crosses the straight line between the cell centres of 7 of the 9
start/goal row pairs (it passes 0 m or 0.49 m from the hazard's centre; 1 m for 1→1 and −1→−1),
and leaves a 0.8 m wide free band above and below it (``0.6 < |y| ≤ 1.4`` for the
ball's centre, whose radius is 0.1 m), so every goal stays reachable around it.

**Planning row**, checked with a throwaway prior (SB3 SAC + HER, 30k steps: 20 of 20 goals
reached in 103 steps, 16.6 steps inside the hazard per episode) and a throwaway 2×256 model
(10k of its noisy transitions). ``T = 30`` steps (0.3 s, 1.5 m at the ball's top speed of
~5 m/s, which takes ~0.8 m to brake and more to swerve round the 1.2 m disc: at ``T = 15``
even Greedy-MPPI, which plans on the add-on alone, left the hazard steps as they were).
``K = 400`` samples of ``σ = 0.6``: MPPI's independent per-step noise has to add up to a
sustained sideways push. ``λ = 0.01``: the samples' hazard costs differ by tenths to a few
units. ``control_cost="none"``: the quadratic importance-sampling term enters the weights as
``ûᵀΣ⁻¹ε`` whatever ``λ``, with a spread of ~13 over 30 steps for the prior's near-saturated
forces (``|û| ≈ 1``), and drowns the hazard (on seed 1 at λ=0.05, Greedy-MPPI kept all 22 hazard
steps with it, 12 without it; 0 at λ=0.01). ``ω′ = 0.001``: that prior's ``log π`` falls by a
mean 7.5 (median 2.0) per step under ``σ = 0.6`` perturbations of both forces, so
``ω′·Δlog π`` sums to ~0.1 over a discounted horizon, below the ~1–3 of a horizon through
the hazard; on seed 1, ``ω′`` = 0.1, 0.01, 0.003, 0.001 left 22, 16, 10, 3 hazard steps
(the prior: 22). ``γ = 0.95``. On seeds 0–5 Residual-MPPI then cut the hazard steps per episode from 17.2 ± 7.9 (the prior) to
4.5 ± 5.5, reaching every goal in 112 ± 19 steps instead of 102 ± 10 (119 ms per step on
the busy 2-core CPU). On the shipped prior (seeds 100–119, 20 episodes, ``docs/goal_conditioned.md``):
ω′ = 0.001 cut the hazard steps 14.9 → 7.0 per episode with every goal reached, ω′ = 0.01 only to 13.8.

**Seeds.** ``reset(seed=s)`` draws the goal cell, its noise, the start cell and its noise from
the env's ``np_random`` seeded with ``s`` (:func:`start_and_goal` reads them back): a fixed list
of seeds is a fixed list of random start/goal pairs, the same for every method.

Example:
    >>> from residual_mppi_gym.tasks import get_task
    >>> task = get_task("pointmaze")
    >>> env = task.make_env()
    >>> obs, info = env.reset(seed=0)
    >>> sorted(obs), env.spec.max_episode_steps, task.config.horizon, task.config.samples
    (['achieved_goal', 'desired_goal', 'observation'], 300, 30, 400)
    >>> bool(obs["achieved_goal"][0] < -1.7 and obs["desired_goal"][0] > 1.7)
    True
    >>> env.close()
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np
import torch

from residual_mppi_gym.planner.config import MPPIConfig
from residual_mppi_gym.rewards.maze import HazardPenalty, sparse_reward
from residual_mppi_gym.tasks.base import Task, shipped_model
from residual_mppi_gym.utils.finite import require_finite_action

Tensor = torch.Tensor

#: The env id; ``gym.make`` imports ``gymnasium_robotics`` first, which registers its envs
#: (importing it again is a no-op, as ``gym.register_envs(gymnasium_robotics)`` is).
ENV_ID = "gymnasium_robotics:PointMaze_Open-v3"
#: The open 3×5 maze: ``1`` wall, ``0`` floor, ``'r'`` start cells (left column), ``'g'`` goal cells (right column).
MAZE_MAP: list[list[int | str]] = [
    [1, 1, 1, 1, 1, 1, 1],
    [1, "r", 0, 0, 0, "g", 1],
    [1, "r", 0, 0, 0, "g", 1],
    [1, "r", 0, 0, 0, "g", 1],
    [1, 1, 1, 1, 1, 1, 1],
]
ENV_KWARGS: dict[str, Any] = {"maze_map": MAZE_MAP, "continuing_task": False, "reward_type": "sparse"}
#: The hazard disc: centre (x, y) [m] and radius [m].
HAZARD_CENTRE, HAZARD_RADIUS = (0.0, 0.0), 0.6
#: ``c`` of the add-on (see :mod:`residual_mppi_gym.rewards.maze`).
HAZARD_WEIGHT = 1.0
#: Name of the learned model (``assets/dynamics/<name>/model.pt``).
LEARNED_MODEL = "pointmaze_mlp"

HAZARD = HazardPenalty(HAZARD_CENTRE, HAZARD_RADIUS, weight=HAZARD_WEIGHT)


def cell_centre(row: int, col: int, maze_map: Sequence[Sequence[Any]] = MAZE_MAP) -> tuple[float, float]:
    """The ``(x, y)`` [m] of cell ``(row, col)``'s centre (gymnasium-robotics' ``cell_rowcol_to_xy``, 1 m cells).

    Example:
        >>> cell_centre(1, 1), cell_centre(3, 5)
        ((-2.0, 1.0), (2.0, -1.0))
    """
    rows, cols = len(maze_map), len(maze_map[0])
    return (col + 0.5) - cols / 2, rows / 2 - (row + 0.5)


class HazardInfo(gym.Wrapper):
    """Adds ``info["hazard_depth"]`` [m] and ``info["in_hazard"]`` (bool) of the position reached to every step.

    What the task's episode metrics count (they see only the step infos). Observations,
    rewards and termination are the env's own.

    Args:
        env: A goal-conditioned env with ``achieved_goal`` in its observations.
        hazard: The hazard discs.
    """

    def __init__(self, env: gym.Env, hazard: HazardPenalty = HAZARD) -> None:
        if not isinstance(env.observation_space, gym.spaces.Dict) or hazard.key not in env.observation_space.spaces:
            raise TypeError(f"expected a Dict observation space with {hazard.key!r}, got {env.observation_space}")
        super().__init__(env)
        self.hazard = hazard

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:  # noqa: D102
        obs, reward, terminated, truncated, info = self.env.step(require_finite_action(action, "the incoming action"))
        depth = self.hazard.depth_at(obs[self.hazard.key])
        return obs, reward, terminated, truncated, {**info, "hazard_depth": depth, "in_hazard": depth > 0.0}


def start_and_goal(env: gym.Env) -> tuple[np.ndarray, np.ndarray]:
    """The start ``(x, y)`` and goal ``(x, y)`` the last ``reset`` drew (``MazeEnv.reset_pos``, ``goal``)."""
    base: Any = env.unwrapped  # a gymnasium-robotics MazeEnv, whose attributes carry no types
    return np.asarray(base.reset_pos, dtype=np.float64).copy(), np.asarray(base.goal, dtype=np.float64).copy()


def _in_hazard(obs: Any, action: Any, next_obs: Any, info: dict[str, Any]) -> float:
    return float(HAZARD.inside(next_obs["achieved_goal"]))


def _learned_model() -> Any:
    return shipped_model(
        LEARNED_MODEL,
        "the pointmaze task's learned model",
        "build it with `python -m residual_mppi_gym.pipelines.build_dynamics --task pointmaze ...` once the prior is shipped",
    )


@dataclasses.dataclass(frozen=True)
class PointMazeTask(Task):
    """A :class:`~residual_mppi_gym.tasks.Task` whose env reports the hazard in its step infos (:class:`HazardInfo`)."""

    def make_env(self, **kwargs: Any) -> gym.Env:
        """``HazardInfo(gym.make(env_id, **env_kwargs, **kwargs))``."""
        return HazardInfo(gym.make(self.env_id, **{**self.env_kwargs, **kwargs}))

    def simulator(self, env: gym.Env) -> Any:
        """PointMaze has no batched simulator model here.

        Raises:
            TypeError: always (plan with the learned model).
        """
        raise TypeError(
            f"the pointmaze task has no batched true-simulator model of {type(env.unwrapped).__name__}: "
            "plan with its learned model (--dynamics learned)"
        )


POINTMAZE = PointMazeTask(
    name="pointmaze",
    env_id=ENV_ID,
    addon_reward=HAZARD,
    basic_reward=sparse_reward,
    basic_weight=1.0,
    config=MPPIConfig(
        horizon=30, samples=400, noise_std=0.6, temperature=0.01, prior_weight=0.001, discount=0.95, control_cost="none"
    ),
    prior="pointmaze_sac",
    dynamics_factory=_learned_model,
    metric=("hazard/step", _in_hazard),
    env_kwargs={**ENV_KWARGS, "maze_map": [list(row) for row in MAZE_MAP]},
    description="reach a random goal across the open maze (basic: sparse) without entering the hazard disc at its centre",
    step_addon=HAZARD.step,
    basic_note="the env's own sparse-reward formula on the observed goals: exact up to float32 rounding at 0.45 m",
)
