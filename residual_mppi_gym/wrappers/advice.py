"""What :class:`~residual_mppi_gym.wrappers.ResidualMPPIWrapper`'s diagnostics flag and the warnings' texts.

Each check reads one plan's :class:`~residual_mppi_gym.planner.PlanDiagnostics` (or the episode's running
sums); each ``*_advice`` says what happened, with the numbers, and what to change.
"""

from __future__ import annotations

import numpy as np

from residual_mppi_gym.planner.config import MPPIConfig
from residual_mppi_gym.planner.diagnostics import PlanDiagnostics

#: A plan is inert when one sample took (nearly) all the weight, an effective sample size below this, ...
INERT_ESS = 1.05
#: ... and no dimension of its first action moved from the nominal's by more than this share of σ.
INERT_TOLERANCE = 1e-3


def is_inert(plan: PlanDiagnostics, noise_std: np.ndarray) -> bool:
    """Whether a plan kept the nominal's (the prior's) first action although the add-on varied.

    True when one sample took all the weight (``effective_sample_size < INERT_ESS``), the
    planned first action lies within ``INERT_TOLERANCE·σ`` of the nominal's in every dimension (so
    that sample was the nominal, or one whose first action is the nominal's), and the add-on's
    spread over the samples (``plan.score_spread["addon"]``) is not 0: the add-on had something to
    say and the plan did not follow it. A low effective sample size alone is not inert: the
    paper's MuJoCo rows execute the best of ``K`` samples (ESS ≈ 1) and change the actions a lot.
    A fallback plan (no valid sample) is not inert (it has its own flag, ``plan.fallback``).
    """
    addon_spread = plan.score_spread.get("addon", plan.score_spread.get("reward", 0.0))
    if plan.fallback or not addon_spread > 0 or not plan.effective_sample_size < INERT_ESS:
        return False
    return bool(np.all(np.abs(plan.action - plan.prior_action) <= INERT_TOLERANCE * noise_std))


def control_cost_dominates(plan: PlanDiagnostics) -> bool:
    """Whether the control cost's spread over the samples exceeds all the other score terms' spreads combined."""
    spread = plan.score_spread
    cost = spread.get("control_cost", 0.0)
    others = sum(value for name, value in spread.items() if name != "control_cost")
    return bool(cost > others)  # False when NaN (no valid sample)


def _spreads(plan: PlanDiagnostics) -> str:
    return ", ".join(f"{name} {value:.3g}" for name, value in plan.score_spread.items())


def inert_advice(plan: PlanDiagnostics, config: MPPIConfig, steps: int) -> str:
    """The inert warning's text: what happened, the score spreads against λ, what to change."""
    spread = plan.score_spread
    addon = spread.get("addon", spread.get("reward", 0.0))
    others = {name: value for name, value in spread.items() if name not in ("addon", "reward")}
    largest = max(others, key=lambda name: others[name], default=None)
    text = (
        f"the Residual-MPPI plan kept the prior's action for {steps} steps in a row: the customization does nothing "
        f"(effective sample size {plan.effective_sample_size:.3f} of {config.samples}). Spread of each score term over "
        f"the samples: {_spreads(plan)}; temperature λ = {config.temperature:.3g}. "
    )
    if largest == "log_prob" and others["log_prob"] > addon:
        text += (
            f"The prior's log-likelihood ω′·log π (spread {others['log_prob']:.3g}) outweighs the add-on's spread "
            f"({addon:.3g}), so the unperturbed sample always wins: lower prior_weight ω′ (now {config.prior_weight:.3g}) "
            f"towards ~{config.prior_weight * addon / others['log_prob']:.2g} (where the two spreads are equal) or lower "
            "noise_std σ, and set temperature λ near the add-on's spread. "
        )
    elif largest == "control_cost" and others["control_cost"] > addon:
        text += "The control cost outweighs the add-on: use control_cost='none', lower temperature λ or raise noise_std σ. "
    else:
        text += (
            f"The add-on's spread ({addon:.3g}) is too small to move the plan: set temperature λ near it "
            "(weights are exp(S/λ)), or raise noise_std σ so that samples differ more. "
        )
    return text + "See docs/quickstart.md, 'Diagnostics'. Warned once per episode; info['inert'] flags each such step"


