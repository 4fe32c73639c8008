"""Residual-MPPI (the paper's Algorithm 1) on tensors, batched over samples and observations.

The core knows nothing of Gymnasium: the action bounds are tensors ``low``/``high`` ``(m,)``,
the prior, the model and the rewards batched torch callables, and a model's state comes in as
``state=`` (a wrapper asks a stateful model for it). :class:`~residual_mppi_gym.planner.box.ResidualMPPI`
builds a :class:`ResidualMPPICore` from the env's action ``Box`` and adds NumPy I/O.

One call of :meth:`ResidualMPPICore.plan_batch`, for ``B`` observations at once:

1. **Nominal** (Alg. 1 l.1–3): ``û_t = argmax π(·|x_t)``, ``x_{t+1} = F(x_t, û_t)``.
2. **Sample** (l.5): ``ε ~ N(0, Σ)``, shape ``(T, B, K, m)``; sample 0 is the nominal
   when ``include_nominal``; ``u = clip(û + ε)`` and ``ε ← u − û``.
3. **Roll out and score** (l.6–8), looping over the horizon only, all ``B·K`` rows in one
   batch: ``S_k = Σ_t γ^t r(x_t, u_t, x_{t+1}) − λ Σ_t û_tᵀΣ⁻¹ε_t``. Each term of ``S_k`` is
   also summed on its own, for its spread over the samples (``info.score_spread``).
4. **Weight** (l.9–12): ``w = softmax((S − max S)/λ)`` over the best ``top_ratio`` share.
5. **Update** (l.13–14): ``Û ← Û + Σ_k w_k ε_k``.

Samples whose model state, observation or score is not finite get no weight; if a row
has none left, its nominal (the prior's own actions) is returned and ``info.fallback`` says so.

Options that leave those steps' order as it is (each off by default, docs/do_no_harm.md and
docs/real_time.md): steps 2–5 repeat ``iterations`` times around the last estimate, the first
time around the previous plan with ``warm_start`` (step 3's ``û`` is then the proposal's mean,
the importance correction); step 3 runs in blocks under ``deadline_ms``; a termination
predicate, the prior's critic and a model's disagreement change step 3's score and which
samples step 4 weights.
"""

from __future__ import annotations

import functools
import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Any, Concatenate, ParamSpec, Protocol, TypeVar, cast

import numpy as np
import numpy.typing as npt
import torch

from residual_mppi_gym.dynamics.base import as_stateful, state_is_observation
from residual_mppi_gym.errors import MissingComponentError, NonFiniteActionError, PriorError, ShapeError, SpaceMismatchError
from residual_mppi_gym.nn.scope import check_network_setting, resolve_precision
from residual_mppi_gym.nn.scope import precision as network_precision
from residual_mppi_gym.planner.config import MPPIConfig
from residual_mppi_gym.planner.objectives import Objective, ScoreTerm, build_objective, checked_predicate, with_critic
from residual_mppi_gym.planner.rollout import Rollout, Safety, gated_rows
from residual_mppi_gym.priors.base import PriorPolicy
from residual_mppi_gym.types import DynamicsFn, RewardFn, StatefulDynamics, TerminationFn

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


@dataclass(frozen=True)
class PlanDiagnostics:
    """Diagnostics of one plan for one observation (what a wrapper puts in ``info["plan"]``).

    Equality ignores ``planning_ms``: two plans are equal when they planned the same, however
    long it took (so seeded episodes compare equal, as ``check_env`` requires).

    Attributes:
        planning_ms: Wall-clock time of the planning call (ms).
        effective_sample_size: ``1/Σ_k w_k²``.
        best_score: ``max_k S_k`` (``-inf`` if no sample was valid).
        mean_score: Mean of ``S_k`` over valid samples.
        valid_fraction: Share of samples with finite states and scores.
        fallback: True when no sample was valid and the nominal (prior) action was returned.
        prior_action: ``(m,)`` the first nominal action.
        action: ``(m,)`` the first planned action.
        score_spread: ``{term: std}``, each term's standard deviation over the valid samples
            (see :class:`PlanInfo`), e.g. ``{"addon": 0.02, "log_prob": 3.1, "control_cost": 0.4}``:
            the term with the largest spread decides which sample wins.
        terminated_fraction: Share of the valid samples the termination predicate ends within
            the horizon (``None``: the planner does not track terminations).
        nominal_terminates: Whether the nominal (the prior's actions, rolled) is predicted to
            terminate within the horizon (``None``: not tracked).
        disagreement: The nominal rollout's largest model disagreement over the horizon
            (``None``: the model reports none; :class:`~residual_mppi_gym.dynamics.EnsembleDynamics` does).
        uncertain_fraction: Share of the samples masked for disagreement above
            ``MPPIConfig.uncertainty_threshold`` (``None``: no threshold).
        gated: Whether the nominal's own disagreement exceeded the threshold, so the plan is
            the nominal (the prior's action).
        below_prior_fraction: Share of the valid samples masked by ``value_margin`` (``None``: no margin).
        samples_used: How many of the ``K`` samples were scored (fewer under ``deadline_ms``; 0:
            the deadline passed before any, and the plan is the prior's).
        deadline_met: Whether the plan finished within ``deadline_ms`` (``None``: no deadline).
            Like ``planning_ms``, these two are left out of equality (they depend on the clock).
        precision: The precision the networks multiplied in (``MPPIConfig.precision``, ``"auto"``
            resolved; left out of equality, as it depends on the machine).
    """

    planning_ms: float = field(compare=False)
    effective_sample_size: float
    best_score: float
    mean_score: float
    valid_fraction: float
    fallback: bool
    prior_action: np.ndarray = field(compare=False)
    action: np.ndarray = field(compare=False)
    score_spread: dict[str, float] = field(default_factory=dict)
    terminated_fraction: float | None = None
    nominal_terminates: bool | None = None
    disagreement: float | None = None
    uncertain_fraction: float | None = None
    gated: bool = False
    below_prior_fraction: float | None = None
    samples_used: int = field(default=0, compare=False)
    deadline_met: bool | None = field(default=None, compare=False)
    precision: str = field(default="fp32", compare=False)

    def as_dict(self) -> dict[str, Any]:
        """A plain dict (e.g. for logging)."""
        return asdict(self)


