"""A search space centred on the problem's own score spreads: ``tune_config(..., search_space="auto")``.

The decades-wide default ranges (:class:`~residual_mppi_gym.tuning.SearchSpace`: ``λ`` over 7 decades, ``ω′`` over
9) hold every preset's row, but a few trials rarely land near a new problem's. Two ratios place a row
(docs/quickstart.md, *Choosing σ, λ, ω′*): ``λ/s_R``, the temperature against the add-on's spread over the samples,
and ``ρ = ω′·s_π/s_R``, the prior's say against the add-on's (``s_π``: the spread of ``log π``). The presets'
measured rows lie at ``λ/s_R`` of 0.003–1 and ``ρ`` of 0.01–10. So :func:`measure_spreads` plans a few steps of
the first tuning episode with the base configuration and takes the median spreads, and :func:`spread_space` sets

* ``λ ∈ s_R × LAMBDA_RATIO`` and ``ω′ ∈ (s_R / s_π) × RHO`` (``s_π`` per unit ``ω′``);
* ``σ`` as the default (a share of the action box);

and :func:`spread_scaled` makes the base configuration's own spread-scaled row, the search's second trial: ``λ``
and ``ω′`` set from the spreads at :data:`SCALED_LAMBDA_RATIO` and :data:`SCALED_RHO` (``MPPIConfig()`` with
automatic scaling), so the search starts from a row set by the recipe as well as from the base itself.
"""

from __future__ import annotations

import dataclasses
import math
import warnings
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np

from residual_mppi_gym.errors import ResidualMPPIWarning
from residual_mppi_gym.eval.episodes import run_episode
from residual_mppi_gym.planner.config import MPPIConfig
from residual_mppi_gym.tuning.objective import Problem
from residual_mppi_gym.tuning.space import SearchSpace

#: ``λ / s_R`` searched (log-uniform).
LAMBDA_RATIO = (1e-3, 3.0)
#: ``ρ = ω′·s_π / s_R`` searched (log-uniform).
RHO = (3e-3, 30.0)
#: Planned steps of the first tuning episode whose spreads are measured.
SPREAD_STEPS = 20
#: The spread-scaled row's ``λ / s_R``: docs/quickstart.md's "a smooth average of the best few percent" (0.05–1).
SCALED_LAMBDA_RATIO = 0.3
#: The spread-scaled row's ``ρ = ω′·s_π / s_R``: docs/quickstart.md's "both count" (0.1–1).
SCALED_RHO = 0.25


@dataclass(frozen=True)
class Spreads:
    """The median score spreads of a few planned steps (``PlanDiagnostics.score_spread``).

    Attributes:
        addon: ``s_R``, the spread of ``Σ_t γ^t r_R`` over the samples.
        log_prob: ``s_π``, the spread of ``Σ_t γ^t log π`` per unit ``ω′`` (``nan`` without a residual term).
        steps: Steps measured.
    """

    addon: float
    log_prob: float
    steps: int


def measure_spreads(problem: Problem, seed: int, steps: int = SPREAD_STEPS) -> Spreads:
    """Plan ``steps`` steps of episode ``seed`` with ``problem.base`` and take each term's median spread."""
    addon: list[float] = []
    log_prob: list[float] = []

    def record(obs: Any, action: Any, next_obs: Any, info: dict[str, Any]) -> None:
        spread = info["plan"].score_spread
        addon.append(spread.get("addon", spread.get("reward", math.nan)))
        log_prob.append(spread.get("log_prob", math.nan))

    env = gym.wrappers.TimeLimit(problem.wrap(problem.base), max_episode_steps=steps)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ResidualMPPIWarning)
        run_episode(env, None, problem.addon_reward, seed=seed, on_step=record)  # the wrapper plans every action
    weight = problem.base.prior_weight
    per_unit = float(np.nanmedian(log_prob)) / weight if weight > 0 and not np.all(np.isnan(log_prob)) else math.nan
    return Spreads(addon=float(np.nanmedian(addon)) if not np.all(np.isnan(addon)) else math.nan, log_prob=per_unit,
                   steps=len(addon))  # fmt: skip


def spread_scaled(base: MPPIConfig, spreads: Spreads) -> MPPIConfig | None:
    """``base`` with ``λ = SCALED_LAMBDA_RATIO·s_R`` and (residual objective) ``ω′ = SCALED_RHO·s_R / s_π``.

    Three significant digits, as every trial's line. ``None`` where the add-on did not vary (no scale to set).

    Example:
        >>> spread_scaled(MPPIConfig(), Spreads(addon=2.0, log_prob=50.0, steps=20)).temperature
        0.6
    """
    if not (math.isfinite(spreads.addon) and spreads.addon > 0):
        return None
    omega = base.prior_weight
    if base.objective == "residual" and math.isfinite(spreads.log_prob) and spreads.log_prob > 0:
        omega = float(f"{SCALED_RHO * spreads.addon / spreads.log_prob:.3g}")
    return dataclasses.replace(base, temperature=float(f"{SCALED_LAMBDA_RATIO * spreads.addon:.3g}"), prior_weight=omega)


def spread_space(spreads: Spreads, fallback: SearchSpace) -> SearchSpace:
    """``fallback`` with ``λ`` and ``ω′`` centred on ``spreads`` (``fallback`` itself where a spread is not > 0)."""
    space = fallback
    if math.isfinite(spreads.addon) and spreads.addon > 0:
        space = dataclasses.replace(space, temperature=tuple(spreads.addon * r for r in LAMBDA_RATIO))  # type: ignore[arg-type]
        if math.isfinite(spreads.log_prob) and spreads.log_prob > 0:
            scale = spreads.addon / spreads.log_prob
            space = dataclasses.replace(space, prior_weight=tuple(scale * r for r in RHO))  # type: ignore[arg-type]
    else:
        warnings.warn(
            f"the add-on did not vary over the samples in {spreads.steps} planned steps (spread {spreads.addon:.3g}): "
            "search_space='auto' falls back to the default decades-wide ranges; raise the base's noise_std or check "
            "that the add-on depends on the planned actions",
            ResidualMPPIWarning,
            stacklevel=3,
        )
    return space
