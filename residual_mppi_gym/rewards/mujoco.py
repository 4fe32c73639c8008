"""Rewards of the paper's MuJoCo tasks (Appendix C) on Gymnasium's v5 observations.

Each reward is a batched callable ``r(obs, action, next_obs) -> (N,)`` on torch tensors. The
observation layouts are Gymnasium's v5 defaults (the x position, and for Swimmer and Ant the y
position, excluded; Ant without contact forces, as the paper's 27-dimensional Ant):

============  =======  ======================================================================
env           obs/act  indices used here
============  =======  ======================================================================
HalfCheetah   17/6     ``obs[2]`` back thigh ("hind leg") angle, ``obs[8]`` x velocity
Hopper        11/3     ``obs[0]`` torso z, ``obs[1]`` torso angle, ``obs[5]`` x velocity
Swimmer       8/2      ``obs[1]`` first rotor angle, ``obs[3]`` x velocity
Ant           27/8     ``obs[0]`` torso z, ``obs[13]`` x velocity, ``obs[14]`` y velocity
============  =======  ======================================================================

**How exact the basic rewards are.** The envs reward ``Δx/Δt`` of the position, which the
observation does not hold; the velocities it does hold give the trapezoid
``½(v_t + v_{t+1})``, the best estimate from observations (mean absolute error over reward std,
measured on prior rollouts, see ``../shared/FIELD_NOTES.md``: HalfCheetah 0.14, Hopper 0.002,
Swimmer 0.006, Ant 0.05). Control costs are exact (actions are clipped to the env's bounds
first, as MuJoCo does). The healthy bonus is exact from ``next_obs`` for Ant (z only) and for
Hopper up to its check of unclipped joint velocities against ±100 (the observation clips them
to ±10). Ant's contact cost (``5e-4·Σ clip(cfrc_ext)²``, at most 0.042 per step) is not in a
27-dimensional observation and is left out.
"""

from __future__ import annotations

import torch

from residual_mppi_gym.utils.registry import REWARD, registered

Tensor = torch.Tensor


def _clip_unit(action: Tensor) -> Tensor:
    return action.clamp(-1.0, 1.0)


def _trapezoid(obs: Tensor, next_obs: Tensor, index: int) -> Tensor:
    return 0.5 * (obs[:, index] + next_obs[:, index])


@registered(REWARD)
class JointAnglePenalty:
    """``r_R = −weight·|θ|`` of one joint angle of the state reached, ``(N, n) -> (N,)``.

    The paper's HalfCheetah (hind leg, ``weight=10``) and Swimmer (first rotor, ``weight=1``)
    add-ons: "the corresponding motor is broken".

    Example:
        >>> r = JointAnglePenalty(index=2, weight=10.0)
        >>> r(torch.zeros(1, 17), torch.zeros(1, 6), torch.full((1, 17), -0.1))
        tensor([-1.])
    """

    def __init__(self, index: int, weight: float) -> None:
        self.index, self.weight = int(index), float(weight)

    def __call__(self, obs: Tensor, action: Tensor, next_obs: Tensor) -> Tensor:  # noqa: D102
        return -self.weight * next_obs[:, self.index].abs()

    def __repr__(self) -> str:
        return f"JointAnglePenalty(index={self.index}, weight={self.weight})"


@registered(REWARD)
class HeightBonus:
    """``r_R = weight·(z − reference)`` of the state reached (the paper's Hopper: ``10·(z − 1)``).

    Example:
        >>> HeightBonus()(torch.zeros(1, 11), torch.zeros(1, 3), torch.full((1, 11), 1.25))
        tensor([2.5000])
    """

    def __init__(self, index: int = 0, weight: float = 10.0, reference: float = 1.0) -> None:
        self.index, self.weight, self.reference = int(index), float(weight), float(reference)

    def __call__(self, obs: Tensor, action: Tensor, next_obs: Tensor) -> Tensor:  # noqa: D102
        return self.weight * (next_obs[:, self.index] - self.reference)

    def __repr__(self) -> str:
        return f"HeightBonus(index={self.index}, weight={self.weight}, reference={self.reference})"


@registered(REWARD)
class VelocityReward:
    """``r_R = weight·Δy/Δt`` estimated as ``weight·½(v_t + v_{t+1})`` from a velocity entry.

    The paper's Ant add-on (move along y: ``index=14``). The env's own ``info["y_velocity"]``
    is the exact ``Δy/Δt``; evaluation uses that (see ``Task.step_addon``).

    Example:
        >>> VelocityReward(index=1)(torch.tensor([[0.0, 1.0]]), torch.zeros(1, 1), torch.tensor([[0.0, 3.0]]))
        tensor([2.])
    """

    def __init__(self, index: int, weight: float = 1.0) -> None:
        self.index, self.weight = int(index), float(weight)

    def __call__(self, obs: Tensor, action: Tensor, next_obs: Tensor) -> Tensor:  # noqa: D102
        return self.weight * _trapezoid(obs, next_obs, self.index)

    def __repr__(self) -> str:
        return f"VelocityReward(index={self.index}, weight={self.weight})"