def control_cost_advice(plan: PlanDiagnostics, config: MPPIConfig, steps: int) -> str:
    """The control-cost warning's text."""
    term = (
        "λ·Σ_t û_tᵀΣ⁻¹ε_t, the implicit action cost (λ/2)·uᵀΣ⁻¹u that pulls plans towards zero action"
        if config.control_cost == "quadratic"
        else "λ·Σ_t û_tᵀΣ⁻¹|ε_t|, which favours small perturbations where the prior's action is large"
    )
    return (
        f"for {steps} steps in a row the control cost (control_cost={config.control_cost!r}: {term}) varied more over "
        f"the samples than all other score terms together, so it, not the add-on, decides the plan. Spreads: "
        f"{_spreads(plan)}. Use control_cost='none' "
        "(the default: the plan then changes only where the add-on asks it to), or lower temperature λ or raise "
        "noise_std σ (in exp(S/λ) the control cost weighs ûᵀΣ⁻¹ε whatever λ, and less as σ grows, while the other "
        "terms weigh their spread/λ). See docs/quickstart.md, 'Diagnostics'. Warned once per episode; "
        "info['control_cost_dominates'] flags each such step"
    )


#: The model is outside its data when the nominal's disagreement exceeds this many times the
#: ensemble's own disagreement on its training data (``EnsembleDynamics.in_data_disagreement``).
OUTSIDE_DATA_FACTOR = 3.0


def outside_data_advice(plan: PlanDiagnostics, config: MPPIConfig, in_data: float | None) -> str | None:
    """The outside-the-data warning's text, or ``None`` when the model is trusted where it plans.

    Warned when the nominal's own rollout exceeds ``MPPIConfig.uncertainty_threshold`` (the plan
    was gated to the prior's action), or, without a threshold, exceeds
    :data:`OUTSIDE_DATA_FACTOR` times the model's disagreement on its training data.
    """
    if plan.disagreement is None:
        return None
    if plan.gated:
        reason = f"above uncertainty_threshold={config.uncertainty_threshold:.3g}: this step executed the prior's action"
    elif in_data is not None and in_data > 0 and plan.disagreement > OUTSIDE_DATA_FACTOR * in_data:
        reason = (
            f"{plan.disagreement / in_data:.1f}× its disagreement on its training data ({in_data:.3g}); "
            "set MPPIConfig.uncertainty_threshold to execute the prior's action there"
        )
    else:
        return None
    return (
        f"the dynamics model's members disagree about the prior's own plan (disagreement {plan.disagreement:.3g}, "
        f"{reason}). The model is outside what it was trained on: its ranking of the samples is not to be trusted. "
        "Collect data where the customized policy goes and retrain (docs/do_no_harm.md). Warned once per episode; "
        "info['plan'].disagreement has every step's"
    )


def termination_advice(config: MPPIConfig, tracked: bool, step: int, falls: int, episodes: int) -> str:
    """The warning's text when an episode ends by termination (a fall) while the planner acts.

    Each fall's text differs (its step, the wrapper's count), so Python's default warning filter, which shows a
    message once per place, shows every fall.
    """
    if tracked:
        how = f"the planner already scores terminations (termination={config.termination!r})"
    else:
        how = (
            "the planner does not see terminations: pass terminated=(obs, action, next_obs) -> (N,) bool and "
            "MPPIConfig(do_no_harm=True) (or termination='mask')"
        )
    return (
        f"the episode ended by termination (terminated=True) at step {step} while Residual-MPPI planned (fall {falls} in "
        f"{episodes} episode{'s' if episodes != 1 else ''} of this wrapper): compare with the prior alone on the same "
        f"seeds before trusting the customization; {how}. See docs/do_no_harm.md. Warned at every fall; "
        "info['terminated_under_planning'] flags the step"
    )


#: The executed actions' effort ``Σ‖u‖²`` over the prior's own ``Σ‖ū‖²`` at the same states above which the
#: wrapper warns (after ``warn_after`` planned steps): the issue's measured first guess spent ~270× the prior's.
EFFORT_FACTOR = 10.0


def effort_exceeds(effort: float, prior_effort: float) -> bool:
    """Whether ``effort`` (``Σ‖u‖²`` executed) is over :data:`EFFORT_FACTOR` times the prior's (``Σ‖ū‖²``)."""
    return bool(effort > EFFORT_FACTOR * max(prior_effort, 1e-12))


def effort_advice(effort: float, prior_effort: float, config: MPPIConfig, steps: int) -> str:
    """The effort warning's text: the two sums, their ratio, what to change."""
    return (
        f"over the episode's first {steps} planned steps the executed actions cost {effort / max(prior_effort, 1e-12):.3g}× "
        f"the prior's own control effort at the same states (Σ‖u‖² {effort:.3g} against Σ‖ū‖² {prior_effort:.3g}): "
        "the customization may buy its add-on with large actions. Compare the add-on's gain with that cost; to "
        f"spend less, lower noise_std σ (now {np.ravel(config.noise_std)[0]:.3g}) or raise prior_weight ω′ (now "
        f"{config.prior_weight:.3g}; docs/quickstart.md's ρ recipe), or put the cost in the add-on. Warned once per "
        "episode; info['effort'] and info['prior_effort'] have every step's"
    )