@dataclass(frozen=True)
class PlanInfo:
    """Diagnostics of one planning call, one entry per observation in the batch.

    Attributes:
        planning_ms: Wall-clock time of the whole call (ms).
        effective_sample_size: ``(B,)`` ``1/Σ_k w_k²`` (1 = one sample took all weight).
        best_score: ``(B,)`` ``max_k S_k`` (``-inf`` if no sample was valid).
        mean_score: ``(B,)`` mean of ``S_k`` over valid samples.
        valid_fraction: ``(B,)`` share of samples with finite states and scores.
        fallback: ``(B,)`` True where no sample was valid and the nominal was returned.
        prior_action: ``(B, m)`` the first nominal action (the prior's action).
        action: ``(B, m)`` the first planned action.
        score_spread: ``{term: (B,) std}``: how much each term of the score ``S_k`` varies
            over the valid samples (population standard deviation; NaN where none is valid), for
            the terms the score has: ``"basic"`` ``Σ_t γ^t ω r`` (guided, full, valued),
            ``"addon"`` ``Σ_t γ^t r_R``, ``"log_prob"`` ``Σ_t γ^t ω′ log π(u_t|x_t)`` (residual,
            ``ω′ > 0``), ``"value"`` ``ω γ^T V(x_T)`` (valued) and ``"control_cost"``
            ``λ Σ_t û_tᵀΣ⁻¹ε_t`` (or its ``|ε|`` form; absent for ``control_cost="none"``).
            The weights are ``softmax(S/λ)``: a term whose spread is far above ``λ`` picks one
            sample alone, one far below ``λ`` barely moves the plan. With the do-no-harm
            options, ``"termination"`` (``−γ^t c`` at a predicted termination) and
            ``"uncertainty"`` (``−β Σ_t γ^t d_t``) too.
        terminated_fraction: ``(B,)`` share of the valid samples predicted to terminate within
            the horizon, or ``None`` (terminations not tracked: ``MPPIConfig.termination="ignore"``).
        nominal_terminates: ``(B,)`` whether the nominal is predicted to terminate, or ``None``.
        disagreement: ``(B,)`` the nominal rollout's largest model disagreement, or ``None``
            (the model has no ``step_with_disagreement``).
        uncertain_fraction: ``(B,)`` share of samples masked by ``uncertainty_threshold``, or ``None``.
        gated: ``(B,)`` rows whose nominal exceeded ``uncertainty_threshold``: their plan is the
            nominal (``None`` without a threshold).
        below_prior_fraction: ``(B,)`` share of the valid samples masked by ``value_margin``: their
            end state's value is below the nominal's by more than the margin (``None``: no margin).
        samples_used: Samples scored (``K``, or fewer under ``deadline_ms``; 0: none, the prior's plan).
        deadline_met: Whether the call finished within ``deadline_ms`` (``None``: no deadline).
        precision: The precision the networks multiplied in (``MPPIConfig.precision``, ``"auto"`` resolved).
    """

    planning_ms: float
    effective_sample_size: np.ndarray
    best_score: np.ndarray
    mean_score: np.ndarray
    valid_fraction: np.ndarray
    fallback: np.ndarray
    prior_action: np.ndarray
    action: np.ndarray
    score_spread: dict[str, np.ndarray] = field(default_factory=dict)
    terminated_fraction: np.ndarray | None = None
    nominal_terminates: np.ndarray | None = None
    disagreement: np.ndarray | None = None
    uncertain_fraction: np.ndarray | None = None
    gated: np.ndarray | None = None
    below_prior_fraction: np.ndarray | None = None
    samples_used: int = 0
    deadline_met: bool | None = None
    precision: str = "fp32"

    def row(self, index: int = 0) -> PlanDiagnostics:
        """The diagnostics of observation ``index``."""
        return PlanDiagnostics(
            planning_ms=self.planning_ms,
            effective_sample_size=float(self.effective_sample_size[index]),
            best_score=float(self.best_score[index]),
            mean_score=float(self.mean_score[index]),
            valid_fraction=float(self.valid_fraction[index]),
            fallback=bool(self.fallback[index]),
            prior_action=self.prior_action[index].copy(),
            action=self.action[index].copy(),
            score_spread={name: float(spread[index]) for name, spread in self.score_spread.items()},
            terminated_fraction=_entry(self.terminated_fraction, index, float),
            nominal_terminates=_entry(self.nominal_terminates, index, bool),
            disagreement=_entry(self.disagreement, index, float),
            uncertain_fraction=_entry(self.uncertain_fraction, index, float),
            gated=bool(_entry(self.gated, index, bool)),
            below_prior_fraction=_entry(self.below_prior_fraction, index, float),
            samples_used=self.samples_used,
            deadline_met=self.deadline_met,
            precision=self.precision,
        )


def _shares(samples: int, iterations: int) -> list[int]:
    """``samples`` split over ``iterations`` as evenly as possible, the larger shares first."""
    base, extra = divmod(samples, iterations)
    return [base + (i < extra) for i in range(iterations)]


def _entry(values: np.ndarray | None, index: int, kind: type[float] | type[bool]) -> Any:
    """``kind(values[index])``, or ``None`` for an absent diagnostic."""
    return None if values is None else kind(values[index])


