"""Rolling action sequences through the model: the nominal (Algorithm 1 lines 1–3) and the scored samples (6–8).

:class:`Scorer` holds what a rollout needs — the model, the prior, the objective's score terms, the discounts,
the do-no-harm predicate and the model's disagreement step — and does the two passes
:meth:`~residual_mppi_gym.planner.core.ResidualMPPICore.plan_batch` makes through the model:
:meth:`Scorer.nominal`, the prior's modes rolled, and :meth:`Scorer.score`, all ``B·K`` sampled sequences in
one model call per step, each term of the score summed on its own beside the total. Both loop over the
horizon only. :func:`safety_components` checks, once, what the do-no-harm options need.
"""

from __future__ import annotations

from collections.abc import Callable

import torch

from residual_mppi_gym.errors import MissingComponentError, PriorError, ShapeError
from residual_mppi_gym.planner.config import MPPIConfig
from residual_mppi_gym.planner.objectives import Objective, ScoreTerm, checked_predicate
from residual_mppi_gym.planner.rollout import Rollout, Safety
from residual_mppi_gym.priors.base import PriorPolicy
from residual_mppi_gym.types import StatefulDynamics, TerminationFn

Tensor = torch.Tensor
DisagreementStep = Callable[[Tensor, Tensor], tuple[Tensor, Tensor]]
"""A model's ``step_with_disagreement(state, action) -> (next_state, disagreement)``."""


def safety_components(
    dynamics: StatefulDynamics, config: MPPIConfig, terminated: TerminationFn | None
) -> tuple[TerminationFn | None, DisagreementStep | None]:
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
    step = getattr(dynamics, "step_with_disagreement", None)
    if (config.uncertainty_penalty or config.uncertainty_threshold is not None) and not callable(step):
        raise MissingComponentError(
            "MPPIConfig.uncertainty_penalty/uncertainty_threshold read the model's disagreement; "
            f"{type(dynamics).__name__} has no step_with_disagreement (use an EnsembleDynamics)"
        )
    predicate = None if config.termination == "ignore" or terminated is None else checked_predicate(terminated)
    return predicate, step if callable(step) else None


def term_names(
    objective: Objective, terms: tuple[ScoreTerm, ...], config: MPPIConfig, terminations: bool, disagreement: bool
) -> tuple[str, ...]:
    """The names of the score's parts, in the order :meth:`Scorer.score` sums them (``Rollout.parts``' rows)."""
    return tuple(term.name for term in terms) + (
        ("log_prob",) * bool(objective.log_prob_weight)
        + ("value",) * (objective.terminal_value is not None)
        + ("control_cost",) * (config.control_cost != "none")
        + ("proposal",) * (config.control_cost == "none" and (config.warm_start or config.iterations > 1))
        + ("termination",) * (terminations and config.termination_penalty > 0)
        + ("uncertainty",) * (disagreement and config.uncertainty_penalty > 0)
    )


