"""The true simulator as a dynamics model: batched MuJoCo physics for Gymnasium's MuJoCo envs.

:class:`MuJoCoSimulatorDynamics` is a :class:`~residual_mppi_gym.types.StatefulDynamics` whose
state is MuJoCo's full physics state (``mjSTATE_FULLPHYSICS``: time, ``qpos``, ``qvel``, actuator
activations, ...). It copies the live env's state in :meth:`~MuJoCoSimulatorDynamics.initial_state`,
rolls all rows forward with :mod:`mujoco.rollout` (one thread pool, kept for the object's life),
and renders observations exactly as the env's ``_get_obs`` does. It is the "oracle" model: what
planning with a perfect model achieves, and a reference to measure a learned model against.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from residual_mppi_gym.errors import ShapeError

Tensor = torch.Tensor

#: The most cached buffer sets kept (one per batch size ``N`` seen: ``B`` and ``B·K`` when planning).
_MAX_BUFFERS = 4


def _import_mujoco() -> Any:
    try:
        import mujoco
        import mujoco.rollout
    except ImportError as exc:  # pragma: no cover - mujoco is an optional dependency
        raise ImportError("MuJoCoSimulatorDynamics needs MuJoCo: pip install 'residual-mppi-gym[mujoco]' (mujoco>=3.1)") from exc
    return mujoco


@dataclass(frozen=True)
class _ObsLayout:
    """How an env builds its observation from the physics state.

    Attributes:
        qpos_start: Leading ``qpos`` entries left out (the excluded x, or x and y).
        qvel_clip: Bound of ``clip(qvel, -c, c)``, or ``None`` for none.
        cfrc_first_body: First body whose ``cfrc_ext`` rows are observed (``None``: none are).
        cfrc_range: ``(low, high)`` the contact forces are clipped to.
    """

    qpos_start: int
    qvel_clip: float | None = None
    cfrc_first_body: int | None = None
    cfrc_range: tuple[float, float] = (-1.0, 1.0)


def _builtin_layout(unwrapped: Any) -> _ObsLayout | None:
    """The observation layout of a supported Gymnasium env (``None`` if it is not one)."""
    from gymnasium.envs.mujoco import (
        ant_v4,
        ant_v5,
        half_cheetah_v4,
        half_cheetah_v5,
        hopper_v4,
        hopper_v5,
        inverted_pendulum_v4,
        inverted_pendulum_v5,
        swimmer_v4,
        swimmer_v5,
        walker2d_v4,
        walker2d_v5,
    )

    def exclude(count: int) -> int:
        return count if getattr(unwrapped, "_exclude_current_positions_from_observation", True) else 0

    def contact_range() -> tuple[float, float]:
        low, high = unwrapped._contact_force_range
        return float(low), float(high)

    layouts: list[tuple[type[Any], Callable[[], _ObsLayout]]] = [
        (half_cheetah_v5.HalfCheetahEnv, lambda: _ObsLayout(exclude(1))),
        (half_cheetah_v4.HalfCheetahEnv, lambda: _ObsLayout(exclude(1))),
        (hopper_v5.HopperEnv, lambda: _ObsLayout(exclude(1), qvel_clip=10.0)),
        (hopper_v4.HopperEnv, lambda: _ObsLayout(exclude(1), qvel_clip=10.0)),
        (walker2d_v5.Walker2dEnv, lambda: _ObsLayout(exclude(1), qvel_clip=10.0)),
        (walker2d_v4.Walker2dEnv, lambda: _ObsLayout(exclude(1), qvel_clip=10.0)),
        (swimmer_v5.SwimmerEnv, lambda: _ObsLayout(exclude(2))),
        (swimmer_v4.SwimmerEnv, lambda: _ObsLayout(exclude(2))),
        (inverted_pendulum_v5.InvertedPendulumEnv, lambda: _ObsLayout(0)),
        (inverted_pendulum_v4.InvertedPendulumEnv, lambda: _ObsLayout(0)),
        # v5 observes cfrc_ext[1:] (not the world body), v4 all of cfrc_ext.
        (
            ant_v5.AntEnv,
            lambda: _ObsLayout(
                exclude(2), cfrc_first_body=1 if unwrapped._include_cfrc_ext_in_observation else None, cfrc_range=contact_range()
            ),
        ),
        (
            ant_v4.AntEnv,
            lambda: _ObsLayout(
                exclude(2), cfrc_first_body=0 if unwrapped._use_contact_forces else None, cfrc_range=contact_range()
            ),
        ),
    ]
    for cls, layout in layouts:
        # A subclass that overrides _get_obs observes something else: not supported as is.
        if isinstance(unwrapped, cls) and type(unwrapped)._get_obs is cls._get_obs:
            return layout()
    return None


#: The envs whose observations :class:`MuJoCoSimulatorDynamics` builds itself (v4 and v5 of each).
BUILTIN_OBSERVATIONS = ("HalfCheetah", "Hopper", "Walker2d", "Swimmer", "InvertedPendulum", "Ant")


def has_builtin_observation(env: Any) -> bool:
    """Whether :class:`MuJoCoSimulatorDynamics` builds ``env``'s observation without an ``observation_fn``."""
    return _builtin_layout(env.unwrapped) is not None


