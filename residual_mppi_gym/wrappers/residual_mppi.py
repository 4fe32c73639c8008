"""``ResidualMPPIWrapper``: every ``step`` plans with Residual-MPPI and executes the plan."""

from __future__ import annotations

import dataclasses
import warnings
from typing import Any, Literal, SupportsFloat, cast

import gymnasium as gym
import numpy as np

from residual_mppi_gym.components import check_components, check_model_spaces, probe_components
from residual_mppi_gym.errors import PriorError, ResidualMPPIWarning, UnsupportedSpaceError
from residual_mppi_gym.planner.box import ResidualMPPI
from residual_mppi_gym.planner.config import MPPIConfig
from residual_mppi_gym.planner.diagnostics import PlanDiagnostics, non_finite_advice
from residual_mppi_gym.priors.adapt import as_prior
from residual_mppi_gym.priors.base import PriorPolicy, require_box
from residual_mppi_gym.rewards.base import transition_reward
from residual_mppi_gym.rewards.roles import RewardRoles
from residual_mppi_gym.spaces.codec import ObservationCodec, flat_reward
from residual_mppi_gym.types import DictRewardFn, DynamicsFn, RewardFn, StatefulDynamics, TerminationFn
from residual_mppi_gym.utils.finite import check_safe_action, require_finite_action
from residual_mppi_gym.wrappers.advice import (
    control_cost_advice,
    control_cost_dominates,
    effort_advice,
    effort_exceeds,
    inert_advice,
    is_inert,
    outside_data_advice,
    termination_advice,
)
from residual_mppi_gym.wrappers.common import TransitionWrapper

RewardMode = Literal["env", "addon", "total"]


def check_dict_components(codec: ObservationCodec, prior: PriorPolicy | None, dynamics: DynamicsFn | StatefulDynamics) -> None:
    """For a Dict env: the prior and a model that know their codec must share the env's keys.

    Raises:
        UnsupportedSpaceError: a Box prior on a Dict env (it was trained on other observations).
        SpaceMismatchError: a Dict prior or model of other keys, shapes or bounds.
    """
    if prior is not None:
        prior_codec = prior.observation_codec
        if prior_codec is None and isinstance(prior.observation_space, gym.spaces.Dict):
            raise UnsupportedSpaceError(
                f"the prior states a Dict observation space but no observation_codec, so it cannot say how it reads the "
                f"planner's flat rows; give it observation_space=None (it then reads flat (N, {codec.size}) rows, keys "
                f"{list(codec.keys)} in order)"
            )
        if prior_codec is None and prior.observation_space is not None:
            raise UnsupportedSpaceError(
                f"the env has Dict observations (keys {list(codec.keys)}) but the prior reads Box observations of shape "
                f"{prior.observation_space.shape}; if it was trained on flattened observations, wrap the env in "
                "gymnasium.wrappers.FlattenObservation (and plan with a model of the flat space); else use a prior "
                "trained on the Dict space (e.g. SB3 MultiInputPolicy)"
            )
        if prior_codec is not None:
            prior_codec.check_space(codec.space, "observations", "the prior")
    model_codec = getattr(dynamics, "observation_codec", None)
    if isinstance(model_codec, ObservationCodec):
        model_codec.check_space(codec.space, "observations", "the dynamics model")