@registered(REWARD)
class LocomotionReward:
    """A v5 locomotion env's own reward from observations: forward + healthy − control cost.

    ``r = forward_weight·½(v_t + v_{t+1}) + healthy_reward·healthy(next_obs) − ctrl_weight·‖clip(u)‖²``.

    Args:
        velocity_index: Observation index of the forward (x) velocity.
        ctrl_weight: The env's ``ctrl_cost_weight``.
        healthy_reward: The env's ``healthy_reward`` (0 for envs without one).
        z_index: Observation index of the torso height checked against ``z_range``.
        z_range: Open interval of healthy heights (Hopper: ``(0.7, inf)``; Ant, closed: ``[0.2, inf]``).
        angle_index: Observation index of the torso angle checked against ``angle_range`` (Hopper).
        angle_range: Open interval of healthy angles.
        state_slice: Observation entries that must lie in ``(-100, 100)`` (Hopper's state check).
        forward_weight: The env's ``forward_reward_weight``.
        closed: Check ``z_range`` and ``angle_range`` as closed intervals (Ant) instead of open ones (Hopper).

    Actions are clipped to ``[-1, 1]``, the action box of all four tasks, before the control cost.

    Example:
        >>> r = LocomotionReward(velocity_index=0, ctrl_weight=0.1)
        >>> r(torch.tensor([[1.0]]), torch.ones(1, 2), torch.tensor([[3.0]]))
        tensor([1.8000])
    """

    def __init__(
        self,
        velocity_index: int,
        ctrl_weight: float,
        healthy_reward: float = 0.0,
        z_index: int | None = None,
        z_range: tuple[float, float] = (float("-inf"), float("inf")),
        angle_index: int | None = None,
        angle_range: tuple[float, float] = (float("-inf"), float("inf")),
        state_slice: slice | None = None,
        forward_weight: float = 1.0,
        closed: bool = False,
    ) -> None:
        self.velocity_index, self.ctrl_weight = int(velocity_index), float(ctrl_weight)
        self.healthy_reward, self.forward_weight = float(healthy_reward), float(forward_weight)
        self.z_index, self.z_range = z_index, (float(z_range[0]), float(z_range[1]))
        self.angle_index, self.angle_range = angle_index, (float(angle_range[0]), float(angle_range[1]))
        self.state_slice, self.closed = state_slice, bool(closed)

    def _inside(self, x: Tensor, bounds: tuple[float, float]) -> Tensor:
        low, high = bounds
        return (x >= low) & (x <= high) if self.closed else (x > low) & (x < high)

    def healthy(self, next_obs: Tensor) -> Tensor:
        """``(N, n) -> (N,)`` bool: the env's health check on the state reached."""
        ok = torch.isfinite(next_obs).all(dim=-1)
        if self.z_index is not None:
            ok = ok & self._inside(next_obs[:, self.z_index], self.z_range)
        if self.angle_index is not None:
            ok = ok & self._inside(next_obs[:, self.angle_index], self.angle_range)
        if self.state_slice is not None:
            ok = ok & ((next_obs[:, self.state_slice] > -100.0) & (next_obs[:, self.state_slice] < 100.0)).all(dim=-1)
        return ok

    def __call__(self, obs: Tensor, action: Tensor, next_obs: Tensor) -> Tensor:  # noqa: D102
        reward = self.forward_weight * _trapezoid(obs, next_obs, self.velocity_index)
        reward = reward - self.ctrl_weight * (_clip_unit(action) ** 2).sum(-1)
        if self.healthy_reward:
            reward = reward + self.healthy_reward * self.healthy(next_obs).to(reward.dtype)
        return reward

    def __repr__(self) -> str:
        return (
            f"LocomotionReward(velocity_index={self.velocity_index}, ctrl_weight={self.ctrl_weight}, "
            f"healthy_reward={self.healthy_reward})"
        )


