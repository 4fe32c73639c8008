"""What the planner tracks along its sampled rollouts: scores, validity, and the do-no-harm state.

:class:`Rollout` is one scoring pass over ``B·K`` sampled sequences (or, under ``deadline_ms``, its
blocks joined); :class:`Safety` is what the do-no-harm options read along it — which rollouts the
termination predicate ended and when, the model's largest disagreement, the prior's critic at the end
— and which samples they leave weight (docs/do_no_harm.md). The planner
(:class:`~residual_mppi_gym.planner.core.ResidualMPPICore`, through :class:`~residual_mppi_gym.planner.scoring.Scorer`)
fills both; :func:`safety_diagnostics` is what its ``PlanInfo`` reports of them.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import NamedTuple, TypedDict

import numpy as np
import torch

from residual_mppi_gym.planner.config import MPPIConfig

Tensor = torch.Tensor


@dataclass
class Safety:
    """What the do-no-harm options track along ``N`` rollouts (each ``None`` when not tracked).

    Attributes:
        alive: ``(N,)`` not yet terminated.
        survived: ``(N,)`` steps survived (the horizon for a rollout that never terminates).
        peak: ``(N,)`` the largest model disagreement while alive.
        end_value: ``(N,)`` the prior's critic at the rollout's end (0 if it terminated), for ``value_margin``.
    """

    alive: Tensor | None
    survived: Tensor | None
    peak: Tensor | None
    dtype: torch.dtype
    end_value: Tensor | None = None

    @classmethod
    def start(cls, rows: int, device: torch.device, dtype: torch.dtype, terminations: bool, disagreement: bool) -> Safety:
        """Nothing terminated yet, no disagreement seen."""
        alive = torch.ones(rows, device=device, dtype=torch.bool) if terminations else None
        survived = torch.zeros(rows, device=device, dtype=torch.int64) if terminations else None
        peak = torch.zeros(rows, device=device, dtype=dtype) if disagreement else None
        return cls(alive, survived, peak, dtype)

    def alive_weight(self) -> Tensor | None:
        """``(N,)`` 1 for rollouts still alive, 0 for those that terminated (``None``: not tracked)."""
        return None if self.alive is None else self.alive.to(self.dtype)

    def terminate(self, done: Tensor, penalty: float) -> Tensor | None:
        """Record this step's terminations; return the ``(N,)`` penalty they cost (``None`` for 0)."""
        assert self.alive is not None and self.survived is not None
        ended = done & self.alive
        self.alive &= ~ended
        self.survived += self.alive
        return penalty * ended.to(self.dtype) if penalty else None

    def disagree(self, disagreement: Tensor, weight: float, alive: Tensor | None) -> Tensor | None:
        """Record this step's disagreement (while alive); return its ``(N,)`` cost ``weight·d`` (``None`` for 0)."""
        assert self.peak is not None
        counted = disagreement if alive is None else disagreement * alive
        torch.maximum(self.peak, counted, out=self.peak)
        return weight * counted if weight else None

    def finish(self, critic: Callable[[Tensor], Tensor] | None, x: Tensor) -> None:
        """Record the critic's value of the rollouts' last observations ``x`` (0 where they terminated)."""
        if critic is not None:
            value = critic(x)
            self.end_value = value if self.alive is None else torch.where(self.alive, value, 0.0)

    def keep(self, config: MPPIConfig, samples: int, valid: Tensor, nominal: Safety | None = None) -> Tensor:
        """``(B, K)`` samples the options leave weight.

        The longest survivors (``"mask"``), disagreement ≤ ``τ``, and an end value within
        ``value_margin`` of the nominal's (``nominal``: the nominal's own rollout).
        """
        keep = torch.ones_like(valid)
        below = self.below_prior(config, samples, nominal)
        if below is not None:
            keep &= ~below
        if config.termination == "mask" and self.survived is not None:
            survived = self.survived.view(-1, samples)
            longest = torch.where(valid, survived, -1).max(dim=1, keepdim=True).values
            keep &= survived >= longest
        if config.uncertainty_threshold is not None and self.peak is not None:
            keep &= self.peak.view(-1, samples) <= config.uncertainty_threshold
        return keep

    def below_prior(self, config: MPPIConfig, samples: int, nominal: Safety | None) -> Tensor | None:
        """``(B, K)`` samples whose end value breaks ``value_margin`` or ``value_floor`` (``None``: neither is set).

        Below the margin: more than ``value_margin·|V|`` under the nominal's end value. Below the
        floor: under ``value_floor``, or, where the nominal itself ends under it, under the nominal's.
        """
        if self.end_value is None or nominal is None or nominal.end_value is None:
            return None
        if config.value_margin is None and config.value_floor is None:
            return None
        reference = nominal.end_value  # (B,)
        lowest = torch.full_like(reference, -torch.inf)
        if config.value_margin is not None:
            lowest = reference - config.value_margin * reference.abs()
        if config.value_floor is not None:
            lowest = torch.maximum(lowest, torch.clamp(reference, max=config.value_floor))
        return self.end_value.view(-1, samples) < lowest.unsqueeze(1)


