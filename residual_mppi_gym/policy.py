"""``ResidualMPPIPolicy``: the planner behind SB3's ``predict`` interface, saved and loaded as SB3 models are."""

from __future__ import annotations

import os
import warnings
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from residual_mppi_gym.components import check_components, probe_components
from residual_mppi_gym.errors import MissingComponentError, PriorError, ResidualMPPIWarning
from residual_mppi_gym.planner.box import ResidualMPPI
from residual_mppi_gym.planner.config import MPPIConfig
from residual_mppi_gym.planner.diagnostics import non_finite_advice
from residual_mppi_gym.policy_files import read_policy_file, write_policy_file
from residual_mppi_gym.priors.adapt import as_prior
from residual_mppi_gym.priors.base import PriorPolicy, require_box
from residual_mppi_gym.spaces.codec import ObservationCodec, flat_reward
from residual_mppi_gym.types import DictRewardFn, DynamicsFn, RewardFn, StatefulDynamics, TerminationFn
from residual_mppi_gym.utils.finite import check_safe_action, require_finite_action


class ResidualMPPIPolicy:
    """A customized policy with SB3's ``predict``, batched over VecEnv observations.

    It plugs into code written for SB3 models, ``evaluate_policy`` included: give it the
    plain env (it plans itself, as :class:`~residual_mppi_gym.wrappers.ResidualMPPIWrapper`
    does inside an env's ``step``). All ``B`` observations of a VecEnv are planned in one
    batch of ``B·K`` rollouts; the diagnostics of the last ``predict`` are in
    ``policy.planner.last_info`` (a :class:`~residual_mppi_gym.planner.PlanInfo`: effective
    sample sizes, each score term's spread, one entry per observation). When some samples' rollouts or
    scores were not finite (the model or a reward returned NaN or inf; ``valid_fraction`` < 1), a
    :class:`~residual_mppi_gym.errors.ResidualMPPIWarning` says so, once until :meth:`reset`.

    :meth:`save` writes everything that is data (the config, the prior, the model, the spaces)
    to one zip, as SB3's ``model.save`` does; :meth:`load` reads it back, given the rewards
    again, which are code (:mod:`residual_mppi_gym.policy_files`).

    Example:
        >>> from stable_baselines3 import SAC
        >>> from stable_baselines3.common.env_util import make_vec_env
        >>> from residual_mppi_gym import MPPIConfig, ResidualMPPIPolicy
        >>> from residual_mppi_gym.dynamics import PendulumDynamics
        >>> from residual_mppi_gym.rewards.pendulum import torque_penalty
        >>> venv = make_vec_env("Pendulum-v1", n_envs=2, seed=0)
        >>> policy = ResidualMPPIPolicy(SAC("MlpPolicy", venv, seed=0), torque_penalty(), PendulumDynamics(),
        ...                             action_space=venv.action_space, config=MPPIConfig(samples=32))
        >>> actions, _ = policy.predict(venv.reset())
        >>> actions.shape
        (2, 1)

    Args:
        prior: A :class:`~residual_mppi_gym.priors.PriorPolicy` or an SB3 model.
        addon_reward: ``r_R(obs, action, next_obs) -> (N,)``.
        dynamics: ``f(obs, action) -> next_obs`` batched, or a stateful model. The three come in the
            wrapper's order (``ResidualMPPIWrapper(env, prior, addon_reward, dynamics)``); every argument
            after them is keyword-only.
        action_space: The env's action ``Box`` (defaults to the prior's).
        config: Planning hyperparameters.
        basic_reward: For guided/full/valued objectives.
        observation_space: The env's observation ``Box`` or ``Dict`` of Boxes (defaults to the
            prior's). With a Dict (given, or read from a ``MultiInputPolicy`` prior), ``predict``
            takes SB3's dict observations ``{key: (B, *shape_k)}`` and the rewards receive
            dicts of tensors, as in :class:`~residual_mppi_gym.wrappers.ResidualMPPIWrapper`.
        safe_action: Opt-in: the action returned for an observation where the prior's own action
            is not finite (a broken prior); by default :meth:`predict` raises
            :class:`~residual_mppi_gym.errors.PriorError` then. Either way ``predict`` never
            returns a non-finite action.
        vec_normalize: For an SB3 model as ``prior``: the ``VecNormalize`` it was trained under, whose
            observation statistics (a frozen copy) normalize what it reads. Without it, those of the
            ``VecNormalize`` ``prior.get_env()`` is or wraps, if any (docs/ecosystem.md, *SB3 models as
            they come*).
        terminated: The env's termination as a batched predicate ``(obs, action, next_obs) -> (N,)``
            bool, for ``MPPIConfig.termination`` / ``do_no_harm`` (code: not saved, pass it to
            :meth:`load` again).

    Raises:
        ComponentError: an argument is plainly another's kind (a reward as ``dynamics``, a model as
            ``addon_reward``, a prior in either place): the message names it and the swap
            (:mod:`residual_mppi_gym.components`, the wrapper's check).
        ShapeError: with a known Box observation space, the model or a reward returns the wrong
            shape on two probe rows of the spaces.
    """

    def __init__(
        self,
        prior: PriorPolicy | Any,
        addon_reward: RewardFn | DictRewardFn,
        dynamics: DynamicsFn | StatefulDynamics,
        *,
        action_space: gym.Space[Any] | None = None,
        config: MPPIConfig | None = None,
        basic_reward: RewardFn | DictRewardFn | None = None,
        observation_space: gym.Space[Any] | None = None,
        safe_action: Any | None = None,
        vec_normalize: Any | None = None,
        terminated: TerminationFn | DictRewardFn | None = None,
    ) -> None:
        objective = config.objective if isinstance(config, MPPIConfig) else None
        check_components(prior=prior, addon_reward=addon_reward, dynamics=dynamics, basic_reward=basic_reward,
                         owner="ResidualMPPIPolicy", prior_optional=objective == "full")  # fmt: skip
        prior_policy = None if prior is None else as_prior(prior, vec_normalize=vec_normalize)
        if action_space is None:
            if prior_policy is None:
                raise ValueError("pass action_space when there is no prior")
            action_space = prior_policy.action_space
        codec = None
        if isinstance(observation_space, gym.spaces.Dict):
            codec = ObservationCodec(observation_space, what="observation space")
        elif observation_space is None and prior_policy is not None:
            codec = prior_policy.observation_codec
            observation_space = prior_policy.observation_space
        if codec is not None:
            if prior_policy is not None and prior_policy.observation_codec is not None:
                prior_policy.observation_codec.check_space(codec.space, "observations", "the prior")
            observation_space = codec.flat_space
        self.action_space = require_box(action_space, "action space")
        self.observation_space = observation_space
        self.dynamics, self.addon_reward, self.basic_reward = dynamics, addon_reward, basic_reward
        self.observation_codec = codec
        self.safe_action = check_safe_action(safe_action, self.action_space)
        planner_addon = flat_reward(addon_reward, codec)  # on the planner's flat rows
        planner_basic = None if basic_reward is None else flat_reward(basic_reward, codec)
        self.planner = ResidualMPPI(
            prior=prior_policy,
            dynamics=dynamics,
            addon_reward=planner_addon,
            action_space=self.action_space,
            config=config,
            basic_reward=planner_basic,
            observation_space=observation_space,
            terminated=None if terminated is None else flat_reward(terminated, codec),
        )
        self._warned_non_finite = False
        if isinstance(observation_space, gym.spaces.Box) and len(observation_space.shape) == 1:
            probe_components(observation_space, self.action_space, dynamics, planner_addon, self.planner.dtype,
                             basic_reward=planner_basic, owner="ResidualMPPIPolicy", device=self.planner.device)  # fmt: skip

    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write the policy's data to one zip, atomically (``.zip`` appended when ``path`` has no suffix).

        Stored: the :class:`MPPIConfig`, the env's observation and action spaces, ``safe_action``,
        an SB3 prior (SB3's own zip and the plain data that loads it without unpickling; its
        ``VecNormalize`` statistics as arrays), the model (``MLPDynamics`` / ``SplitStateDynamics``
        file, or the import path of a parameter-free class such as ``PendulumDynamics()``), and
        a manifest with the package versions and every member's SHA-256. The rewards are code:
        only their names are recorded, and :meth:`load` takes them again.

        Example:
            >>> import tempfile, os
            >>> from residual_mppi_gym.dynamics import PendulumDynamics
            >>> from residual_mppi_gym.rewards.pendulum import torque_penalty
            >>> from stable_baselines3 import SAC
            >>> policy = ResidualMPPIPolicy(SAC("MlpPolicy", "Pendulum-v1", seed=0), torque_penalty(), PendulumDynamics(),
            ...                             config=MPPIConfig(samples=16))
            >>> folder = tempfile.mkdtemp()
            >>> policy.save(os.path.join(folder, "policy")).name
            'policy.zip'
            >>> again = ResidualMPPIPolicy.load(os.path.join(folder, "policy"), torque_penalty())
            >>> again.planner.config == policy.planner.config
            True

        Returns:
            The path written.

        Raises:
            TypeError: the prior or the model is code rather than data (a ``TorchPrior``, a model
                function, a model class holding parameters but no file format); nothing is written.
        """
        codec = self.observation_codec
        observation_space = codec.space if codec is not None else self.observation_space
        if not isinstance(observation_space, (gym.spaces.Box, gym.spaces.Dict)):
            raise ValueError("ResidualMPPIPolicy.save needs the observation space: build the policy with observation_space=")
        return write_policy_file(
            path,
            prior=self.planner.prior,
            dynamics=self.dynamics,
            config=self.planner.config,
            observation_space=observation_space,
            action_space=self.action_space,
            safe_action=self.safe_action,
            addon_reward=self.addon_reward,
            basic_reward=self.basic_reward,
        )

    @classmethod
    def load(
        cls,
        path: str | os.PathLike[str],
        addon_reward: RewardFn | DictRewardFn | None = None,
        *,
        basic_reward: RewardFn | DictRewardFn | None = None,
        env: gym.Env[Any, Any] | None = None,
        trusted: bool = False,
        device: str | None = None,
        terminated: TerminationFn | DictRewardFn | None = None,
    ) -> ResidualMPPIPolicy:
        """A policy :meth:`save` wrote, with its rewards given again; it plans as the saved one did.

        Every member of the zip is checked against the SHA-256 its manifest records before it
        is read, and the SB3 prior is rebuilt with nothing unpickled.

        Args:
            path: The zip (``.zip`` appended when ``path`` has no suffix and does not exist).
            addon_reward: ``r_R(obs, action, next_obs) -> (N,)``, the one it was saved with
                (rewards are code, not saved; the manifest records its name).
            basic_reward: The basic reward, needed when it was saved with a guided/full/valued
                objective.
            env: If given, its observation and action spaces must be the saved ones.
            trusted: Allow what runs code to load: a prior whose SB3 zip pickles classes plain
                data cannot name (SB3's own loader), a model class outside this package (its
                import). Only for files you made or trust.
            device: Torch device of the planner and the networks (default: the saved config's).
            terminated: The termination predicate, needed when it was saved with
                ``termination="stop"``/``"mask"`` (code, not saved).

        Raises:
            MissingComponentError: no ``addon_reward``, or no ``basic_reward`` for an objective that uses one.
            FileNotFoundError: no such file.
            CorruptFileError: damaged, altered after it was written, or not a policy file (the
                message names the file and the member).
            SpaceMismatchError: ``env``'s spaces differ from the saved ones.
            UntrustedFileError: it needs ``trusted=True``.
        """
        parts = read_policy_file(path, env=env, trusted=trusted, device=device)
        if addon_reward is None:
            raise MissingComponentError(
                f"ResidualMPPIPolicy.load({os.fspath(path)!r}): rewards are code and are not saved; pass addon_reward=, "
                f"the r_R(obs, action, next_obs) -> (N,) it was saved with ({parts.addon_reward})"
            )
        if basic_reward is None and parts.config.objective in ("guided", "full", "valued"):
            raise MissingComponentError(
                f"ResidualMPPIPolicy.load({os.fspath(path)!r}): objective={parts.config.objective!r} scores the basic "
                f"reward, which is code and not saved; pass basic_reward= (it was saved with {parts.basic_reward})"
            )
        return cls(
            parts.prior,
            addon_reward,
            parts.dynamics,
            action_space=parts.action_space,
            config=parts.config,
            basic_reward=basic_reward,
            observation_space=parts.observation_space,
            safe_action=parts.safe_action,
            terminated=terminated,
        )

    def reset(self, seed: int | None = None) -> None:
        """Reseed the planner (and warn again of non-finite samples)."""
        self.planner.reset(seed)
        self._warned_non_finite = False

    def predict(
        self,
        observation: np.ndarray | Mapping[str, np.ndarray],
        state: tuple[np.ndarray, ...] | None = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, tuple[np.ndarray, ...] | None]:
        """Plan actions for one observation ``(n,)`` or a batch ``(B, n)``.

        Args:
            observation: ``(n,)`` or ``(B, n)``; with a Dict space, ``{key: (*shape_k)}`` or
                ``{key: (B, *shape_k)}`` (a VecEnv's dict observations).
            state: Unused (the planner is memoryless between steps); returned as is.
            episode_start: Unused, for SB3 compatibility.
            deterministic: Unused: planning always samples (seeded by the config).

        Returns:
            ``((m,) or (B, m)`` actions, ``state)``.
        """
        codec = self.observation_codec
        if isinstance(observation, Mapping):
            if codec is None:
                raise TypeError("got a dict observation, but this policy was built for Box observations")
            first = codec.keys[0]
            single = np.asarray(observation[first]).shape == codec.shapes[first]
            count = 1 if single else len(observation[first])
            rows = [observation] if single else [{k: v[i] for k, v in observation.items()} for i in range(count)]
            batch = np.stack([codec.flatten(row) for row in rows])
        else:
            obs = np.asarray(observation)
            single = obs.ndim == 1
            batch = obs[None] if single else obs
        actions = self._plan(np.asarray(batch))
        actions = require_finite_action(actions, "ResidualMPPIPolicy.predict's action")
        return (actions[0] if single else actions), state

    def _plan(self, batch: np.ndarray) -> np.ndarray:
        """``(B, n) -> (B, m)`` first planned actions; rows with a broken prior get ``safe_action`` if stated."""
        try:
            sequence = self.planner.plan_batch(batch)
        except PriorError:
            if self.safe_action is None or self.planner.prior is None:
                raise
            with torch.inference_mode():
                mode = self.planner.prior.mode(torch.as_tensor(batch, dtype=self.planner.dtype, device=self.planner.device))
                ok = torch.isfinite(mode).all(dim=-1).cpu().numpy()
            actions: np.ndarray = np.broadcast_to(self.safe_action, (len(batch), *self.safe_action.shape)).copy()
            if ok.any():
                actions[ok] = self.planner.plan_batch(batch[ok])[:, 0].cpu().numpy()
                self._check_samples()
            return actions.astype(self.action_space.dtype, copy=False)
        self._check_samples()
        first: np.ndarray = sequence[:, 0].cpu().numpy()
        return first.astype(self.action_space.dtype, copy=False)

    def _check_samples(self) -> None:
        """Warn once (until :meth:`reset`) when a row of the last plan had samples with non-finite rollouts or scores."""
        info = self.planner.last_info
        if self._warned_non_finite or info is None:
            return
        bad = np.flatnonzero(np.asarray(info.valid_fraction) < 1.0)
        if bad.size:
            row = int(bad[0])
            when = f"in ResidualMPPIPolicy.predict (row {row} of {len(info.valid_fraction)})"
            advice = non_finite_advice(info.row(row), when, once="once per policy until reset()")
            if advice is not None:
                warnings.warn(advice, ResidualMPPIWarning, stacklevel=4)
                self._warned_non_finite = True