class MuJoCoSimulatorDynamics:
    """The env's own MuJoCo simulator as a batched :class:`~residual_mppi_gym.types.StatefulDynamics`.

    * **State** ``(N, d)``: MuJoCo's ``mjSTATE_FULLPHYSICS`` vector (``d₀ = 1 + nq + nv + na + …``,
      see :attr:`physics_size`), followed, for an Ant that observes contact forces, by the raw
      ``cfrc_ext`` rows it observes (``6·nbody'`` values, see below).
    * :meth:`initial_state` copies the live env's state with ``mj_getState`` (read only: the env
      is never changed), repeated for the ``B`` observations.
    * :meth:`step` applies each row's action as ``ctrl`` for the env's ``frame_skip`` substeps,
      all rows at once through a persistent :class:`mujoco.rollout.Rollout` thread pool with
      preallocated ``MjData`` (one per thread) and output buffers. Like ``MujocoEnv.do_simulation``
      it does not clip the action; MuJoCo clamps ``ctrl`` to ``ctrlrange`` in both.
    * :meth:`observe` builds the env's observation from the state with batched torch ops.

    Supported observations (each env's own options, such as
    ``exclude_current_positions_from_observation`` and ``contact_force_range``, are read from
    ``env.unwrapped``): HalfCheetah, Hopper, Walker2d (velocities clipped to ±10), Swimmer,
    InvertedPendulum and Ant, versions v4 and v5. Any other ``MujocoEnv`` works given
    ``observation_fn``.

    **Ant's contact forces.** ``cfrc_ext`` is not part of the physics state: the env computes it
    after the last substep with ``mj_rnePostConstraint``, from that substep's contact solution.
    When the Ant observes it (v5's default ``include_cfrc_ext_in_observation=True``, v4's
    ``use_contact_forces=True``), the state carries the raw observed ``cfrc_ext`` rows:
    :meth:`initial_state` copies them from the env, and :meth:`step` runs the first
    ``frame_skip − 1`` substeps in the thread pool and the last one row by row on one ``MjData``
    (``mj_step`` then ``mj_rnePostConstraint``, exactly as the env), which costs a Python loop
    over rows. Make the env with ``include_cfrc_ext_in_observation=False`` to avoid that loop.

    **Exactness.** Results match ``env.step`` to round-off (about 1e-14 measured) with two
    known differences: each control step starts MuJoCo's constraint solver from a zero
    warm start (the env warm-starts from its previous step; this changes the solution only at
    solver tolerance), and a row whose simulation raises a MuJoCo warning (e.g. diverging
    accelerations) is held at its state from then on, where the env would keep stepping.
    States keep full precision only in ``float64``: with the planner's default ``float32``
    (``MPPIConfig.dtype``) the state is rounded to ``float32`` between steps (relative error
    about 1e-7 a step); use ``MPPIConfig(dtype=torch.float64)`` for an exact oracle.

    Example:
        >>> import gymnasium as gym, numpy as np, torch
        >>> from residual_mppi_gym.dynamics.simulator import MuJoCoSimulatorDynamics
        >>> env = gym.make("HalfCheetah-v5")
        >>> obs, _ = env.reset(seed=0)
        >>> sim = MuJoCoSimulatorDynamics(env, nthread=1)
        >>> state = sim.initial_state(torch.as_tensor(obs[None]), env)  # (1, 19)
        >>> actions = torch.linspace(-1, 1, 4, dtype=torch.float64)[:, None].expand(4, 6)
        >>> pred = sim.observe(sim.step(state.expand(4, -1), actions))  # four actions at once
        >>> nxt, *_ = env.step(actions[3].numpy())
        >>> tuple(pred.shape), bool(np.allclose(pred[3].numpy(), nxt, rtol=0, atol=1e-10))
        ((4, 17), True)

    Args:
        env: A Gymnasium MuJoCo env (wrapped or not); its ``model``, ``frame_skip`` and
            observation options are read from ``env.unwrapped``. The model is shared, not
            copied: changes to it (e.g. domain randomisation) are simulated too.
        observation_fn: Optional ``(qpos (N, nq), qvel (N, nv)) -> (N, n)`` observation for an
            env whose observation is not built in (it replaces the built-in one if given).
        nthread: Threads of the rollout pool (default: the CPUs this process may use). 1 runs
            the rollouts on the calling thread.

    Raises:
        TypeError: ``env`` is not a Gymnasium ``MujocoEnv``, or its observation is not
            supported and no ``observation_fn`` was given.
        ValueError: ``nthread`` is not positive, or the observation size disagrees with the
            env's observation space.
    """

    def __init__(
        self,
        env: Any,
        observation_fn: Callable[[Tensor, Tensor], Tensor] | None = None,
        nthread: int | None = None,
    ) -> None:
        mujoco = _import_mujoco()
        self._mujoco = mujoco
        self._init_args = (env, observation_fn, nthread)
        unwrapped = self._mujoco_env(env)
        self.model = model = unwrapped.model
        self.frame_skip = int(unwrapped.frame_skip)
        self.env_id = getattr(getattr(unwrapped, "spec", None), "id", None) or type(unwrapped).__name__
        if observation_fn is not None and not callable(observation_fn):
            raise TypeError(f"observation_fn must be callable (qpos, qvel) -> obs, got {type(observation_fn).__name__}")
        self._observation_fn = observation_fn
        layout = None if observation_fn is not None else _builtin_layout(unwrapped)
        if observation_fn is None and layout is None:
            raise TypeError(
                f"MuJoCoSimulatorDynamics has no built-in observation for {type(unwrapped).__name__} ({self.env_id}); "
                f"built in: {', '.join(BUILTIN_OBSERVATIONS)} (v4/v5). "
                "Pass observation_fn=(qpos, qvel) -> obs for other MuJoCo envs"
            )
        self._layout = layout

        spec = mujoco.mjtState
        self._spec = int(spec.mjSTATE_FULLPHYSICS)
        self.physics_size = int(mujoco.mj_stateSize(model, self._spec))
        self._qpos_at = int(mujoco.mj_stateSize(model, int(spec.mjSTATE_TIME)))
        self._qvel_at = int(mujoco.mj_stateSize(model, int(spec.mjSTATE_TIME) | int(spec.mjSTATE_QPOS)))
        self._cfrc_first = None if layout is None else layout.cfrc_first_body
        self._cfrc_size = 0 if self._cfrc_first is None else 6 * (model.nbody - self._cfrc_first)
        self.state_size = self.physics_size + self._cfrc_size

        if nthread is None:
            nthread = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
        nthread = int(nthread)
        if nthread < 1:
            raise ValueError(f"nthread must be at least 1, got {nthread}")
        self.nthread = nthread
        self._pool = mujoco.rollout.Rollout(nthread=nthread if nthread > 1 else 0)
        self._datas = [mujoco.MjData(model) for _ in range(nthread)]
        self._scratch: Any = mujoco.MjData(model) if self._cfrc_first is not None else None  # used with contact forces only
        self._buffers: dict[tuple[int, int], tuple[list[Any], np.ndarray, np.ndarray]] = {}

        space_shape = getattr(getattr(unwrapped, "observation_space", None), "shape", None)
        probe = np.empty((1, self.state_size))
        probe[0, : self.physics_size] = self._get_state(unwrapped)
        if self._cfrc_size:
            probe[0, self.physics_size :] = self._get_cfrc(unwrapped)
        obs_size = self.observe(torch.from_numpy(probe)).shape[-1]
        if space_shape is not None and tuple(space_shape) != (obs_size,):
            raise ValueError(
                f"MuJoCoSimulatorDynamics observes {obs_size} values but {self.env_id}'s observation space has shape "
                f"{tuple(space_shape)}"
            )
        self.observation_size = int(obs_size)

    # -- the StatefulDynamics protocol -------------------------------------------------
    def initial_state(self, obs: Tensor, env: Any | None = None) -> Tensor:
        """Copy the live env's physics state, once per observation.

        The env is read, never changed. ``obs`` only gives the batch size, dtype and device:
        the state is the env's, whatever the observation says.

        Args:
            obs: ``(B, n)`` (or ``(n,)``) current observations.
            env: The live env (wrapped or not) whose state to copy; the wrappers pass their
                inner env and plan from the state (``plan(obs, state=...)``).

        Returns:
            ``(B, d)`` states, each a copy of the env's (``d`` is :attr:`state_size`), in
            ``obs``'s dtype (``float64`` if it is not floating) and device.

        Raises:
            ValueError: ``env`` is ``None``, or its model differs from this simulator's.
            TypeError: ``env`` is not a Gymnasium ``MujocoEnv``.
        """
        if env is None:
            raise ValueError(
                "MuJoCoSimulatorDynamics needs the live env to copy its physics state: call "
                "planner.plan(obs, state=planner.initial_state(obs, env)) (the ResidualMPPI wrappers "
                "do it themselves), or give the planner a state= from this model's initial_state(obs, env)"
            )
        unwrapped = self._mujoco_env(env)
        self._check_compatible(unwrapped)
        row = np.empty(self.state_size)
        row[: self.physics_size] = self._get_state(unwrapped)
        if self._cfrc_size:
            row[self.physics_size :] = self._get_cfrc(unwrapped)
        obs_t = torch.as_tensor(obs)
        batch = obs_t.shape[0] if obs_t.dim() >= 2 else 1
        dtype = obs_t.dtype if obs_t.dtype.is_floating_point else torch.float64
        return torch.from_numpy(row).to(dtype=dtype, device=obs_t.device).unsqueeze(0).repeat(batch, 1)

    def step(self, state: Tensor, action: Tensor) -> Tensor:
        """Advance every row one control step (``frame_skip`` MuJoCo substeps).

        Args:
            state: ``(N, d)`` states.
            action: ``(N, m)`` actions, applied as ``ctrl`` (``m = model.nu``).

        Returns:
            ``(N, d)`` next states, in ``state``'s dtype and device.

        Raises:
            ShapeError: ``state`` or ``action`` has the wrong shape.
        """
        rows = self._check_state(state)
        nu = self.model.nu
        if action.dim() != 2 or tuple(action.shape) != (rows, nu):
            raise ShapeError(f"action must have shape (N, m) = {(rows, nu)}, got {tuple(action.shape)}")
        phys = _as_float64(state[:, : self.physics_size])
        ctrl = _as_float64(action)
        if self._cfrc_first is None:
            out = self._rollout(phys, ctrl, self.frame_skip)[:, -1]
        else:
            before_last = phys if self.frame_skip == 1 else self._rollout(phys, ctrl, self.frame_skip - 1)[:, -1]
            out = self._last_substep_with_contacts(before_last, ctrl)
        return torch.from_numpy(np.array(out, dtype=np.float64)).to(dtype=state.dtype, device=state.device)

    def observe(self, state: Tensor) -> Tensor:
        """The env's observation of each state, as its ``_get_obs`` would return it.

        Args:
            state: ``(N, d)`` states.

        Returns:
            ``(N, n)`` observations, in ``state``'s dtype and device.

        Raises:
            ShapeError: ``state`` has the wrong shape.
        """
        self._check_state(state)
        nq, nv = self.model.nq, self.model.nv
        qpos = state[:, self._qpos_at : self._qpos_at + nq]
        qvel = state[:, self._qvel_at : self._qvel_at + nv]
        if self._observation_fn is not None:
            return self._observation_fn(qpos, qvel)
        layout = self._layout
        assert layout is not None  # one of the two is set in __init__
        if layout.qvel_clip is not None:
            qvel = qvel.clamp(-layout.qvel_clip, layout.qvel_clip)
        parts = [qpos[:, layout.qpos_start :], qvel]
        if self._cfrc_size:
            low, high = layout.cfrc_range
            parts.append(state[:, self.physics_size :].clamp(low, high))
        return torch.cat(parts, dim=-1)

    # -- other public API ----------------------------------------------------------------
    @property
    def dt(self) -> float:
        """Seconds per control step: ``model.opt.timestep · frame_skip``."""
        return float(self.model.opt.timestep) * self.frame_skip

    def close(self) -> None:
        """Stop the rollout thread pool (the object cannot step afterwards)."""
        if self._pool is not None:
            self._pool.close()
            self._pool = None
        self._buffers.clear()

    def __deepcopy__(self, memo: dict[int, Any]) -> MuJoCoSimulatorDynamics:
        """A copy is a new simulator of the same env (its thread pool cannot be copied)."""
        return type(self)(*self._init_args)

    def __repr__(self) -> str:
        return (
            f"MuJoCoSimulatorDynamics({self.env_id!r}, frame_skip={self.frame_skip}, d={self.state_size}, nthread={self.nthread})"
        )

    # -- internals -------------------------------------------------------------------------
    def _mujoco_env(self, env: Any) -> Any:
        from gymnasium.envs.mujoco import MujocoEnv

        unwrapped = getattr(env, "unwrapped", env)
        if not isinstance(unwrapped, MujocoEnv):
            raise TypeError(
                "MuJoCoSimulatorDynamics needs a Gymnasium MuJoCo env (gymnasium.envs.mujoco.MujocoEnv, e.g. "
                f"HalfCheetah-v5), got {type(unwrapped).__name__}"
            )
        return unwrapped

    def _check_compatible(self, unwrapped: Any) -> None:
        model = unwrapped.model
        if model is self.model:
            return
        mine, theirs = self.model, model
        same = (
            (mine.nq, mine.nv, mine.nu, mine.na, mine.nbody) == (theirs.nq, theirs.nv, theirs.nu, theirs.na, theirs.nbody)
            and self._mujoco.mj_stateSize(theirs, self._spec) == self.physics_size
            and int(unwrapped.frame_skip) == self.frame_skip
        )
        if not same:
            raise ValueError(
                f"the env given to initial_state ({type(unwrapped).__name__}) does not match this simulator's "
                f"{self.env_id} (model sizes or frame_skip differ)"
            )

    def _check_state(self, state: Tensor) -> int:
        if state.dim() != 2 or state.shape[1] != self.state_size:
            raise ShapeError(f"state must have shape (N, {self.state_size}) for {self.env_id}, got {tuple(state.shape)}")
        return int(state.shape[0])

    def _get_state(self, unwrapped: Any) -> np.ndarray:
        out = np.empty(self.physics_size)
        self._mujoco.mj_getState(unwrapped.model, unwrapped.data, out, self._spec)
        return out

    def _get_cfrc(self, unwrapped: Any) -> np.ndarray:
        return np.asarray(unwrapped.data.cfrc_ext[self._cfrc_first :], dtype=np.float64).ravel()

    def _rollout(self, phys: np.ndarray, ctrl: np.ndarray, nstep: int) -> np.ndarray:
        """``(N, d₀)`` physics states, ``(N, m)`` controls held for ``nstep`` substeps -> ``(N, nstep, d₀)``."""
        if self._pool is None:
            raise RuntimeError("this MuJoCoSimulatorDynamics was closed")
        rows = phys.shape[0]
        key = (rows, nstep)
        buffers = self._buffers.get(key)
        if buffers is None:
            if len(self._buffers) >= _MAX_BUFFERS:
                self._buffers.clear()
            buffers = (
                [self.model] * rows,
                np.empty((rows, nstep, self.model.nu)),
                np.empty((rows, nstep, self.physics_size)),
            )
            self._buffers[key] = buffers
        models, control, out = buffers
        control[:] = ctrl[:, None, :]
        # Shapes, dtypes and contiguity are ensured here, so mujoco's own checks are skipped.
        self._pool.rollout(models, self._datas, phys, control, skip_checks=True, nstep=nstep, state=out)
        return out

    def _last_substep_with_contacts(self, before_last: np.ndarray, ctrl: np.ndarray) -> np.ndarray:
        """The last substep row by row, with the env's ``mj_rnePostConstraint``: ``(N, d₀), (N, m) -> (N, d)``."""
        mujoco, model, data = self._mujoco, self.model, self._scratch
        out = np.empty((before_last.shape[0], self.state_size))
        phys_out = np.empty(self.physics_size)
        first, spec, nphys = self._cfrc_first, self._spec, self.physics_size
        for i in range(before_last.shape[0]):
            mujoco.mj_setState(model, data, before_last[i], spec)
            data.ctrl[:] = ctrl[i]
            data.qacc_warmstart[:] = 0.0  # as mujoco.rollout: rows do not depend on each other
            mujoco.mj_step(model, data)
            mujoco.mj_rnePostConstraint(model, data)
            mujoco.mj_getState(model, data, phys_out, spec)
            out[i, :nphys] = phys_out
            out[i, nphys:] = data.cfrc_ext[first:].ravel()
        return out


def _as_float64(tensor: Tensor) -> np.ndarray:
    """A C-contiguous ``float64`` numpy copy (or view, when already so on the CPU) of ``tensor``."""
    return np.ascontiguousarray(tensor.detach().to(device="cpu", dtype=torch.float64).numpy())