class ResidualMPPICore:
    """The Residual-MPPI planner on tensors: bounds as tensors, states passed in, no Gymnasium.

    :class:`~residual_mppi_gym.planner.box.ResidualMPPI` is this planner built from an
    action ``Box``, with NumPy I/O; use this class to plan where there is no env (a fleet
    of batched models, a test on a linear system).

    Example:
        >>> import torch, gymnasium as gym
        >>> from residual_mppi_gym import MPPIConfig
        >>> from residual_mppi_gym.planner import ResidualMPPICore
        >>> from residual_mppi_gym.priors import TorchPrior
        >>> prior = TorchPrior(lambda x: torch.distributions.Normal(-0.5 * x, 0.3), action_space=gym.spaces.Box(-1.0, 1.0, (1,)))
        >>> planner = ResidualMPPICore(
        ...     prior,
        ...     dynamics=lambda x, u: x + 0.1 * u,
        ...     addon_reward=lambda x, u, x1: -((x1 - 1.0) ** 2).sum(-1),
        ...     low=torch.tensor([-1.0]),
        ...     high=torch.tensor([1.0]),
        ...     config=MPPIConfig(horizon=4, samples=256, noise_std=0.3, temperature=0.1, prior_weight=0.1),
        ... )
        >>> planner.plan_batch(torch.zeros(3, 1)).shape, planner.last_info.fallback.tolist()
        (torch.Size([3, 4, 1]), [False, False, False])

    Args:
        prior: The prior policy (``None`` only for ``objective="full"``); its action bounds
            are not checked here (:class:`~residual_mppi_gym.planner.box.ResidualMPPI` does).
        dynamics: ``f(obs, act) -> next_obs`` on ``(N, n), (N, m)``, or a
            :class:`~residual_mppi_gym.types.StatefulDynamics`.
        addon_reward: ``r_R(obs, act, next_obs) -> (N,)``.
        low: ``(m,)`` lower action bounds; samples and plans are clipped to them (``-inf`` allowed).
        high: ``(m,)`` upper action bounds (``inf`` allowed), ``high >= low``.
        config: Planning hyperparameters.
        basic_reward: ``r(obs, act, next_obs) -> (N,)``, needed by guided/full/valued.
        observation_size: ``n``, if known: observations of another size are refused.
        terminated: ``(obs, act, next_obs) -> (N,)`` bool, the env's termination as a batched
            predicate (e.g. Hopper leaving its healthy range), needed by
            ``MPPIConfig.termination`` ``"stop"``/``"mask"``; ignored with ``"ignore"``.

    Attributes:
        m: The action size.
        dynamics: The model, seen as a :class:`~residual_mppi_gym.types.StatefulDynamics`
            (a plain callable wrapped in :class:`~residual_mppi_gym.dynamics.ObservationDynamics`).
        last_info: The diagnostics of the last :meth:`plan_batch` (``None`` before the first).
    """

    def __init__(
        self,
        prior: PriorPolicy | None,
        dynamics: DynamicsFn | StatefulDynamics,
        addon_reward: RewardFn,
        low: Batch,
        high: Batch,
        config: MPPIConfig | None = None,
        basic_reward: RewardFn | None = None,
        observation_size: int | None = None,
        terminated: TerminationFn | None = None,
    ) -> None:
        self.config = config = checked_config(config)
        if prior is not None and not isinstance(prior, PriorPolicy):
            raise TypeError(
                f"prior must be a PriorPolicy (e.g. SB3Prior(model), TorchPrior(fn, ...)), got {type(prior).__name__}"
            )
        self.prior = prior
        self.dynamics: StatefulDynamics = as_stateful(dynamics)
        # A plain model's state is its observation: it rolls the observation rows themselves.
        self._state_is_observation = state_is_observation(self.dynamics)
        self.objective: Objective = build_objective(
            config.objective,
            addon_reward=addon_reward,
            prior=prior,
            basic_reward=basic_reward,
            prior_weight=config.prior_weight,
            basic_weight=config.basic_weight,
            value_weight=config.value_weight,
        )
        if config.value_margin is not None or config.value_floor is not None:
            self.objective = with_critic(self.objective, prior)
        self.terminated, self._disagreement_step = self._safety_components(config, terminated)
        self.device = torch.device(config.device)
        #: The precision the networks multiply in: ``config.precision``, with ``"auto"`` resolved for this device.
        self.precision = resolve_precision(config.precision, self.device)
        check_network_setting(self.precision, self.device, config.compile)
        self.dtype = cast(torch.dtype, config.dtype)  # MPPIConfig turns a dtype's name into the dtype
        factory: dict[str, Any] = {"device": self.device, "dtype": self.dtype}
        self._low, self._high = _bounds(low, high, factory)
        self.m = int(self._low.shape[0])
        noise_std = cast(tuple[float, ...], config.noise_std)  # MPPIConfig makes every noise_std a tuple
        if len(noise_std) not in (1, self.m):
            raise SpaceMismatchError(
                f"MPPIConfig.noise_std has {len(noise_std)} values; expected 1 or one per action dimension ({self.m})"
            )
        if observation_size is not None and (isinstance(observation_size, bool) or not isinstance(observation_size, int)):
            raise TypeError(f"observation_size must be an int or None, got {observation_size!r}")
        self.observation_size = observation_size
        if prior is not None:
            prior.to(self.device)
        sigma = torch.as_tensor(noise_std, **factory).expand(self.m).clone()
        self.noise_std = sigma
        self._sigma_inv = sigma.pow(-2)  # diagonal of Σ⁻¹
        self._discounts = [config.discount**t for t in range(config.horizon)]
        self._terminal_discount = config.discount**config.horizon
        self._generator = torch.Generator(device=self.device)
        # The step reward's terms, scored one by one (an Objective without terms is one, "reward").
        self._terms: tuple[ScoreTerm, ...] = self.objective.terms or (ScoreTerm("reward", self.objective.step_reward),)
        self._term_names = tuple(term.name for term in self._terms) + (
            ("log_prob",) * bool(self.objective.log_prob_weight)
            + ("value",) * (self.objective.terminal_value is not None)
            + ("control_cost",) * (config.control_cost != "none")
            + ("proposal",) * (config.control_cost == "none" and (config.warm_start or config.iterations > 1))
            + ("termination",) * (self.terminated is not None and config.termination_penalty > 0)
            + ("uncertainty",) * (self._disagreement_step is not None and config.uncertainty_penalty > 0)
        )
        self.reset(config.seed)
        self.last_info: PlanInfo | None = None
        self._block_seconds: float | None = None  # under deadline_ms: the last scored block's time, per full block
        self._previous: Tensor | None = None  # under warm_start: the last plan, (T, B, m)

    @property
    def low(self) -> Tensor:
        """``(m,)`` lower action bounds, in the planner's device and dtype."""
        return self._low

    @property
    def high(self) -> Tensor:
        """``(m,)`` upper action bounds, in the planner's device and dtype."""
        return self._high

    # -- public API ----------------------------------------------------------------------
    def reset(self, seed: int | None = None) -> None:
        """Reseed the planner's generator (``None``: a fresh seed from the OS)."""
        self._previous = None  # a new episode: no plan to warm-start from
        if seed is None:
            self._generator.seed()
        else:
            self._generator.manual_seed(int(seed))

    @in_config_precision
    @torch.inference_mode()
    def plan_batch(self, obs: Batch, *, state: Batch | None = None, first_action: Batch | None = None) -> Tensor:
        """Plan from ``B`` observations at once.

        Args:
            obs: ``(B, n)`` observations.
            state: Optional ``(B, d)`` model states; by default a stateful model's
                ``initial_state(obs)`` (a model whose state is the observation uses ``obs``).
                A wrapper passes the state its model read from the live env.
            first_action: Optional ``(B, m)`` actions replacing the nominal's first action.

        Returns:
            ``(B, T, m)`` updated action sequences ``Û``. Diagnostics are in :attr:`last_info`.
        """
        start = time.perf_counter()
        obs = self._as_batch(obs)
        batch = obs.shape[0]
        first = None if first_action is None else self._as_actions(first_action, batch)
        state_t, rolls_observations = self._start_state(obs, state)
        nominal, nominal_safety = self._nominal(obs, state_t, first)  # (T, B, m): lines 1-3
        mean, scored, outcome = self._warm_mean(nominal), 0, None
        for i, samples in enumerate(_shares(self.config.samples, self.config.iterations)):
            nominal_first = nominal if i == 0 and self.config.include_nominal else None
            actions, eps = self._sample(mean, samples, nominal_first)  # (T, B, K_i, m) each: line 5 and the bounds
            rollout = self._score_in_time(start, obs, state_t, rolls_observations, self._cost_offset(mean, nominal), actions, eps)
            if rollout is None:  # the deadline passed before any sample of this iteration was scored
                break
            weights, best, fallback, valid, to_nominal = self._weights(rollout, nominal_safety)  # lines 9-12
            mean = self._update(mean, nominal, weights, eps[:, :, : rollout.samples], to_nominal)  # lines 13-14
            scored += rollout.samples
            outcome = (rollout, valid, weights, best, fallback)
        if outcome is None:  # not even the first block: the prior's plan (not a warm start's mean)
            mean = nominal
        if self.config.warm_start:
            self._previous = mean
        sequence = mean.transpose(0, 1).contiguous()  # (B, T, m)
        if outcome is None:
            self.last_info = self._unscored_info(start, nominal)
            return sequence
        self.last_info = self._diagnostics(start, nominal, sequence, nominal_safety, scored, *outcome)
        return sequence

    # -- the steps of plan_batch (Algorithm 1), each on the whole batch -----------------------
    def _start_state(self, obs: Tensor, state: Batch | None) -> tuple[Tensor, bool]:
        """The ``(B, d)`` model states to roll from, and whether they are the observations themselves."""
        rolls_observations = state is None and self._state_is_observation
        if rolls_observations:
            state = obs
        elif state is None:
            state = self.dynamics.initial_state(obs, None)
        state_t = torch.as_tensor(state).to(device=self.device, dtype=self.dtype)
        if state_t.shape[0] != obs.shape[0]:
            raise ShapeError(f"state has {state_t.shape[0]} rows but {obs.shape[0]} observations were given")
        return state_t, rolls_observations

    def _sample(self, mean: Tensor, samples: int, nominal: Tensor | None) -> tuple[Tensor, Tensor]:
        """Algorithm 1 line 5 and the bounds: ``ε ~ N(0, Σ)`` around ``mean``, clipped to the action box.

        ``mean`` is the nominal (Algorithm 1), or under ``warm_start``/``iterations`` the
        proposal's mean. Sample 0 is ``nominal`` itself when given (``include_nominal``, first
        iteration); ``ε`` is recomputed after the clip so that ``actions = mean + ε`` exactly.

        Returns:
            ``(actions, eps)``, each ``(T, B, K_i, m)``.
        """
        horizon, batch, m = mean.shape
        eps = torch.randn((horizon, batch, samples, m), generator=self._generator, device=self.device, dtype=self.dtype)
        eps.mul_(self.noise_std)
        mean_b = mean.unsqueeze(2)  # (T, B, 1, m)
        if nominal is not None:
            eps[:, :, 0] = nominal - mean
        actions = torch.clamp(mean_b + eps, self._low, self._high)
        return actions, actions - mean_b

    def _warm_mean(self, nominal: Tensor) -> Tensor:
        """``(T, B, m)`` the first proposal's mean: the nominal, or (``warm_start``) the previous plan shifted by one step."""
        previous = self._previous
        if not self.config.warm_start or previous is None or previous.shape != nominal.shape:
            return nominal
        return torch.clamp(torch.cat([previous[1:], nominal[-1:]]), self._low, self._high)

    def _cost_offset(self, mean: Tensor, nominal: Tensor) -> Tensor | None:
        """``(T, B, m)`` the ``û`` of the score's ``λ Σ_t û_tᵀΣ⁻¹ε_t`` term, or ``None`` where the term is 0.

        The term is the importance correction from the proposal ``N(mean, Σ)`` to the target's base
        measure: ``N(0, Σ)`` for ``control_cost="quadratic"`` (``û = mean``: Algorithm 1's with
        ``mean`` the nominal), ``N(nominal, Σ)`` for ``"none"`` (``û = mean − nominal``: 0 unless
        warm-started or iterating); ``"abs"`` keeps the released code's ``|ε|`` form with ``û = mean``.
        """
        if self.config.control_cost != "none":
            return mean
        return None if mean is nominal else mean - nominal

    def _score(
        self, obs: Tensor, state: Tensor, rolls_observations: bool, offset: Tensor | None, actions: Tensor, eps: Tensor
    ) -> Rollout:
        """Algorithm 1 lines 6–8: roll all ``B·K`` sequences through the model, scoring as they go.

        The score of a sample is ``Σ_t γ^t (r_t + ω′·log π(u_t|x_t))``, plus the terminal value and
        minus the control cost when the objective and config have them. With terminations
        tracked, a sample earns nothing after the step it terminates (and pays ``γ^t c`` there);
        with a model that reports disagreement, ``β Σ_t γ^t d_t`` is subtracted.
        """
        horizon, batch, samples, m = actions.shape
        cfg = self.config
        rows = batch * samples
        x = obs.repeat_interleave(samples, dim=0)
        s = x if rolls_observations else state.repeat_interleave(samples, dim=0)
        score = torch.zeros(rows, device=self.device, dtype=self.dtype)
        parts = torch.zeros((len(self._term_names), rows), device=self.device, dtype=self.dtype)
        valid = torch.ones(rows, device=self.device, dtype=torch.bool)
        safety = Safety.start(rows, self.device, self.dtype, self.terminated is not None, self._disagreement_step is not None)
        terms, n_terms = self._terms, len(self._terms)
        prior_weight = self.objective.log_prob_weight
        for t in range(horizon):
            u = actions[t].reshape(rows, m)
            s, x_next, finite, disagreement = self._step(s, x, u)
            valid &= finite
            discount = self._discounts[t]
            alive = safety.alive_weight()  # None unless terminations are tracked: the step counts while alive
            reward = _term_reward(terms[0], x, u, x_next, alive)
            parts[0].add_(reward, alpha=discount)
            for i in range(1, n_terms):  # ω·r + r_R: summed as the objective's step_reward sums them
                term_reward = _term_reward(terms[i], x, u, x_next, alive)
                reward = reward + term_reward
                parts[i].add_(term_reward, alpha=discount)
            if prior_weight:
                log_prob = prior_weight * self._log_prob(obs, x, u, actions[0], first=t == 0)
                log_prob = log_prob if alive is None else log_prob * alive
                reward = reward + log_prob
                parts[n_terms].add_(log_prob, alpha=discount)
            score += discount * reward
            if self.terminated is not None:
                penalty = safety.terminate(self.terminated(x, u, x_next), discount * cfg.termination_penalty)
                if penalty is not None:
                    score -= penalty
                    parts[self._term_names.index("termination")] -= penalty
            if disagreement is not None:
                cost = safety.disagree(disagreement, discount * cfg.uncertainty_penalty, alive)
                if cost is not None:
                    score -= cost
                    parts[self._term_names.index("uncertainty")] -= cost
            x = x_next
        safety.finish(self.objective.critic, x)
        if self.objective.terminal_value is not None:
            value = self._terminal_discount * self.objective.terminal_value(x)
            alive = safety.alive_weight()
            value = value if alive is None else value * alive  # a terminated episode has no value left
            score += value
            parts[self._term_names.index("value")] = value
        if offset is not None:
            control_cost = self._control_cost(offset.unsqueeze(2), eps).reshape(rows)
            score -= control_cost
            parts[self._term_names.index("control_cost" if cfg.control_cost != "none" else "proposal")] = control_cost
        return Rollout(score, parts, valid, safety, samples)

    def _score_in_time(
        self,
        start: float,
        obs: Tensor,
        state: Tensor,
        rolls_observations: bool,
        offset: Tensor | None,
        actions: Tensor,
        eps: Tensor,
    ) -> Rollout | None:
        """:meth:`_score` on all samples, or, under ``deadline_ms``, on blocks of them while time remains.

        Returns:
            The rollout of the samples scored (the first ``K′ ≤ K``), or ``None`` when the
            deadline had passed before the first block (the nominal's own rollout used it up).
        """
        cfg = self.config
        if cfg.deadline_ms is None:
            return self._score(obs, state, rolls_observations, offset, actions, eps)
        budget = cfg.deadline_ms / 1e3
        blocks: list[Rollout] = []
        used, samples = 0, actions.shape[2]
        while used < samples:
            estimate = self._block_seconds if blocks or self._block_seconds is not None else 0.0
            if time.perf_counter() - start + (estimate or 0.0) > budget:
                break
            end = min(used + cfg.deadline_block, samples)
            began = time.perf_counter()
            blocks.append(self._score(obs, state, rolls_observations, offset, actions[:, :, used:end], eps[:, :, used:end]))
            self._block_seconds = (time.perf_counter() - began) * cfg.deadline_block / (end - used)
            used = end
        if not blocks:
            return None
        return blocks[0] if len(blocks) == 1 else Rollout.joined(blocks, obs.shape[0])

    def _weights(self, rollout: Rollout, nominal: Safety | None) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor]:
        """Algorithm 1 lines 9–12: softmax weights ``exp((S_k − max S)/λ)`` over the valid (and top-ratio) samples.

        Samples the do-no-harm options rule out (a termination under ``"mask"``, a disagreement
        above the threshold) get no weight; a row whose nominal is above the threshold gets none
        at all, so its plan is the nominal.

        Returns:
            ``(weights, best, fallback, valid, to_nominal)``: ``(B, K)`` weights (all 0 in a row with
            no valid sample), ``(B, 1)`` best scores, ``(B, 1)`` rows with no valid sample, ``(B, K)``
            valid samples with a finite score, ``(B, 1)`` rows whose plan is the nominal (no valid
            sample, or gated).
        """
        cfg = self.config
        samples = rollout.samples
        score = rollout.score.view(-1, samples)
        valid = rollout.valid.view(-1, samples) & torch.isfinite(score)
        keep = valid & rollout.safety.keep(cfg, samples, valid, nominal)
        masked = torch.where(keep, score, torch.full_like(score, -torch.inf))
        top_k = samples if cfg.top_ratio is None else max(1, math.ceil(cfg.top_ratio * samples))
        if top_k < samples:
            kth = torch.topk(masked, top_k, dim=1).values[:, -1:]
            masked = torch.where(masked >= kth, masked, torch.full_like(masked, -torch.inf))
        best = masked.max(dim=1, keepdim=True).values
        fallback = ~torch.isfinite(best)  # (B, 1): no valid sample
        weights = torch.softmax((masked - torch.where(fallback, 0.0, best)) / cfg.temperature, dim=1)
        weights = torch.where(fallback, 0.0, weights)
        to_nominal = fallback
        gated = gated_rows(cfg, nominal)
        if gated is not None:
            weights = torch.where(gated.unsqueeze(1), 0.0, weights)
            to_nominal = fallback | gated.unsqueeze(1)
        return weights, best, fallback, valid, to_nominal

    def _update(self, mean: Tensor, nominal: Tensor, weights: Tensor, eps: Tensor, to_nominal: Tensor) -> Tensor:
        """Algorithm 1 lines 13–14: ``Û = clip(M + Σ_k w_k ε_k)``, ``(T, B, m)``, ``M`` the proposal's mean.

        Rows in ``to_nominal`` (``(B, 1)``: no valid sample, or gated) get the nominal.
        """
        sequence = torch.clamp(mean + torch.einsum("bk,tbkm->tbm", weights, eps), self._low, self._high)
        if mean is nominal:  # their weights are 0: the nominal already
            return sequence
        return torch.where(to_nominal.view(1, -1, 1), nominal, sequence)

    def _diagnostics(
        self,
        start: float,
        nominal: Tensor,
        sequence: Tensor,
        nominal_safety: Safety | None,
        scored: int,
        rollout: Rollout,
        valid: Tensor,
        weights: Tensor,
        best: Tensor,
        fallback: Tensor,
    ) -> PlanInfo:
        """The call's :class:`PlanInfo`: the last iteration's rollout and weights, ``scored`` samples in all."""
        batch, samples = valid.shape
        score = rollout.score.view(batch, samples)
        n_valid = valid.sum(dim=1)
        mean_score = torch.where(valid, score, 0.0).sum(dim=1) / n_valid.clamp(min=1)
        spread = self._spread(rollout.parts.view(-1, batch, samples), valid, n_valid).cpu().numpy()  # (P, B)
        if self.device.type == "cuda":
            torch.cuda.synchronize(self.device)
        ess = (1.0 / weights.pow(2).sum(dim=1).clamp(min=1e-30)).where(~fallback[:, 0], 0.0)
        safety = rollout.safety
        share = n_valid.clamp(min=1).to(self.dtype)
        terminated_fraction = nominal_terminates = disagreement = uncertain_fraction = gated = None
        if safety.survived is not None:
            ended = (safety.survived.view(batch, samples) < len(self._discounts)) & valid
            terminated_fraction = (ended.sum(dim=1).to(self.dtype) / share).cpu().numpy()
        if nominal_safety is not None and nominal_safety.survived is not None:
            nominal_terminates = (nominal_safety.survived < len(self._discounts)).cpu().numpy()
        if nominal_safety is not None and nominal_safety.peak is not None:
            disagreement = nominal_safety.peak.cpu().numpy()
        threshold = self.config.uncertainty_threshold
        if threshold is not None and safety.peak is not None:
            uncertain = (safety.peak.view(batch, samples) > threshold) & valid
            uncertain_fraction = (uncertain.sum(dim=1).to(self.dtype) / share).cpu().numpy()
            nominal_gated = gated_rows(self.config, nominal_safety)
            gated = None if nominal_gated is None else nominal_gated.cpu().numpy()
        below_prior_fraction = None
        below = safety.below_prior(self.config, samples, nominal_safety)
        if below is not None:
            below_prior_fraction = ((below & valid).sum(dim=1).to(self.dtype) / share).cpu().numpy()
        return PlanInfo(
            planning_ms=(time.perf_counter() - start) * 1e3,
            effective_sample_size=ess.cpu().numpy(),
            best_score=best[:, 0].cpu().numpy(),
            mean_score=torch.where(n_valid > 0, mean_score, torch.nan).cpu().numpy(),
            valid_fraction=(n_valid.to(self.dtype) / samples).cpu().numpy(),
            fallback=fallback[:, 0].cpu().numpy(),
            prior_action=nominal[0].cpu().numpy(),
            action=sequence[:, 0].cpu().numpy(),
            score_spread=dict(zip(self._term_names, spread, strict=True)),
            terminated_fraction=terminated_fraction,
            nominal_terminates=nominal_terminates,
            disagreement=disagreement,
            uncertain_fraction=uncertain_fraction,
            gated=gated,
            below_prior_fraction=below_prior_fraction,
            samples_used=scored,
            deadline_met=self._deadline_met(start),
            precision=self.precision,
        )

    def _deadline_met(self, start: float) -> bool | None:
        """Whether the call that began at ``start`` is within ``deadline_ms`` now (``None``: no deadline)."""
        if self.config.deadline_ms is None:
            return None
        return (time.perf_counter() - start) * 1e3 <= self.config.deadline_ms

    def _unscored_info(self, start: float, nominal: Tensor) -> PlanInfo:
        """The :class:`PlanInfo` of a call whose deadline passed before any sample was scored: the nominal was returned."""
        batch = nominal.shape[1]
        first = nominal[0].cpu().numpy()
        return PlanInfo(
            planning_ms=(time.perf_counter() - start) * 1e3,
            effective_sample_size=np.zeros(batch),
            best_score=np.full(batch, -np.inf),
            mean_score=np.full(batch, np.nan),
            valid_fraction=np.zeros(batch),
            fallback=np.ones(batch, dtype=bool),
            prior_action=first,
            action=first.copy(),
            score_spread={name: np.full(batch, np.nan) for name in self._term_names},
            samples_used=0,
            deadline_met=self._deadline_met(start),
            precision=self.precision,
        )

    @staticmethod
    def _spread(parts: Tensor, valid: Tensor, n_valid: Tensor) -> Tensor:
        """``(P, B)`` population std over the valid samples of ``(P, B, K)`` score terms (NaN: none valid)."""
        count = n_valid.clamp(min=1).to(parts.dtype)
        mean = torch.where(valid, parts, 0.0).sum(dim=-1, keepdim=True) / count.unsqueeze(-1)
        deviation = torch.where(valid, parts - mean, 0.0)
        std = (deviation.pow(2).sum(dim=-1) / count).sqrt()
        return torch.where(n_valid > 0, std, torch.nan)

    # -- steps of the algorithm ----------------------------------------------------------
    def _nominal(self, obs: Tensor, state: Tensor, first_action: Tensor | None) -> tuple[Tensor, Safety | None]:
        """Algorithm 1 lines 1–3: ``(T, B, m)`` prior modes rolled through the model.

        With terminations tracked or a model that reports disagreement, the nominal's last
        action is rolled too, and its :class:`Safety` (survival, peak disagreement) comes back
        beside it; else ``None``.
        """
        horizon = self.config.horizon
        prior = self.prior
        batch = obs.shape[0]
        track = self.terminated is not None or self._disagreement_step is not None or self.objective.critic is not None
        safety = Safety.start(batch, self.device, self.dtype, self.terminated is not None, self._disagreement_step is not None)
        if not self.objective.prior_nominal or prior is None:  # build_objective gives a prior nominal only with a prior
            zero = torch.zeros((horizon, batch, self.m), device=self.device, dtype=self.dtype)
            nominal = torch.clamp(zero, self._low, self._high)
            if first_action is not None:
                nominal[0] = torch.clamp(first_action, self._low, self._high)
            if track:
                x, s = obs, state
                for t in range(horizon):
                    s, x = self._track(safety, s, x, nominal[t])
                safety.finish(self.objective.critic, x)
            return nominal, safety if track else None
        actions: list[Tensor] = []
        x, s = obs, state
        for t in range(horizon):
            if t == 0 and first_action is not None:
                u = first_action
            else:
                u = prior.mode(x)
                if u.shape != (batch, self.m):
                    raise ShapeError(f"prior.mode returned shape {tuple(u.shape)}, expected {(batch, self.m)}")
                u = u.to(self.dtype)
                finite = torch.isfinite(u).all(dim=-1)
                if not bool(finite.all()):
                    if t == 0:
                        raise self._prior_error(obs, u, finite)
                    # At a model-predicted state the nominal holds its previous action (those samples are
                    # still scored; the executed first action comes from the real observation).
                    u = torch.where(finite.unsqueeze(-1), u, actions[-1])
            u = torch.clamp(u.to(self.dtype), self._low, self._high)
            actions.append(u)
            if track:
                s, x = self._track(safety, s, x, u)
            elif t < horizon - 1:
                s, x, _, _ = self._step(s, x, u)
        if track:
            safety.finish(self.objective.critic, x)
        return torch.stack(actions), safety if track else None

    def _track(self, safety: Safety, s: Tensor, x: Tensor, u: Tensor) -> tuple[Tensor, Tensor]:
        """One nominal step with its termination and disagreement recorded in ``safety``."""
        s, x_next, _, disagreement = self._step(s, x, u)
        alive = safety.alive_weight()
        if self.terminated is not None:
            safety.terminate(self.terminated(x, u, x_next), 0.0)
        if disagreement is not None:
            safety.disagree(disagreement, 0.0, alive)
        return s, x_next

    @staticmethod
    def _prior_error(obs: Tensor, action: Tensor, finite: Tensor) -> PriorError:
        """A :class:`PriorError` naming the observation rows whose prior mode is not finite."""
        rows = torch.nonzero(~finite).flatten().tolist()
        first = rows[0]
        shown = rows[:10] + (["..."] if len(rows) > 10 else [])
        return PriorError(
            f"the prior's action (its mode) is not finite for observation row(s) {shown} of {obs.shape[0]}: "
            f"row {first} observation {obs[first].cpu().numpy()} gave {action[first].cpu().numpy()}. The observation is "
            "finite, so the prior itself is broken (NaN/inf weights, or normalisation statistics with zero variance). "
            "Nothing was executed; to execute a stated safe action instead, pass safe_action= to the wrapper or policy"
        )

    def _log_prob(self, obs: Tensor, x: Tensor, u: Tensor, first_actions: Tensor, first: bool) -> Tensor:
        """``log π(u_t|x_t)`` for all rows, ``(B·K,)``; at ``t = 0`` one prior forward per observation."""
        prior = self.prior
        if prior is None:  # build_objective gives a log π weight only with a prior
            raise MissingComponentError("the log π term of the residual objective needs a prior")
        if first:
            lp = prior.log_prob_shared(obs, first_actions)
            expected: tuple[int, ...] = tuple(first_actions.shape[:2])
        else:
            lp = prior.log_prob(x, u)
            expected = (x.shape[0],)
        if lp.shape != expected:
            raise ShapeError(f"prior log-prob returned shape {tuple(lp.shape)}, expected {expected}")
        return lp.reshape(-1)

    def _step(self, s: Tensor, x: Tensor, u: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor | None]:
        """One model step; rows that turn non-finite keep their previous state and are flagged.

        Args:
            s: ``(N, d)`` model states (the observations for a model whose state is the observation).
            x: ``(N, n)`` observations of ``s``.
            u: ``(N, m)`` actions.

        Returns:
            ``(N, d)`` next states, ``(N, n)`` next observations, ``(N,)`` whether each row stayed
            finite, and ``(N,)`` the model's disagreement (``None`` for a model without
            ``step_with_disagreement``; a non-finite one counts as infinite).
        """
        disagreement = None
        if self._disagreement_step is None:
            s_next = self.dynamics.step(s, u)
        else:
            s_next, disagreement = self._disagreement_step(s, u)
            disagreement = torch.nan_to_num(disagreement.to(self.dtype), nan=torch.inf)
        x_next = self.dynamics.observe(s_next)
        if x_next.shape != x.shape:
            raise ShapeError(
                f"the dynamics model returned observations of shape {tuple(x_next.shape)}; expected {tuple(x.shape)} "
                "(N rows × the env's observation size)"
            )
        finite = torch.isfinite(x_next).all(dim=-1)
        if self._state_is_observation:  # one tensor: s_next is x_next
            x_next = torch.where(finite.unsqueeze(-1), x_next, x)
            return x_next, x_next, finite, disagreement
        finite &= torch.isfinite(s_next.reshape(s_next.shape[0], -1)).all(dim=-1)
        s_next = torch.where(finite.view(-1, *([1] * (s_next.dim() - 1))), s_next, s)
        x_next = torch.where(finite.unsqueeze(-1), x_next, x)
        return s_next, x_next, finite, disagreement

    def _safety_components(
        self, config: MPPIConfig, terminated: TerminationFn | None
    ) -> tuple[TerminationFn | None, Callable[[Tensor, Tensor], tuple[Tensor, Tensor]] | None]:
        """The checked termination predicate (``None`` unless tracked) and the model's disagreement step, if any.

        Raises:
            MissingComponentError: a termination mode without a predicate, or an uncertainty
                option with a model that reports no disagreement.
        """
        if terminated is not None and not callable(terminated):
            raise TypeError(f"terminated must be callable (obs, action, next_obs) -> (N,) bool, got {type(terminated).__name__}")
        if config.termination != "ignore" and terminated is None and not config.do_no_harm:  # do_no_harm: an env that never ends
            raise MissingComponentError(
                f"MPPIConfig.termination={config.termination!r} needs the env's termination as a batched predicate: "
                "pass terminated=(obs, action, next_obs) -> (N,) bool (e.g. the task preset's)"
            )
        step = getattr(self.dynamics, "step_with_disagreement", None)
        if (config.uncertainty_penalty or config.uncertainty_threshold is not None) and not callable(step):
            raise MissingComponentError(
                "MPPIConfig.uncertainty_penalty/uncertainty_threshold read the model's disagreement; "
                f"{type(self.dynamics).__name__} has no step_with_disagreement (use an EnsembleDynamics)"
            )
        predicate = None if config.termination == "ignore" or terminated is None else checked_predicate(terminated)
        return predicate, step if callable(step) else None

    def _control_cost(self, offset: Tensor, eps: Tensor) -> Tensor:
        """``λ Σ_t û_tᵀΣ⁻¹ε_t`` (``control_cost="abs"``: its ``|ε|`` variant), ``(B, K)``; ``offset``: ``û``, ``(T, B, 1, m)``."""
        noise = eps.abs() if self.config.control_cost == "abs" else eps
        return self.config.temperature * torch.einsum("tbkm,tbkm->bk", (offset * self._sigma_inv).expand_as(noise), noise)

    # -- conversions -----------------------------------------------------------------------
    def _as_batch(self, obs: Batch, single: bool = False) -> Tensor:
        """``(B, n)`` (or, with ``single``, ``(n,)``) finite observations -> a ``(B, n)`` tensor of the planner's."""
        obs_t = torch.as_tensor(np.asarray(obs) if not isinstance(obs, torch.Tensor) else obs)
        obs_t = obs_t.to(device=self.device, dtype=self.dtype)
        if single:
            if obs_t.dim() != 1:
                raise ShapeError(f"plan() takes one observation of shape (n,), got {tuple(obs_t.shape)}; use plan_batch")
            obs_t = obs_t.unsqueeze(0)
        if obs_t.dim() != 2:
            raise ShapeError(f"observations must have shape (B, n), got {tuple(obs_t.shape)}")
        if self.observation_size is not None and obs_t.shape[1] != self.observation_size:
            raise SpaceMismatchError(
                f"observations have shape {tuple(obs_t.shape[1:])}, the observation space {(self.observation_size,)}"
            )
        if not torch.isfinite(obs_t).all():
            raise ValueError("the observation given to the planner contains NaN or inf")
        return obs_t

    def _as_actions(self, action: Batch, batch: int) -> Tensor:
        """``batch`` finite actions (any shape of ``batch·m`` values) -> a ``(batch, m)`` tensor of the planner's."""
        act = torch.as_tensor(np.asarray(action) if not isinstance(action, torch.Tensor) else action)
        act = act.to(device=self.device, dtype=self.dtype).reshape(batch, -1)
        if act.shape[1] != self.m:
            raise SpaceMismatchError(f"first_action has {act.shape[1]} dimensions, the action space {self.m}")
        if not bool(torch.isfinite(act).all()):
            raise NonFiniteActionError(
                f"first_action (the incoming action that becomes the nominal's first) is not finite: {act.cpu().numpy()}"
            )
        return act