class Rollout(NamedTuple):
    """The scored samples of one plan, ``B·K`` rows.

    Attributes:
        score: ``(B·K,)`` scores.
        parts: ``(P, B·K)`` each term's discounted sum (row ``i`` is ``_term_names[i]``).
        valid: ``(B·K,)`` whether every model step stayed finite.
        safety: Terminations and disagreement along the rollouts.
    """

    score: Tensor
    parts: Tensor
    valid: Tensor
    safety: Safety
    samples: int

    @staticmethod
    def joined(blocks: list[Rollout], batch: int) -> Rollout:
        """The rollouts of consecutive sample blocks as one, rows ``b·K′ + k`` (``K′`` their samples together)."""

        def cat(tensors: list[Tensor]) -> Tensor:  # (..., B·K_i) -> (..., B·ΣK_i), sample-major within each row
            lead = tensors[0].shape[:-1]
            return torch.cat([t.reshape(*lead, batch, -1) for t in tensors], dim=-1).reshape(*lead, -1)

        def cat_optional(values: list[Tensor | None]) -> Tensor | None:
            present = [v for v in values if v is not None]
            return cat(present) if len(present) == len(values) else None

        safeties = [block.safety for block in blocks]
        safety = Safety(
            cat_optional([s.alive for s in safeties]),
            cat_optional([s.survived for s in safeties]),
            cat_optional([s.peak for s in safeties]),
            safeties[0].dtype,
            cat_optional([s.end_value for s in safeties]),
        )
        return Rollout(
            cat([b.score for b in blocks]),
            cat([b.parts for b in blocks]),
            cat([b.valid for b in blocks]),
            safety,
            sum(b.samples for b in blocks),
        )


def gated_rows(config: MPPIConfig, nominal: Safety | None) -> Tensor | None:
    """``(B,)`` rows whose nominal's disagreement exceeds ``uncertainty_threshold`` (``None``: no threshold or no reading)."""
    if config.uncertainty_threshold is None or nominal is None or nominal.peak is None:
        return None
    return nominal.peak > config.uncertainty_threshold


class SafetyDiagnostics(TypedDict):
    """What a :class:`~residual_mppi_gym.planner.core.PlanInfo` reports of the do-no-harm state, ``(B,)`` each or ``None``."""

    terminated_fraction: np.ndarray | None
    nominal_terminates: np.ndarray | None
    disagreement: np.ndarray | None
    uncertain_fraction: np.ndarray | None
    gated: np.ndarray | None
    below_prior_fraction: np.ndarray | None


def safety_diagnostics(
    config: MPPIConfig, horizon: int, rollout: Rollout, nominal: Safety | None, valid: Tensor
) -> SafetyDiagnostics:
    """The do-no-harm fields of a plan's ``PlanInfo``, from the last iteration's ``rollout`` and its ``(B, K)`` ``valid`` samples.

    Each fraction is a share of the valid samples; a field is ``None`` where the planner does not track it.
    """
    batch, samples = valid.shape
    safety = rollout.safety
    share = valid.sum(dim=1).clamp(min=1).to(safety.dtype)

    def fraction(rows: Tensor) -> np.ndarray:
        counted: np.ndarray = ((rows & valid).sum(dim=1).to(safety.dtype) / share).cpu().numpy()
        return counted

    found = SafetyDiagnostics(
        terminated_fraction=None,
        nominal_terminates=None,
        disagreement=None,
        uncertain_fraction=None,
        gated=None,
        below_prior_fraction=None,
    )
    if safety.survived is not None:
        found["terminated_fraction"] = fraction(safety.survived.view(batch, samples) < horizon)
    if nominal is not None and nominal.survived is not None:
        found["nominal_terminates"] = (nominal.survived < horizon).cpu().numpy()
    if nominal is not None and nominal.peak is not None:
        found["disagreement"] = nominal.peak.cpu().numpy()
    threshold = config.uncertainty_threshold
    if threshold is not None and safety.peak is not None:
        found["uncertain_fraction"] = fraction(safety.peak.view(batch, samples) > threshold)
        nominal_gated = gated_rows(config, nominal)
        found["gated"] = None if nominal_gated is None else nominal_gated.cpu().numpy()
    below = safety.below_prior(config, samples, nominal)
    if below is not None:
        found["below_prior_fraction"] = fraction(below)
    return found