@registered(REWARD)
class LeavesHealthyRange:
    """The termination of a v5 locomotion env as a batched predicate: ``not reward.healthy(next_obs)``.

    What the planner's ``terminated=`` takes (``MPPIConfig.termination``): Hopper and Ant end an
    episode when they leave their healthy range (``terminate_when_unhealthy``, the default).

    Args:
        reward: The :class:`LocomotionReward` whose health check the env applies.

    Example:
        >>> done = LeavesHealthyRange(HOPPER_REWARD)
        >>> done(torch.zeros(2, 11), torch.zeros(2, 3), torch.tensor([[1.2] + [0.0] * 10, [0.5] + [0.0] * 10]))
        tensor([False,  True])
    """

    def __init__(self, reward: LocomotionReward) -> None:
        if not isinstance(reward, LocomotionReward):
            raise TypeError(f"reward must be a LocomotionReward, got {type(reward).__name__}")
        self.reward = reward

    def __call__(self, obs: Tensor, action: Tensor, next_obs: Tensor) -> Tensor:  # noqa: D102
        return ~self.reward.healthy(next_obs)

    def __repr__(self) -> str:
        return f"LeavesHealthyRange({self.reward!r})"


@registered(REWARD)
class LeavesHealthyRangeOrFlips:
    """Ant's termination for planning: the env's (``not reward.healthy(next_obs)``) or a flip onto its back.

    Gymnasium's Ant stays "healthy" on its back (its torso is still above 0.2 m) and stalls for the
    rest of the episode (docs/results.md, "Stalls"): a flip ends it in all but name. The torso's up
    axis is read from the observation's orientation quaternion ``(w, x, y, z)`` at ``quaternion``:
    ``up_z = 1 − 2(x² + y²)``, a flip is ``up_z < 0``.

    Args:
        reward: The :class:`LocomotionReward` whose health check the env applies.
        quaternion: Observation index of the quaternion's ``w`` (Ant-v5 without positions: 1).

    Example:
        >>> done = LeavesHealthyRangeOrFlips(ANT_REWARD)
        >>> upright, on_back = [0.6, 1.0, 0.0, 0.0, 0.0] + [0.0] * 22, [0.6, 0.0, 1.0, 0.0, 0.0] + [0.0] * 22
        >>> done(torch.zeros(2, 27), torch.zeros(2, 8), torch.tensor([upright, on_back]))
        tensor([False,  True])
    """

    def __init__(self, reward: LocomotionReward, quaternion: int = 1) -> None:
        if not isinstance(reward, LocomotionReward):
            raise TypeError(f"reward must be a LocomotionReward, got {type(reward).__name__}")
        self.reward, self.quaternion = reward, int(quaternion)

    def __call__(self, obs: Tensor, action: Tensor, next_obs: Tensor) -> Tensor:  # noqa: D102
        qx, qy = next_obs[:, self.quaternion + 1], next_obs[:, self.quaternion + 2]
        return ~self.reward.healthy(next_obs) | (1.0 - 2.0 * (qx * qx + qy * qy) < 0.0)

    def __repr__(self) -> str:
        return f"LeavesHealthyRangeOrFlips({self.reward!r}, quaternion={self.quaternion})"


INF = float("inf")

#: HalfCheetah-v5: ``Δx/Δt − 0.1‖u‖²``.
HALFCHEETAH_REWARD = LocomotionReward(velocity_index=8, ctrl_weight=0.1)
#: Hopper-v5: ``1[healthy] + Δx/Δt − 0.001‖u‖²``; healthy: z > 0.7, |angle| < 0.2, state in (−100, 100).
HOPPER_REWARD = LocomotionReward(
    velocity_index=5,
    ctrl_weight=1e-3,
    healthy_reward=1.0,
    z_index=0,
    z_range=(0.7, INF),
    angle_index=1,
    angle_range=(-0.2, 0.2),
    state_slice=slice(1, None),
)
#: Swimmer-v5: ``Δx/Δt − 1e-4‖u‖²``.
SWIMMER_REWARD = LocomotionReward(velocity_index=3, ctrl_weight=1e-4)
#: Ant-v5 (27-dim obs, healthy z in [0.2, ∞) as the paper): ``1[healthy] + Δx/Δt − 0.5‖u‖²``, contact cost left out.
ANT_REWARD = LocomotionReward(velocity_index=13, ctrl_weight=0.5, healthy_reward=1.0, z_index=0, z_range=(0.2, INF), closed=True)

#: Hopper-v5's termination: z ≤ 0.7, |angle| ≥ 0.2 or a state entry outside (−100, 100).
HOPPER_TERMINATED = LeavesHealthyRange(HOPPER_REWARD)
#: Ant-v5's termination for planning: z < 0.2 (the paper's healthy range), or a flip onto its back.
ANT_TERMINATED = LeavesHealthyRangeOrFlips(ANT_REWARD)
