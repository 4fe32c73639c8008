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

σ is the one scale the spreads cannot set (they are measured at a σ), and the right one varies with the problem by
an order of magnitude or more (the README's Pendulum problem plans best at its action box's half-width, σ = 2; the
newcomer's InvertedDoublePendulum at a tenth of its, σ = 0.1 or below). So :func:`sigma_ladder` makes a
spread-scaled row at each of σ_base × :data:`LADDER_FACTOR` ^ k out to the ends of σ's range (:func:`rung_sigmas`: the last
rung on each side at the range's end), its ``λ`` and ``ω′`` from the spreads measured **at that σ**, and
:func:`next_rung` walks them: up from the base's σ while each rung scores better than the one before, else down the
same way. The search tries those rungs before TPE's own picks: a line search on the scale, each point set by the
recipe.

Why ``ρ = 1`` (:data:`SCALED_RHO`; 0.25 before session 31): with ``λ`` and ``ω′`` set as ratios of the spreads
measured at σ, a row's correction grows with σ (in proportion, for an add-on linear and a
log π quadratic in the action), and the prior's term is what holds it back. At
``ρ = 0.25`` a row at σ = 0.668 lost 17 of the README problem's basic reward a seed and the walk stopped at σ = 0.3; at
``ρ = 1`` its score rose with every rung to the range's end (σ = 2, the box's half-width), where the row held
out matched the hand-narrowed one (results/own_env/zero_config.md, "Session 31").
"""

from __future__ import annotations

import dataclasses
import math
import warnings
from collections.abc import Sequence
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
#: The spread-scaled row's ``ρ = ω′·s_π / s_R``: the prior's say equal to the add-on's (docs/quickstart.md's "both
#: count", 0.1–1, at its top; the module's docstring says why).
SCALED_RHO = 1.0
#: The σ ladder's step: each rung's σ is this times the one below.
LADDER_FACTOR = 3.0
#: A rung at the end of σ's range is added only where it lies at least this factor beyond the last full rung.
LADDER_END_GAP = math.sqrt(LADDER_FACTOR)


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


def _positive(spread: float) -> bool:
    """Whether a spread sets a scale: finite and above 0."""
    return math.isfinite(spread) and spread > 0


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
    if not _positive(spreads.addon):
        return None
    omega = base.prior_weight
    if base.objective == "residual" and _positive(spreads.log_prob):
        omega = float(f"{SCALED_RHO * spreads.addon / spreads.log_prob:.3g}")
    return dataclasses.replace(base, temperature=float(f"{SCALED_LAMBDA_RATIO * spreads.addon:.3g}"), prior_weight=omega)


@dataclass(frozen=True)
class Rung:
    """One rung of the σ ladder: a σ, the spreads measured at it, and the spread-scaled row there.

    Attributes:
        index: ``k``: the rung's σ is the base's × ``LADDER_FACTOR ** k`` (or the end of σ's range, :func:`rung_sigmas`).
        spreads: The spreads measured with the base at this σ.
        config: The base at this σ, spread-scaled (:func:`spread_scaled`); ``None`` where the add-on did not vary.
    """

    index: int
    spreads: Spreads
    config: MPPIConfig | None


def rung_sigmas(sigma: float, sigma_range: tuple[float, float]) -> dict[int, float]:
    """The ladder's σ at each rung ``k``: ``sigma × LADDER_FACTOR ** k`` out to the ends of ``sigma_range``.

    Rung 0 is ``sigma`` itself (wherever it lies). On each side the rungs inside the range follow, three
    significant digits, then one at the range's end where the next full step would leave it and the end lies at
    least :data:`LADDER_END_GAP` beyond the last rung (so the walk can reach the range's end without a near-copy).

    Example:
        >>> rung_sigmas(0.1, (0.02, 2.0))  # Pendulum, ±2: 2.7 past the end, so 2.0; 0.0333 → 0.02 too small a step
        {-1: 0.0333, 0: 0.1, 1: 0.3, 2: 0.9, 3: 2.0}
        >>> rung_sigmas(0.1, (0.01, 1.0))  # a ±1 box: 0.9 → 1 is too small a step, 0.0111 → 0.01 too
        {-2: 0.0111, -1: 0.0333, 0: 0.1, 1: 0.3, 2: 0.9}
    """
    rungs = {0: sigma}
    for direction, end in ((-1, sigma_range[0]), (1, sigma_range[1])):
        last, k = sigma, direction
        while True:
            scaled = float(f"{sigma * LADDER_FACTOR**k:.3g}")
            if (scaled - end) * direction > 0:  # past the range's end
                if (end / last) ** direction >= LADDER_END_GAP * (1 - 1e-9):
                    rungs[k] = float(f"{end:.3g}")
                break
            rungs[k], last, k = scaled, scaled, k + direction
    return dict(sorted(rungs.items()))


def sigma_ladder(problem: Problem, seed: int, sigma_range: tuple[float, float], steps: int = SPREAD_STEPS) -> tuple[Rung, ...]:
    """The rungs of :func:`rung_sigmas` (rung 0, the base's σ, always), each spread-scaled at its own σ.

    Each rung's spreads are measured by :func:`measure_spreads` with the base at the rung's σ, on episode ``seed``.
    Off the base, a rung's σ is one value (the base's mean × ``LADDER_FACTOR ** k``, three significant digits, or
    the range's end), as a trial runs it.

    Returns:
        The rungs, in order of σ.
    """
    base = problem.base
    rungs = []
    for k, scaled in rung_sigmas(float(np.mean(base.noise_std)), sigma_range).items():  # in order of σ
        config = base if k == 0 else dataclasses.replace(base, noise_std=scaled)
        spreads = measure_spreads(dataclasses.replace(problem, base=config), seed, steps)
        rungs.append(Rung(k, spreads, spread_scaled(config, spreads)))
    return tuple(rungs)


def next_rung(values: dict[int, float], low: int, high: int) -> int | None:
    """The ladder's next rung to try, given the scores of those tried (``-inf`` for a pruned one), or ``None``.

    Rung 0 first; then up (``k = 1, 2, …`` to ``high``) while each scores above the one below it; if the first step
    up did not (or there is none), down from 0 the same way to ``low``.

    Example:
        >>> next_rung({}, -2, 2), next_rung({0: -171.0}, -2, 2), next_rung({0: -171.0, 1: -160.0}, -2, 2)
        (0, 1, 2)
        >>> next_rung({0: -171.0, 1: -160.0, 2: -169.0}, -2, 2) is None  # went up, then worse: done
        True
        >>> next_rung({0: -769.0, 1: -float("inf")}, -2, 2), next_rung({0: -769.0, 1: -1e9, -1: 1673.0}, -2, 2)
        (-1, -2)
    """
    if 0 not in values:
        return 0
    k = 0
    while k + 1 <= high:
        if k + 1 not in values:
            return k + 1
        if not values[k + 1] > values[k]:
            break
        k += 1
    if k > 0:
        return None
    while k - 1 >= low:
        if k - 1 not in values:
            return k - 1
        if not values[k - 1] > values[k]:
            return None
        k -= 1
    return None


def spread_space(spreads: Spreads | Sequence[Spreads], fallback: SearchSpace) -> SearchSpace:
    """``fallback`` with ``λ`` and ``ω′`` centred on ``spreads`` (``fallback`` itself where a spread is not > 0).

    Several spreads (the σ ladder's): the ranges span every rung's (from the lowest rung's low end to the highest's
    high end), so each rung's spread-scaled row lies inside.
    """
    measured = [spreads] if isinstance(spreads, Spreads) else list(spreads)
    addon = [s.addon for s in measured if _positive(s.addon)]
    scales = [s.addon / s.log_prob for s in measured if _positive(s.addon) and _positive(s.log_prob)]
    space = fallback
    if addon:
        lam = (min(addon) * LAMBDA_RATIO[0], max(addon) * LAMBDA_RATIO[1])
        space = dataclasses.replace(space, temperature=lam)
        if scales:
            space = dataclasses.replace(space, prior_weight=(min(scales) * RHO[0], max(scales) * RHO[1]))
    else:
        first = measured[0]
        warnings.warn(
            f"the add-on did not vary over the samples in {first.steps} planned steps (spread {first.addon:.3g}): "
            "search_space='auto' falls back to the default decades-wide ranges; raise the base's noise_std or check "
            "that the add-on depends on the planned actions",
            ResidualMPPIWarning,
            stacklevel=3,
        )
    return space
