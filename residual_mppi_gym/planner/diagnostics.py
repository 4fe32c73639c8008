"""What a plan reports: :class:`PlanInfo` (one entry per observation) and :class:`PlanDiagnostics` (one row of it).

The last step of :meth:`~residual_mppi_gym.planner.core.ResidualMPPICore.plan_batch` ("diagnose"):
:func:`plan_info` reads the last iteration's :class:`Outcome` (its rollout and weights) into a
:class:`PlanInfo`, :func:`unscored_info` is the record of a plan whose deadline passed before any
sample was scored. A wrapper puts ``PlanInfo.row(i)`` in ``info["plan"]``.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field
from typing import Any, NamedTuple

import numpy as np
import torch

from residual_mppi_gym.planner.config import MPPIConfig
from residual_mppi_gym.planner.rollout import Rollout, Safety, safety_diagnostics

Tensor = torch.Tensor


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


def _entry(values: np.ndarray | None, index: int, kind: type[float] | type[bool]) -> Any:
    """``kind(values[index])``, or ``None`` for an absent diagnostic."""
    return None if values is None else kind(values[index])


class Outcome(NamedTuple):
    """What the last iteration of a plan leaves for its diagnostics (the names of ``ResidualMPPICore._weights``' results)."""

    rollout: Rollout
    valid: Tensor
    weights: Tensor
    best: Tensor
    fallback: Tensor


def plan_info(
    config: MPPIConfig,
    start: float,
    nominal: Tensor,
    sequence: Tensor,
    nominal_safety: Safety | None,
    scored: int,
    outcome: Outcome | None,
    term_names: tuple[str, ...],
    precision: str,
) -> PlanInfo:
    """The :class:`PlanInfo` of a call that began at ``start``: the last iteration's ``outcome``, ``scored`` samples in all.

    Args:
        config: The planning hyperparameters.
        start: ``time.perf_counter()`` at the call's start.
        nominal: ``(T, B, m)`` the nominal.
        sequence: ``(B, T, m)`` the plan.
        nominal_safety: The nominal's own do-no-harm state (``None``: not tracked).
        scored: How many samples were scored, over every iteration.
        outcome: ``None`` when the deadline passed before any sample was scored (:func:`unscored_info`).
        term_names: The names of the rollout's ``parts`` rows.
        precision: The precision the networks multiplied in, resolved.
    """
    if outcome is None:
        return unscored_info(config, start, nominal, term_names, precision)
    rollout, valid, weights, best, fallback = outcome
    batch, samples = valid.shape
    score = rollout.score.view(batch, samples)
    n_valid = valid.sum(dim=1)
    mean_score = torch.where(valid, score, 0.0).sum(dim=1) / n_valid.clamp(min=1)
    spread = score_spread(rollout.parts.view(-1, batch, samples), valid, n_valid).cpu().numpy()  # (P, B)
    if nominal.device.type == "cuda":
        torch.cuda.synchronize(nominal.device)
    ess = (1.0 / weights.pow(2).sum(dim=1).clamp(min=1e-30)).where(~fallback[:, 0], 0.0)
    safety = safety_diagnostics(config, config.horizon, rollout, nominal_safety, valid)
    return PlanInfo(
        planning_ms=(time.perf_counter() - start) * 1e3,
        effective_sample_size=ess.cpu().numpy(),
        best_score=best[:, 0].cpu().numpy(),
        mean_score=torch.where(n_valid > 0, mean_score, torch.nan).cpu().numpy(),
        valid_fraction=(n_valid.to(nominal.dtype) / samples).cpu().numpy(),
        fallback=fallback[:, 0].cpu().numpy(),
        prior_action=nominal[0].cpu().numpy(),
        action=sequence[:, 0].cpu().numpy(),
        score_spread=dict(zip(term_names, spread, strict=True)),
        **safety,
        samples_used=scored,
        deadline_met=deadline_met(config, start),
        precision=precision,
    )


def unscored_info(config: MPPIConfig, start: float, nominal: Tensor, term_names: tuple[str, ...], precision: str) -> PlanInfo:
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
        score_spread={name: np.full(batch, np.nan) for name in term_names},
        samples_used=0,
        deadline_met=deadline_met(config, start),
        precision=precision,
    )


def deadline_met(config: MPPIConfig, start: float) -> bool | None:
    """Whether a call that began at ``start`` is within ``deadline_ms`` now (``None``: no deadline)."""
    if config.deadline_ms is None:
        return None
    return (time.perf_counter() - start) * 1e3 <= config.deadline_ms


def score_spread(parts: Tensor, valid: Tensor, n_valid: Tensor) -> Tensor:
    """``(P, B)`` population std over the valid samples of ``(P, B, K)`` score terms (NaN: none valid)."""
    count = n_valid.clamp(min=1).to(parts.dtype)
    mean = torch.where(valid, parts, 0.0).sum(dim=-1, keepdim=True) / count.unsqueeze(-1)
    deviation = torch.where(valid, parts - mean, 0.0)
    std = (deviation.pow(2).sum(dim=-1) / count).sqrt()
    return torch.where(n_valid > 0, std, torch.nan)


def non_finite_advice(plan: PlanDiagnostics, when: str, once: str = "once per episode") -> str | None:
    """The warning's text when some samples' rollouts or scores were not finite, or ``None`` when all were.

    A sample is valid when the model's states and every score term stayed finite (``plan.valid_fraction``); an
    invalid one gets no weight, and with none left the plan is the prior's action (``plan.fallback``). Either way
    the customization acts on fewer samples than asked for, or not at all, and nothing else shows it.

    Args:
        plan: The plan's diagnostics (one row).
        when: Where it happened, as the text's opening (``"at step 3 of this episode"``).
        once: How often the caller warns (``"once per episode"``).
    """
    if not plan.valid_fraction < 1.0:  # all valid (a NaN fraction is not a plan's)
        return None
    share = 1.0 - plan.valid_fraction
    outcome = "no sample was left, so the plan is the prior's action (plan.fallback)" if plan.fallback else "they got no weight"
    return (
        f"{when} {share:.0%} of the planned samples had a non-finite rollout or score (the "
        f"dynamics model or a reward returned NaN or inf): {outcome}. Check the model (its file, its inputs' scale) "
        f"and the rewards on the states it predicts. Warned {once}; the plan's valid_fraction has every step's share "
        "of valid samples"
    )
