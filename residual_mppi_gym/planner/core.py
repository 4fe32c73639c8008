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

import math
import time
from typing import Any, cast

import torch

from residual_mppi_gym.dynamics.base import as_stateful, state_is_observation
from residual_mppi_gym.errors import ShapeError, SpaceMismatchError
from residual_mppi_gym.nn.scope import check_network_setting, resolve_precision
from residual_mppi_gym.planner.config import MPPIConfig
from residual_mppi_gym.planner.diagnostics import Outcome, PlanInfo, plan_info
from residual_mppi_gym.planner.inputs import (
    Batch,
    action_bounds,
    action_rows,
    checked_config,
    in_config_precision,
    observation_rows,
)
from residual_mppi_gym.planner.objectives import Objective, build_objective, with_critic
from residual_mppi_gym.planner.rollout import Rollout, Safety, gated_rows
from residual_mppi_gym.planner.scoring import Scorer, safety_components
from residual_mppi_gym.priors.base import PriorPolicy
from residual_mppi_gym.types import DynamicsFn, RewardFn, StatefulDynamics, TerminationFn

Tensor = torch.Tensor

#: Under ``deadline_ms``, a plan that skipped its first block on the predicted block time alone (the time so far
#: was within the deadline) multiplies that prediction by this, so a block timed in a busy moment stops keeping
#: later plans on the prior's: about 10 skipped plans halve it, then a block is timed again.
BLOCK_ESTIMATE_DECAY = 0.93


def _shares(samples: int, iterations: int) -> list[int]:
    """``samples`` split over ``iterations`` as evenly as possible, the larger shares first."""
    base, extra = divmod(samples, iterations)
    return [base + (i < extra) for i in range(iterations)]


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
        scorer: The passes through the model (:class:`~residual_mppi_gym.planner.scoring.Scorer`).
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
        self.terminated, disagreement_step = safety_components(self.dynamics, config, terminated)
        self.device = torch.device(config.device)
        #: The precision the networks multiply in: ``config.precision``, with ``"auto"`` resolved for this device.
        self.precision = resolve_precision(config.precision, self.device)
        check_network_setting(self.precision, self.device, config.compile)
        self.dtype = cast(torch.dtype, config.dtype)  # MPPIConfig turns a dtype's name into the dtype
        self._factory: dict[str, Any] = {"device": self.device, "dtype": self.dtype}
        self._low, self._high = action_bounds(low, high, self._factory)
        self.m = int(self._low.shape[0])
        self.noise_std = self._noise_std(config)
        if observation_size is not None and (isinstance(observation_size, bool) or not isinstance(observation_size, int)):
            raise TypeError(f"observation_size must be an int or None, got {observation_size!r}")
        self.observation_size = observation_size
        if prior is not None:
            prior.to(self.device)
        self._generator = torch.Generator(device=self.device)
        #: The two passes through the model (the nominal, the scored samples) and the score's terms.
        self.scorer = Scorer(
            config, self.dynamics, self._state_is_observation, self.objective, prior, self.terminated,
            disagreement_step, self._low, self._high, self.noise_std,
        )  # fmt: skip
        self.reset(config.seed)
        self.last_info: PlanInfo | None = None
        self._block_seconds: float | None = None  # under deadline_ms: the last scored block's time, per full block
        self._previous: Tensor | None = None  # under warm_start: the last plan, (T, B, m)

    def _noise_std(self, config: MPPIConfig) -> Tensor:
        """``(m,)`` the sampling noise's standard deviations (``Σ = diag(noise_std²)``), one per action dimension."""
        noise_std = cast(tuple[float, ...], config.noise_std)  # MPPIConfig makes every noise_std a tuple
        if len(noise_std) not in (1, self.m):
            raise SpaceMismatchError(
                f"MPPIConfig.noise_std has {len(noise_std)} values; expected 1 or one per action dimension ({self.m})"
            )
        return torch.as_tensor(noise_std, **self._factory).expand(self.m).clone()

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
        """Plan from ``B`` observations at once: Algorithm 1's steps, each a method below.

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
        first = None if first_action is None else self._as_actions(first_action, obs.shape[0])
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
            outcome = Outcome(rollout, valid, weights, best, fallback)
        if outcome is None:  # not even the first block: the prior's plan (not a warm start's mean)
            mean = nominal
        if self.config.warm_start:
            self._previous = mean
        sequence = mean.transpose(0, 1).contiguous()  # (B, T, m)
        names, precision = self.scorer.term_names, self.precision  # diagnose: the last iteration's outcome
        self.last_info = plan_info(self.config, start, nominal, sequence, nominal_safety, scored, outcome, names, precision)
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

    def _nominal(self, obs: Tensor, state: Tensor, first_action: Tensor | None) -> tuple[Tensor, Safety | None]:
        """Algorithm 1 lines 1–3: ``(T, B, m)`` prior modes rolled through the model (:meth:`Scorer.nominal`)."""
        return self.scorer.nominal(obs, state, first_action)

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
        """Algorithm 1 lines 6–8: roll all ``B·K`` sequences through the model, scoring as they go (:meth:`Scorer.score`)."""
        return self.scorer.score(obs, state, rolls_observations, offset, actions, eps)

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
            elapsed = time.perf_counter() - start
            if elapsed + (self._block_seconds or 0.0) > budget:
                if not blocks and elapsed <= budget and self._block_seconds is not None:
                    # Skipped on the prediction alone: let it fade, or one slow block (a busy moment) would keep
                    # every later plan on the prior's, since a skipped plan measures no block.
                    self._block_seconds *= BLOCK_ESTIMATE_DECAY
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

    # -- conversions -----------------------------------------------------------------------
    def _as_batch(self, obs: Batch, single: bool = False) -> Tensor:
        """``(B, n)`` (or, with ``single``, ``(n,)``) finite observations -> a ``(B, n)`` tensor of the planner's."""
        return observation_rows(obs, self._factory, self.observation_size, single=single)

    def _as_actions(self, action: Batch, batch: int) -> Tensor:
        """``batch`` finite actions (any shape of ``batch·m`` values) -> a ``(batch, m)`` tensor of the planner's."""
        return action_rows(action, batch, self.m, self._factory)