class ResidualMPPIWrapper(TransitionWrapper, gym.utils.RecordConstructorArgs):
    """Customize a policy online: ``step(action)`` executes a Residual-MPPI plan instead.

    Drop it into any Gymnasium loop; episode monitors (``RecordEpisodeStatistics``, SB3's
    ``Monitor``, ``evaluate_policy``) see the env's own reward unless ``reward`` says otherwise.

    Example:
        >>> import gymnasium as gym
        >>> from stable_baselines3 import SAC
        >>> from residual_mppi_gym import MPPIConfig, ResidualMPPIWrapper
        >>> from residual_mppi_gym.dynamics import PendulumDynamics
        >>> from residual_mppi_gym.rewards.pendulum import torque_penalty
        >>> model = SAC("MlpPolicy", "Pendulum-v1", seed=0)
        >>> env = ResidualMPPIWrapper(gym.make("Pendulum-v1"), model, torque_penalty(1.0), PendulumDynamics(),
        ...                           config=MPPIConfig(horizon=3, samples=64, noise_std=0.5))
        >>> obs, info = env.reset(seed=0)
        >>> obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
        >>> sorted(k for k in info if k in ("prior_action", "executed_action", "addon_reward", "plan"))
        ['addon_reward', 'executed_action', 'plan', 'prior_action']
        >>> info["plan"].planning_ms > 0
        True

    **Dict observations** (goal-conditioned envs such as PointMaze): the env's dicts are
    flattened by an :class:`~residual_mppi_gym.spaces.ObservationCodec` (the layout of
    ``gymnasium.spaces.flatten``; :attr:`observation_codec`) before planning, so the planner,
    the prior and the model work on flat ``(N, n)`` rows, while ``addon_reward`` and
    ``basic_reward`` receive dicts ``{key: (N, *shape_k)}`` of tensors, e.g.
    ``next_obs["achieved_goal"]``. The prior must read the same Dict (an SB3
    ``MultiInputPolicy`` model, or a prior with no stated observation space, which then
    reads flat rows); an :class:`~residual_mppi_gym.dynamics.MLPDynamics` built on the
    env's Dict predicts the changing keys and carries ``desired_goal`` through. ``step``
    returns the env's dicts unchanged.

    Args:
        env: The env to customize; needs a ``Box`` action space and a ``Box`` or
            ``Dict``-of-``Box`` observation space.
        prior: A :class:`~residual_mppi_gym.priors.PriorPolicy` or an SB3 model.
        addon_reward: ``r_R(obs, action, next_obs) -> (N,)``, batched torch (dicts of
            tensors for ``obs`` and ``next_obs`` in a Dict env).
        dynamics: ``f(obs, action) -> next_obs`` batched, or a stateful model; every step
            the wrapper asks a stateful model for its state, ``initial_state(obs, env)`` with
            this wrapper's inner env, and plans from it. In a Dict env it maps flat ``(N, n)``
            rows to flat rows.
        config: Planning hyperparameters. This and every argument after it are keyword-only.
        basic_reward: ``r(obs, action, next_obs) -> (N,)`` for guided/full/valued objectives
            (dicts of tensors in a Dict env, like ``addon_reward``).
        nominal_from_action: If True, the action passed to ``step`` becomes the nominal's
            first action (so any policy's actions can be customized); by default it is only
            recorded in ``info["incoming_action"]``.
        reward: What ``step`` returns: ``"env"`` (the env's reward), ``"addon"`` (``r_R``)
            or ``"total"`` (``ω·r + r_R``).
        basic_weight: ``ω`` for ``reward="total"``; defaults to ``config.basic_weight``.
        safe_action: Opt-in: an action (inside the bounds) to execute when the prior's own action
            is not finite at the real observation (a broken prior). By default that raises a
            :class:`~residual_mppi_gym.errors.PriorError` and nothing is executed. When used,
            ``info["safe_action_executed"]`` is True and a
            :class:`~residual_mppi_gym.errors.ResidualMPPIWarning` is issued once per episode.
        warn_after: How many steps in a row the planner must be inert, or its control cost
            dominate, before a :class:`~residual_mppi_gym.errors.ResidualMPPIWarning` (once per
            episode each; ``info["inert"]`` and ``info["control_cost_dominates"]`` flag every such
            step). ``None``: never warn (the flags stay).
        vec_normalize: For an SB3 model as ``prior``: the ``VecNormalize`` it was trained under, whose
            observation statistics (a frozen copy) normalize what it reads. Without it, those of the
            ``VecNormalize`` ``prior.get_env()`` is or wraps, if any (docs/ecosystem.md, *SB3 models as
            they come*).
        terminated: The env's termination as a batched predicate ``(obs, action, next_obs) -> (N,)``
            bool (dicts of tensors in a Dict env), for ``MPPIConfig.termination`` ``"stop"``/``"mask"``
            (docs/do_no_harm.md); the task presets' is ``task.terminated``.

    **Diagnostics** (docs/quickstart.md, "Diagnostics"): a step is *inert* when one sample took
    all the weight (effective sample size < 1.05) and the plan kept the prior's action (within
    ``0.001·σ``) although the add-on varied over the samples, so the customization did nothing;
    the *control cost dominates* when its spread over the samples
    (``info["plan"].score_spread["control_cost"]``) exceeds all other terms' together. Once per wrapper, after its
    first 50 real steps, a warning says when the add-on follows the env's own reward (correlation ≥ 0.98), more
    closely than ``basic_reward`` does if one is given (the rewards given the other way round, or the env's reward
    given as the add-on), or when ``basic_reward`` runs against the env's reward (correlation ≤ −0.9: a cost given as
    the reward) (:mod:`residual_mppi_gym.rewards.roles`; never with ``warn_after=None``). Once per episode, at the
    first planned step where some samples' rollouts or scores were not finite (the model or a reward returned NaN or
    inf: ``info["plan"].valid_fraction`` < 1; with none valid the prior's action is executed, ``plan.fallback``), a
    warning says so (never with ``warn_after=None``).

    Raises (at construction):
        ComponentError: an argument is plainly another's kind (a reward as ``dynamics``, a model
            as ``addon_reward``, a prior in either place): the message names it and the swap
            (:mod:`residual_mppi_gym.components`).
        ShapeError: the model or a reward returns the wrong shape on two probe rows of the spaces.

    Raises (in ``step``):
        PriorError: the prior's action at the current observation is not finite (and no
            ``safe_action`` was given).
        NonFiniteActionError: the incoming action is not finite (NaN or inf).
    """

    def __init__(
        self,
        env: gym.Env,
        prior: PriorPolicy | Any,
        addon_reward: RewardFn | DictRewardFn,
        dynamics: DynamicsFn | StatefulDynamics,
        *,
        config: MPPIConfig | None = None,
        basic_reward: RewardFn | DictRewardFn | None = None,
        nominal_from_action: bool = False,
        reward: RewardMode = "env",
        basic_weight: float | None = None,
        safe_action: Any | None = None,
        warn_after: int | None = 10,
        vec_normalize: Any | None = None,
        terminated: TerminationFn | DictRewardFn | None = None,
    ) -> None:
        # The prior, the model and the rewards are shared, not copied, by an env rebuilt from its spec.
        gym.utils.RecordConstructorArgs.__init__(
            self,
            _disable_deepcopy=True,
            prior=prior,
            addon_reward=addon_reward,
            dynamics=dynamics,
            config=config,
            basic_reward=basic_reward,
            nominal_from_action=nominal_from_action,
            reward=reward,
            basic_weight=basic_weight,
            safe_action=safe_action,
            warn_after=warn_after,
            vec_normalize=vec_normalize,
            terminated=terminated,
        )
        gym.Wrapper.__init__(self, env)
        if isinstance(env.observation_space, gym.spaces.Tuple):
            raise UnsupportedSpaceError(
                "ResidualMPPIWrapper needs a Box or Dict-of-Box observation space, got Tuple; "
                "flatten it first (e.g. gymnasium.wrappers.FlattenObservation)"
            )
        codec = None
        if isinstance(env.observation_space, gym.spaces.Dict):
            codec = ObservationCodec(env.observation_space, what="env observation space")
            obs_space = codec.flat_space
        else:
            obs_space = require_box(env.observation_space, "env observation space")
        act_space = require_box(env.action_space, "env action space")
        if reward not in ("env", "addon", "total"):
            raise ValueError(f"reward must be 'env', 'addon' or 'total', got {reward!r}")
        if warn_after is not None and (isinstance(warn_after, bool) or not isinstance(warn_after, int) or warn_after < 1):
            raise ValueError(f"warn_after must be an int >= 1 (steps in a row) or None (never warn), got {warn_after!r}")
        config = config if config is not None else MPPIConfig()
        if not isinstance(config, MPPIConfig):
            hint = " (build one with MPPIConfig(**your_dict))" if isinstance(config, dict) else ""
            raise TypeError(f"config must be an MPPIConfig, got {type(config).__name__}{hint}")
        check_components(prior=prior, addon_reward=addon_reward, dynamics=dynamics, basic_reward=basic_reward,
                         owner="ResidualMPPIWrapper", prior_optional=config.objective == "full")  # fmt: skip
        prior_policy = None if config.objective == "full" and prior is None else as_prior(prior, vec_normalize=vec_normalize)
        if codec is not None:
            check_dict_components(codec, prior_policy, dynamics)
        else:
            check_model_spaces(dynamics, obs_space, act_space)
        planner_addon = flat_reward(addon_reward, codec)  # on the planner's flat rows
        planner_basic = None if basic_reward is None else flat_reward(basic_reward, codec)
        planner_terminated = None if terminated is None else flat_reward(terminated, codec)
        self.observation_codec = codec
        self.safe_action = check_safe_action(safe_action, act_space)
        self._warned_safe_action = False
        self._steps = self._falls = self._episodes = 0  # this episode's steps; this wrapper's falls and episodes
        self.planner = ResidualMPPI(
            prior=prior_policy,
            dynamics=dynamics,
            addon_reward=planner_addon,
            action_space=act_space,
            config=config,
            basic_reward=planner_basic,
            observation_space=obs_space,
            terminated=planner_terminated,
        )
        probe_components(obs_space, act_space, dynamics, planner_addon, self.planner.dtype, basic_reward=planner_basic,
                         device=self.planner.device)  # fmt: skip
        self.addon_reward = planner_addon
        self._basic_reward = planner_basic
        self._roles: RewardRoles | None = RewardRoles() if warn_after is not None else None  # judged once, then None
        self.nominal_from_action = nominal_from_action
        self.reward_mode = reward
        self.basic_weight = config.basic_weight if basic_weight is None else float(basic_weight)
        self.warn_after = warn_after
        self._noise_std = self.planner.noise_std.cpu().numpy()
        self._inert_run = self._dominance_run = 0
        self._warned_inert = self._warned_control_cost = self._warned_uncertain = self._warned_non_finite = False
        self._effort = [0.0, 0.0, 0]  # this episode's Σ‖u‖², Σ‖ū‖², planned steps
        self._warned_effort = False

    def _warn(self, text: str, stacklevel: int) -> None:
        """A once-per-episode ``ResidualMPPIWarning``, its text naming the episode.

        Python's default filter shows a repeated message once per place, so without it only the first episode's
        would be seen.
        """
        text = f"{text} [episode {max(self._episodes, 1)} of this wrapper]"
        warnings.warn(text, ResidualMPPIWarning, stacklevel=stacklevel)

    def on_reset(self, seed: int | None) -> None:
        """A seeded reset also reseeds the planner, so seeded runs repeat exactly."""
        if seed is not None:
            self.planner.reset(seed)
        self._warned_safe_action = False
        self._steps = 0
        self._episodes += 1
        self._inert_run = self._dominance_run = 0
        self._warned_inert = self._warned_control_cost = self._warned_uncertain = self._warned_non_finite = False
        self._effort = [0.0, 0.0, 0]
        self._warned_effort = False

    def _check_roles(self, env_reward: float, addon: float, obs: Any, executed: np.ndarray, next_obs: Any) -> None:
        """Collect the first ``ROLE_STEPS`` real steps' rewards; warn once per wrapper if the add-on looks misplaced."""
        roles = self._roles
        if roles is None:
            return
        basic = None
        if self._basic_reward is not None:
            planner = self.planner
            basic = transition_reward(self._basic_reward, obs, executed, next_obs, dtype=planner.dtype, device=planner.device)
        roles.add(env_reward=env_reward, addon=addon, basic=basic)
        if roles.full:
            advice = roles.advice("ResidualMPPIWrapper")
            if advice is not None:
                warnings.warn(advice, ResidualMPPIWarning, stacklevel=4)
            self._roles = None

    def _track_effort(self, executed: np.ndarray, prior_action: np.ndarray) -> tuple[float, float]:
        """This step's ``(Σ_i u_i², Σ_i ū_i²)``; warns once per episode when the sums' ratio passes EFFORT_FACTOR."""
        effort = float(np.square(np.asarray(executed, dtype=np.float64)).sum())
        prior = float(np.square(np.asarray(prior_action, dtype=np.float64)).sum())
        if not np.isfinite(prior):  # a safe action replaced a broken prior: nothing to compare with
            return effort, prior
        self._effort[0] += effort
        self._effort[1] += prior
        self._effort[2] += 1
        total, prior_total, steps = self._effort
        limit = self.warn_after
        if limit is not None and steps >= limit and not self._warned_effort and effort_exceeds(total, prior_total):
            self._warn(effort_advice(total, prior_total, self.planner.config, int(steps)), stacklevel=4)
            self._warned_effort = True
        return effort, prior

    def _diagnose(self, plan: PlanDiagnostics, planned: bool) -> tuple[bool, bool]:
        """This step's ``(inert, control_cost_dominates)``; warns once per episode when one held ``warn_after`` steps."""
        inert = planned and is_inert(plan, self._noise_std)
        dominates = planned and control_cost_dominates(plan)
        self._inert_run = self._inert_run + 1 if inert else 0
        self._dominance_run = self._dominance_run + 1 if dominates else 0
        limit, config = self.warn_after, self.planner.config
        if limit is not None and self._inert_run >= limit and not self._warned_inert:
            self._warn(inert_advice(plan, config, limit), stacklevel=4)
            self._warned_inert = True
        if limit is not None and self._dominance_run >= limit and not self._warned_control_cost:
            self._warn(control_cost_advice(plan, config, limit), stacklevel=4)
            self._warned_control_cost = True
        if planned and limit is not None and not self._warned_non_finite:
            advice = non_finite_advice(plan, f"at step {self._steps + 1} of this episode")
            if advice is not None:
                self._warn(advice, stacklevel=4)
                self._warned_non_finite = True
        if planned and not self._warned_uncertain:
            advice = outside_data_advice(plan, self.planner.config, getattr(self.planner.dynamics, "in_data_disagreement", None))
            if advice is not None:
                self._warn(advice, stacklevel=4)
                self._warned_uncertain = True
        return inert, dominates

    def _safe_plan(self, safe_action: np.ndarray) -> PlanDiagnostics:
        """The diagnostics of a step that executed ``safe_action`` ``(m,)`` (no plan was made)."""
        m = self.planner.m
        return PlanDiagnostics(
            planning_ms=0.0,
            effective_sample_size=0.0,
            best_score=-np.inf,
            mean_score=np.nan,
            valid_fraction=0.0,
            fallback=True,
            prior_action=np.full(m, np.nan),
            action=safe_action.copy(),
        )

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        """Plan from the current observation, execute the plan's first action.

        ``info`` gains ``incoming_action``, ``prior_action``, ``executed_action``,
        ``addon_reward``, ``basic_reward``, ``effort`` and ``prior_effort`` (``Σ_i u_i²`` of the executed
        action and of the prior's mode at the same state: a warning says when the episode's sums differ more
        than ``EFFORT_FACTOR``-fold after ``warn_after`` steps), ``plan``, a
        :class:`~residual_mppi_gym.planner.PlanDiagnostics` (``plan.planning_ms``,
        ``plan.effective_sample_size``, ``plan.score_spread``, ``plan.fallback``, ...), and the
        flags ``inert`` and ``control_cost_dominates`` (see the class's *Diagnostics*) and
        ``terminated_under_planning`` (the env ended the episode by termination, e.g. a fall, while
        the planner acted: a :class:`~residual_mppi_gym.errors.ResidualMPPIWarning` says so at every
        fall, with its step and the wrapper's count of falls, unless ``warn_after=None``). The planning
        time lives in ``plan`` only: its equality ignores wall-clock time, so seeded steps compare equal.

        Args:
            action: The incoming action: recorded (``info["incoming_action"]``), or with
                ``nominal_from_action`` the nominal's first action. ``None`` is allowed: the
                wrapper plans from the prior's own actions (``info["incoming_action"]`` is ``None``).
        """
        start = self.step_start()
        planner = self.planner
        codec = self.observation_codec
        obs = cast(np.ndarray, start) if codec is None else codec.flatten(start)  # a Box env's observations are arrays
        if action is not None:
            require_finite_action(action, "the incoming action given to ResidualMPPIWrapper.step")
        safe_used = False
        try:
            state = planner.initial_state(obs, self.env)  # a stateful model reads the live env; None for a plain one
            executed = planner.plan(obs, state=state, first_action=action if self.nominal_from_action else None)
            if planner.last_info is None:  # plan() always sets it
                raise RuntimeError("the planner returned no diagnostics (ResidualMPPI.last_info)")
            plan = planner.last_info.row(0)
        except PriorError:
            if self.safe_action is None:
                raise
            executed, plan, safe_used = self.safe_action.copy(), self._safe_plan(self.safe_action), True
        if not np.all(np.isfinite(executed)):  # belt and braces: the planner's output is finite by construction
            if np.all(np.isfinite(plan.prior_action)):
                executed = plan.prior_action
            elif self.safe_action is not None:
                executed, safe_used = self.safe_action.copy(), True
            plan = dataclasses.replace(plan, fallback=True, action=executed)
        inert, dominates = self._diagnose(plan, planned=not safe_used)
        executed = require_finite_action(executed, "the planned action").astype(self.action_space.dtype, copy=False)
        if safe_used and not self._warned_safe_action:
            self._warn(
                "the prior's action was not finite; the stated safe_action was executed instead "
                "(info['safe_action_executed']); warned once per episode",
                stacklevel=3,
            )
            self._warned_safe_action = True

        next_obs, env_reward, terminated, truncated, info = self.env.step(executed)
        flat_next = next_obs if codec is None else codec.flatten(next_obs)
        addon = transition_reward(self.addon_reward, obs, executed, flat_next, dtype=planner.dtype, device=planner.device)
        self.step_end(next_obs)
        self._check_roles(float(env_reward), addon, obs, executed, flat_next)
        effort, prior_effort = self._track_effort(executed, plan.prior_action)
        info = dict(info)
        info.update(
            incoming_action=None if action is None else np.asarray(action),
            prior_action=plan.prior_action,
            executed_action=executed,
            addon_reward=addon,
            basic_reward=float(env_reward),
            plan=plan,
            safe_action_executed=safe_used,
            inert=inert,
            control_cost_dominates=dominates,
            terminated_under_planning=bool(terminated),
            effort=effort,
            prior_effort=prior_effort,
        )
        self._steps += 1
        if terminated:
            self._falls += 1
        if terminated and self.warn_after is not None:  # every fall: a termination ends its episode
            tracked = self.planner.terminated is not None
            advice = termination_advice(self.planner.config, tracked, self._steps, self._falls, max(self._episodes, 1))
            warnings.warn(advice, ResidualMPPIWarning, stacklevel=2)
        if self.reward_mode == "env":
            out_reward: SupportsFloat = env_reward
        elif self.reward_mode == "addon":
            out_reward = addon
        else:
            out_reward = self.basic_weight * float(env_reward) + addon
        return next_obs, out_reward, terminated, truncated, info