class Scorer:
    """The planner's two passes through the model, for its config, model, prior and objective.

    Args:
        config: The planning hyperparameters.
        dynamics: The model.
        state_is_observation: Whether the model's state is its observation (one tensor rolls).
        objective: What a sample scores.
        prior: The prior (``None`` only for an objective without a prior nominal or ``log π`` term).
        terminated: The checked termination predicate, or ``None`` (terminations not tracked).
        disagreement_step: The model's ``step_with_disagreement``, or ``None``.
        low: ``(m,)`` lower action bounds. high: ``(m,)`` upper ones.
        noise_std: ``(m,)`` the sampling noise's standard deviations (``Σ``'s diagonal, square-rooted).

    Attributes:
        terms: The step reward's terms, scored one by one (an objective without terms is one, ``"reward"``).
        term_names: The names of ``Rollout.parts``' rows (:func:`term_names`).
        discounts: ``γ^t`` for ``t < T``; terminal_discount: ``γ^T``.
    """

    def __init__(
        self,
        config: MPPIConfig,
        dynamics: StatefulDynamics,
        state_is_observation: bool,
        objective: Objective,
        prior: PriorPolicy | None,
        terminated: TerminationFn | None,
        disagreement_step: DisagreementStep | None,
        low: Tensor,
        high: Tensor,
        noise_std: Tensor,
    ) -> None:
        self.config, self.dynamics, self.state_is_observation = config, dynamics, state_is_observation
        self.objective, self.prior, self.terminated, self.disagreement_step = objective, prior, terminated, disagreement_step
        self.low, self.high, self.m = low, high, int(low.shape[0])
        self.device, self.dtype = low.device, low.dtype
        self.sigma_inv = noise_std.pow(-2)  # diagonal of Σ⁻¹
        self.discounts = [config.discount**t for t in range(config.horizon)]
        self.terminal_discount = config.discount**config.horizon
        self.terms: tuple[ScoreTerm, ...] = objective.terms or (ScoreTerm("reward", objective.step_reward),)
        self.term_names = term_names(objective, self.terms, config, terminated is not None, disagreement_step is not None)

    def _safety(self, rows: int) -> Safety:
        return Safety.start(rows, self.device, self.dtype, self.terminated is not None, self.disagreement_step is not None)

    # -- the nominal: Algorithm 1 lines 1–3 ----------------------------------------------------
    def nominal(self, obs: Tensor, state: Tensor, first_action: Tensor | None) -> tuple[Tensor, Safety | None]:
        """Algorithm 1 lines 1–3: ``(T, B, m)`` prior modes rolled through the model.

        With terminations tracked, a model that reports disagreement or a critic to read, the
        nominal's last action is rolled too, and its :class:`Safety` (survival, peak disagreement,
        end value) comes back beside it; else ``None``.
        """
        track = self.terminated is not None or self.disagreement_step is not None or self.objective.critic is not None
        safety = self._safety(obs.shape[0])
        if not self.objective.prior_nominal or self.prior is None:  # build_objective gives a prior nominal only with a prior
            nominal = self._zero_nominal(obs.shape[0], first_action)
            if track:
                x, s = obs, state
                for t in range(self.config.horizon):
                    s, x = self._track(safety, s, x, nominal[t])
                safety.finish(self.objective.critic, x)
            return nominal, safety if track else None
        return self._prior_nominal(self.prior, obs, state, first_action, safety if track else None)

    def _zero_nominal(self, batch: int, first_action: Tensor | None) -> Tensor:
        """``(T, B, m)`` zeros clipped to the bounds (``first_action`` first): the nominal of an objective without a prior."""
        zero = torch.zeros((self.config.horizon, batch, self.m), device=self.device, dtype=self.dtype)
        nominal = torch.clamp(zero, self.low, self.high)
        if first_action is not None:
            nominal[0] = torch.clamp(first_action, self.low, self.high)
        return nominal

    def _prior_nominal(
        self, prior: PriorPolicy, obs: Tensor, state: Tensor, first_action: Tensor | None, safety: Safety | None
    ) -> tuple[Tensor, Safety | None]:
        """``(T, B, m)`` the prior's modes rolled through the model (``first_action`` first), tracked in ``safety``."""
        horizon = self.config.horizon
        actions: list[Tensor] = []
        x, s = obs, state
        for t in range(horizon):
            u = first_action if t == 0 and first_action is not None else self._prior_mode(prior, obs, x, t, actions)
            u = torch.clamp(u.to(self.dtype), self.low, self.high)
            actions.append(u)
            if safety is not None:
                s, x = self._track(safety, s, x, u)
            elif t < horizon - 1:
                s, x, _, _ = self.step(s, x, u)
        if safety is not None:
            safety.finish(self.objective.critic, x)
        return torch.stack(actions), safety

    def _prior_mode(self, prior: PriorPolicy, obs: Tensor, x: Tensor, t: int, previous: list[Tensor]) -> Tensor:
        """``(B, m)`` the prior's mode at ``x`` (step ``t``); at a predicted state a non-finite one holds the previous action."""
        batch = x.shape[0]
        u = prior.mode(x)
        if u.shape != (batch, self.m):
            raise ShapeError(f"prior.mode returned shape {tuple(u.shape)}, expected {(batch, self.m)}")
        u = u.to(self.dtype)
        finite = torch.isfinite(u).all(dim=-1)
        if not bool(finite.all()):
            if t == 0:
                raise prior_error(obs, u, finite)
            # At a model-predicted state the nominal holds its previous action (those samples are
            # still scored; the executed first action comes from the real observation).
            u = torch.where(finite.unsqueeze(-1), u, previous[-1])
        return u

    def _track(self, safety: Safety, s: Tensor, x: Tensor, u: Tensor) -> tuple[Tensor, Tensor]:
        """One nominal step with its termination and disagreement recorded in ``safety``."""
        s, x_next, _, disagreement = self.step(s, x, u)
        alive = safety.alive_weight()
        if self.terminated is not None:
            safety.terminate(self.terminated(x, u, x_next), 0.0)
        if disagreement is not None:
            safety.disagree(disagreement, 0.0, alive)
        return s, x_next

    # -- the samples: Algorithm 1 lines 6–8 ----------------------------------------------------
    def score(
        self, obs: Tensor, state: Tensor, rolls_observations: bool, offset: Tensor | None, actions: Tensor, eps: Tensor
    ) -> Rollout:
        """Algorithm 1 lines 6–8: roll all ``B·K`` sequences ``actions`` ``(T, B, K, m)`` through the model, scoring as they go.

        The score of a sample is ``Σ_t γ^t (r_t + ω′·log π(u_t|x_t))``, plus the terminal value and
        minus the control cost (``offset``: its ``û``, ``(T, B, m)``, or ``None``) when the objective
        and config have them. With terminations tracked, a sample earns nothing after the step it
        terminates (and pays ``γ^t c`` there); with a model that reports disagreement, ``β Σ_t γ^t d_t``
        is subtracted.
        """
        horizon, batch, samples, m = actions.shape
        rows = batch * samples
        x = obs.repeat_interleave(samples, dim=0)
        s = x if rolls_observations else state.repeat_interleave(samples, dim=0)
        score = torch.zeros(rows, device=self.device, dtype=self.dtype)
        parts = torch.zeros((len(self.term_names), rows), device=self.device, dtype=self.dtype)
        valid = torch.ones(rows, device=self.device, dtype=torch.bool)
        safety = self._safety(rows)
        for t in range(horizon):
            u = actions[t].reshape(rows, m)
            s, x_next, finite, disagreement = self.step(s, x, u)
            valid &= finite
            self._score_step(score, parts, safety, t, obs, x, u, x_next, actions[0], disagreement)
            x = x_next
        safety.finish(self.objective.critic, x)
        self._score_end(score, parts, safety, x, offset, eps)
        return Rollout(score, parts, valid, safety, samples)

    def _score_step(
        self,
        score: Tensor,
        parts: Tensor,
        safety: Safety,
        t: int,
        obs: Tensor,
        x: Tensor,
        u: Tensor,
        x_next: Tensor,
        first_actions: Tensor,
        disagreement: Tensor | None,
    ) -> None:
        """Line 8 at step ``t``, in place: ``score += γ^t (r_t + ω′ log π)``, each term into its row of ``parts``."""
        discount = self.discounts[t]
        alive = safety.alive_weight()  # None unless terminations are tracked: the step counts while alive
        reward = _term_reward(self.terms[0], x, u, x_next, alive)
        parts[0].add_(reward, alpha=discount)
        for i in range(1, len(self.terms)):  # ω·r + r_R: summed as the objective's step_reward sums them
            term_reward = _term_reward(self.terms[i], x, u, x_next, alive)
            reward = reward + term_reward
            parts[i].add_(term_reward, alpha=discount)
        prior_weight = self.objective.log_prob_weight
        if prior_weight:
            log_prob = prior_weight * self.log_prob(obs, x, u, first_actions, first=t == 0)
            log_prob = log_prob if alive is None else log_prob * alive
            reward = reward + log_prob
            parts[len(self.terms)].add_(log_prob, alpha=discount)
        score += discount * reward
        self._safety_costs(score, parts, safety, discount, x, u, x_next, disagreement, alive)

    def _safety_costs(
        self,
        score: Tensor,
        parts: Tensor,
        safety: Safety,
        discount: float,
        x: Tensor,
        u: Tensor,
        x_next: Tensor,
        disagreement: Tensor | None,
        alive: Tensor | None,
    ) -> None:
        """The do-no-harm costs of one step, in place: ``γ^t c`` at a termination, ``β γ^t d_t`` for disagreement."""
        cfg = self.config
        if self.terminated is not None:
            penalty = safety.terminate(self.terminated(x, u, x_next), discount * cfg.termination_penalty)
            if penalty is not None:
                score -= penalty
                parts[self.term_names.index("termination")] -= penalty
        if disagreement is not None:
            cost = safety.disagree(disagreement, discount * cfg.uncertainty_penalty, alive)
            if cost is not None:
                score -= cost
                parts[self.term_names.index("uncertainty")] -= cost

    def _score_end(self, score: Tensor, parts: Tensor, safety: Safety, x: Tensor, offset: Tensor | None, eps: Tensor) -> None:
        """The score's terms at the end, in place: ``+ ω γ^T V(x_T)`` (while alive) and ``− λ Σ_t û_tᵀΣ⁻¹ε_t``."""
        if self.objective.terminal_value is not None:
            value = self.terminal_discount * self.objective.terminal_value(x)
            alive = safety.alive_weight()
            value = value if alive is None else value * alive  # a terminated episode has no value left
            score += value
            parts[self.term_names.index("value")] = value
        if offset is not None:
            control_cost = self.control_cost(offset.unsqueeze(2), eps).reshape(score.shape[0])
            score -= control_cost
            parts[self.term_names.index("control_cost" if self.config.control_cost != "none" else "proposal")] = control_cost

    # -- the pieces of a step --------------------------------------------------------------------
    def step(self, s: Tensor, x: Tensor, u: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor | None]:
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
        if self.disagreement_step is None:
            s_next = self.dynamics.step(s, u)
        else:
            s_next, disagreement = self.disagreement_step(s, u)
            disagreement = torch.nan_to_num(disagreement.to(self.dtype), nan=torch.inf)
        x_next = self.dynamics.observe(s_next)
        if x_next.shape != x.shape:
            raise ShapeError(
                f"the dynamics model returned observations of shape {tuple(x_next.shape)}; expected {tuple(x.shape)} "
                "(N rows × the env's observation size)"
            )
        finite = torch.isfinite(x_next).all(dim=-1)
        if self.state_is_observation:  # one tensor: s_next is x_next
            x_next = torch.where(finite.unsqueeze(-1), x_next, x)
            return x_next, x_next, finite, disagreement
        finite &= torch.isfinite(s_next.reshape(s_next.shape[0], -1)).all(dim=-1)
        s_next = torch.where(finite.view(-1, *([1] * (s_next.dim() - 1))), s_next, s)
        x_next = torch.where(finite.unsqueeze(-1), x_next, x)
        return s_next, x_next, finite, disagreement

    def log_prob(self, obs: Tensor, x: Tensor, u: Tensor, first_actions: Tensor, first: bool) -> Tensor:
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

    def control_cost(self, offset: Tensor, eps: Tensor) -> Tensor:
        """``λ Σ_t û_tᵀΣ⁻¹ε_t`` (``control_cost="abs"``: its ``|ε|`` variant), ``(B, K)``; ``offset``: ``û``, ``(T, B, 1, m)``."""
        noise = eps.abs() if self.config.control_cost == "abs" else eps
        return self.config.temperature * torch.einsum("tbkm,tbkm->bk", (offset * self.sigma_inv).expand_as(noise), noise)


def _term_reward(term: ScoreTerm, x: Tensor, u: Tensor, x_next: Tensor, alive: Tensor | None = None) -> Tensor:
    """One step's ``(N,)`` reward of one score term, weighted (and times ``alive`` where terminations are tracked)."""
    reward = term.reward(x, u, x_next)
    reward = reward if term.weight is None else term.weight * reward
    return reward if alive is None else reward * alive


def prior_error(obs: Tensor, action: Tensor, finite: Tensor) -> PriorError:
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