def _term_reward(term: ScoreTerm, x: Tensor, u: Tensor, x_next: Tensor, alive: Tensor | None = None) -> Tensor:
    """One step's ``(N,)`` reward of one score term, weighted (and times ``alive`` where terminations are tracked)."""
    reward = term.reward(x, u, x_next)
    reward = reward if term.weight is None else term.weight * reward
    return reward if alive is None else reward * alive


def _bounds(low: Batch, high: Batch, factory: dict[str, Any]) -> tuple[Tensor, Tensor]:
    """Validated ``(m,)`` action bounds as tensors of the planner's device and dtype."""
    low_t = torch.as_tensor(np.asarray(low) if not isinstance(low, torch.Tensor) else low).to(**factory)
    high_t = torch.as_tensor(np.asarray(high) if not isinstance(high, torch.Tensor) else high).to(**factory)
    if low_t.dim() != 1 or high_t.shape != low_t.shape or low_t.shape[0] == 0:
        raise SpaceMismatchError(
            f"the action bounds must be 1-D (m,) of one shape, got low {tuple(low_t.shape)} and high {tuple(high_t.shape)}"
        )
    if bool(torch.isnan(low_t).any() | torch.isnan(high_t).any()) or not bool((low_t <= high_t).all()):
        raise ValueError(f"the action bounds must satisfy low <= high (no NaN), got low={low_t.tolist()}, high={high_t.tolist()}")
    return low_t, high_t
