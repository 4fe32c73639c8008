"""``tune_config``: choose σ, λ, ω′ (and, under a per-step time budget, K and T) by short episodes in the real env.

The search is an Optuna study (:mod:`optuna`), sampled by TPE:

* **resumable**: on a storage URL (``sqlite:///runs/tune/pendulum.db``) the study is named from its settings
  and loaded if it exists; ``trials`` is the number of finished trials the study should hold, so rerunning an
  interrupted command runs only the missing ones and a larger ``trials`` extends it. A trial cut off mid-way
  is marked failed on the next start and asked again. One process per study.
* **seeded**: ``TPESampler(seed=seed)``, episodes on fixed reset seeds (the planner is reseeded with each),
  so the same call on a fresh storage repeats its trials.
* **the hand-picked row first**: the base configuration (the task's planning row) is the first trial, so the
  result is never worse than it on the tuning seeds, and TPE starts from it. Over budget the hand-picked row is
  still scored, as the table's reference, but cannot be chosen.
* **a line search on σ** (``search_space="auto"``): next the base's spread-scaled row
  (:func:`~residual_mppi_gym.tuning.spreads.spread_scaled`), then the same at σ × 3, × 9, … to σ's range's end
  while each scores better (else at σ / 3, / 9, …; :func:`~residual_mppi_gym.tuning.spreads.rung_sigmas`), each
  rung's λ and ω′ from the spreads measured at its own σ
  (:func:`~residual_mppi_gym.tuning.spreads.sigma_ladder`, :func:`~residual_mppi_gym.tuning.spreads.next_rung`);
  TPE's own picks after.
* **a budget measured here**: with ``budget_ms``, each ``(K, T)`` a trial asks for is timed on this machine
  (:mod:`residual_mppi_gym.tuning.budget`, cached in the study per host and thread count); a pair over budget
  is pruned at once (no episode is run, and it does not count towards ``trials``), and TPE learns to avoid it.
* **the horizon at the base's compute** (``search_space="auto"`` without a budget): ``T`` is searched over
  :data:`AUTO_HORIZON_FACTORS` × the base's, each with ``K = K_base·T_base / T`` samples, so every trial plans
  as many sample-steps per step as the base does (a planning step costs about ``K·T`` rollout steps).
* **a time limit** (``time_limit_s``): no trial is started that would end past it, by the median seconds an episode
  has taken so far in this call times the seeds (the first trial always runs); the result says it stopped there.
* **pruned by score** (``prune=True``, the default with ``search_space="auto"``): after each seed's episode the
  trial's running mean score is compared with the finished trials' at the same seed (the same seeds in the same
  order: paired), by Optuna's ``MedianPruner``; a trial below their median is stopped there. It counts towards
  ``trials`` (its episodes were run) and cannot be chosen.

Why Optuna and not CMA-ES (``cma``): the space mixes categorical ``K``, ``T`` with three log-scaled floats,
CMA-ES is continuous only; TPE works from the first handful of trials, where CMA-ES spends a population
per generation (≥ 7 for 5 dimensions) before it adapts, and a tuning run here affords tens of trials; a
pruned trial (over budget) is a first-class outcome for TPE; and Optuna's RDB storage makes every trial
durable as it finishes, with no optimizer state to pickle for a resume.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import numbers
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from residual_mppi_gym.planner.config import MPPIConfig
from residual_mppi_gym.tasks.base import Task
from residual_mppi_gym.tuning.budget import PlanTimer, check_budget, machine_key
from residual_mppi_gym.tuning.fingerprint import component_digest
from residual_mppi_gym.tuning.objective import (
    EpisodeScore,
    Problem,
    TuneObjective,
    TuningProblem,
    check_seeds,
    make_problem,
    resolve_objective,
)
from residual_mppi_gym.tuning.result import TrialRow, TuneResult
from residual_mppi_gym.tuning.space import SearchSpace, config_line, parse_config_line
from residual_mppi_gym.tuning.spreads import Rung, next_rung, sigma_ladder, spread_space

#: The problem's parts whose digests a study's settings record (:mod:`residual_mppi_gym.tuning.fingerprint`): its
#: trials' scores hold for these, so it resumes only with the same ones.
COMPONENTS = ("prior", "dynamics", "addon_reward", "basic_reward", "step_addon", "terminated")

#: Over-budget asks tolerated per wanted trial before giving up (each costs a cached lookup at most).
_OVER_BUDGET_PER_TRIAL = 50

#: Finished trials before the pruner stops any: the median of fewer says little, and waiting for TPE's whole random
#: start (up to 10 trials) spends most of a time-limited run on full trials.
PRUNE_AFTER = 3

#: ``search_space="auto"`` without a budget: the horizons searched, as multiples of the base's ``T`` (each at the
#: base's ``K·T``). The base's own ``T`` is the first; longer ones look further for the same compute.
AUTO_HORIZON_FACTORS = (1, 2, 3)


def compute_neutral_horizons(base: MPPIConfig) -> dict[int, int]:
    """``{T: K}`` for :data:`AUTO_HORIZON_FACTORS` × the base's ``T``, each ``K = round(K_base·T_base / T)`` (≥ 1).

    Example:
        >>> compute_neutral_horizons(MPPIConfig(horizon=5, samples=1000))
        {5: 1000, 10: 500, 15: 333}
    """
    budget = base.samples * base.horizon
    return {base.horizon * f: max(1, round(budget / (base.horizon * f))) for f in AUTO_HORIZON_FACTORS}


def _round(value: float) -> float:
    """Three significant digits: a readable line, and every trial runs the config its line says."""
    return float(f"{value:.3g}")


def _import_optuna() -> Any:
    try:
        import optuna
    except ImportError:
        raise ImportError("tuning needs Optuna: pip install 'residual-mppi-gym[tune]' (or pip install optuna)") from None
    return optuna


def _prepare_storage(storage: str | None) -> None:
    """Make the folder of a ``sqlite:///path`` storage."""
    if storage is not None and storage.startswith("sqlite:///"):
        path = storage[len("sqlite:///") :]
        if path and path != ":memory:":
            Path(path).parent.mkdir(parents=True, exist_ok=True)


def _settings_diff(there: dict[str, Any], here: dict[str, Any]) -> list[str]:
    keys = sorted(set(there) | set(here))
    return [f"{k}: {there.get(k)!r} there, {here.get(k)!r} here" for k in keys if there.get(k) != here.get(k)]


def _stretch(bounds: tuple[float, float] | None, value: float) -> tuple[float, float]:
    assert bounds is not None
    return min(bounds[0], value), max(bounds[1], value)


def _space_for(space: SearchSpace, base: MPPIConfig, action_space: gym.spaces.Box, budgeted: bool) -> SearchSpace:
    """The concrete space: σ's range from the action box, each range stretched to hold the base's value.

    Under a budget the base's ``K`` and ``T`` join the choices.
    """
    space = space.resolve(action_space)
    space = dataclasses.replace(
        space,
        noise_std=_stretch(space.noise_std, float(np.mean(base.noise_std))),
        temperature=_stretch(space.temperature, base.temperature),
        prior_weight=_stretch(space.prior_weight, base.prior_weight) if base.prior_weight > 0 else space.prior_weight,
    )
    if budgeted:
        space = dataclasses.replace(space, samples=(*space.samples, base.samples), horizons=(*space.horizons, base.horizon))
    return space


def _base_params(base: MPPIConfig, space: SearchSpace, budgeted: bool, neutral: dict[int, int] | None) -> dict[str, Any]:
    """The hand-picked trial's parameters (its configuration is the base's itself, exactly)."""
    params: dict[str, Any] = {"noise_std": float(np.mean(base.noise_std)), "temperature": base.temperature}
    if base.objective == "residual":  # a log-uniform range holds no 0: ω′ = 0 is recorded as the range's low end
        params["prior_weight"] = base.prior_weight if base.prior_weight > 0 else space.prior_weight[0]
    if budgeted:
        params.update(samples=base.samples, horizon=base.horizon)
    elif neutral is not None:
        params.update(horizon=base.horizon)
    return params


def _trial_config(trial: Any, problem: Problem, space: SearchSpace, budgeted: bool, neutral: dict[int, int] | None) -> MPPIConfig:
    base = problem.base
    assert space.noise_std is not None  # resolved
    sigma = trial.suggest_float("noise_std", *space.noise_std, log=True)
    lam = trial.suggest_float("temperature", *space.temperature, log=True)
    omega = trial.suggest_float("prior_weight", *space.prior_weight, log=True) if base.objective == "residual" else None
    samples = trial.suggest_categorical("samples", space.samples) if budgeted else base.samples
    horizon = trial.suggest_categorical("horizon", space.horizons) if budgeted else base.horizon
    if neutral is not None and not budgeted:  # T searched at the base's compute (search_space="auto")
        horizon = trial.suggest_categorical("horizon", tuple(neutral))
        samples = neutral[horizon]
    if trial.user_attrs.get("hand_picked"):
        return dataclasses.replace(base, samples=samples, horizon=horizon)
    return dataclasses.replace(
        base,
        noise_std=_round(sigma),
        temperature=_round(lam),
        prior_weight=base.prior_weight if omega is None else _round(omega),
        samples=samples,
        horizon=horizon,
    )


def _row(trial: Any, budgeted: bool) -> TrialRow:
    attrs = trial.user_attrs
    cfg = parse_config_line(attrs["config"])
    episodes = attrs.get("episodes", [])

    def mean(key: str) -> float:
        return float(np.mean([e.get(key, math.nan) for e in episodes])) if episodes else math.nan  # effort: nan in old studies

    name = trial.state.name.lower()
    pruned = "over budget" if attrs.get("over_budget") else "pruned"
    if "pruned_after" in attrs:  # stopped by score after that many seeds
        pruned = f"pruned after {attrs['pruned_after']}"
    state = {"pruned": pruned, "fail": "failed"}.get(name, name)
    return TrialRow(
        number=trial.number,
        state=state,
        hand_picked=bool(attrs.get("hand_picked")),
        spread_scaled=bool(attrs.get("spread_scaled")),
        value=math.nan if "pruned_after" in attrs else float(attrs.get("score", math.nan)),
        noise_std=float(np.ravel(cfg.noise_std)[0]),
        temperature=cfg.temperature,
        prior_weight=cfg.prior_weight,
        samples=cfg.samples,
        horizon=cfg.horizon,
        plan_ms=float(attrs.get("plan_ms", math.nan)) if budgeted else math.nan,
        step_ms=mean("planning_ms"),
        total=mean("total"),
        addon=mean("addon"),
        deviation=mean("deviation"),
        steps=mean("steps"),
        terminated=sum(bool(e.get("terminated", False)) for e in episodes),
        effort=mean("effort"),
        episodes=len(episodes),
    )


def tune_config(
    problem: TuningProblem | Task | Callable[[], gym.Env],
    *,
    base_config: MPPIConfig | None = None,
    objective: str = "auto",
    loglik_weight: float = 1.0,
    budget_ms: float | None = None,
    trials: int = 20,
    episode_steps: int = 200,
    seeds: Sequence[int] = (0, 1),
    storage: str | None = None,
    study_name: str | None = None,
    seed: int = 0,
    search_space: SearchSpace | str | None = None,
    timing_repeats: int = 5,
    prune: bool | None = None,
    time_limit_s: float | None = None,
    progress: bool = True,
) -> TuneResult:
    """Choose σ, λ, ω′ (and under ``budget_ms`` also K and T) for a Residual-MPPI planner.

    Every trial runs one episode of ``episode_steps`` steps per seed in the real env with the planner
    of its configuration and scores it (:class:`~residual_mppi_gym.tuning.objective.TuneObjective`).

    Example:
        >>> from residual_mppi_gym import MPPIConfig
        >>> from residual_mppi_gym.tasks import get_task
        >>> from residual_mppi_gym.tuning import tune_config
        >>> base = MPPIConfig(horizon=3, samples=16, noise_std=0.5, temperature=1.0, prior_weight=1.0)
        >>> result = tune_config(get_task("pendulum"), base_config=base, trials=2, episode_steps=5, seeds=[0])
        >>> [(t.number, t.state, t.hand_picked) for t in result.trials]
        [(0, 'complete', True), (1, 'complete', False)]
        >>> result.config_line().startswith("MPPIConfig(horizon=3, samples=16, ")
        True

    Args:
        problem: A :class:`~residual_mppi_gym.tuning.objective.TuningProblem` (an env factory with its
            prior, model and rewards), or a task preset itself (it brings the env, prior, model, rewards, ``ω``
            and planning row).
        base_config: The hand-picked row: the first trial, and every field not searched
            (a task's planning row if ``None``, else ``MPPIConfig()``).
        objective: ``"auto"``, ``"total"`` or ``"tradeoff"`` (the basic reward unknown).
        loglik_weight: ``ω_trade`` of the trade-off objective.
        budget_ms: Per-step planning budget in ms, measured on this machine; with it ``K`` and ``T``
            are searched too (the base's join the choices), without it they are the base's.
        trials: Finished (not over-budget) trials the study should hold; a resumed study runs the rest.
        episode_steps: Length limit of the tuning episodes.
        seeds: Reset seeds of each trial's episodes (the same for every trial: paired).
        storage: An Optuna storage URL (``"sqlite:///runs/tune/x.db"``) to resume from; ``None``: in memory.
        study_name: The study's name; ``None``: the problem's name and a digest of the settings.
        seed: The TPE sampler's seed.
        search_space: The ranges (:class:`SearchSpace`); σ's from the action box by default. ``"auto"``: ``λ`` and
            ``ω′`` centred on the problem's own score spreads, measured over the first seed's first planned steps
            with the base configuration at each rung of a σ ladder (:mod:`residual_mppi_gym.tuning.spreads`), those
            rungs tried first as a line search on σ, and without a budget ``T`` searched at the base's compute
            (:func:`compute_neutral_horizons`).
        timing_repeats: Timed planning calls per ``(K, T)`` (their median is the timing).
        prune: Stop a trial after a seed where its running mean is below the median of the finished trials'
            (Optuna's ``MedianPruner``; never the hand-picked row, never before :data:`PRUNE_AFTER` finished
            trials, or TPE's random start if shorter). ``None``: on with ``search_space="auto"``, off otherwise.
        time_limit_s: Seconds of this call (measuring the spreads and the prior's episodes included) past which no
            trial ends: a trial is started only if this call's median episode time × the seeds fits in what is left
            (the first always runs). The result's ``stopped`` says so when it stopped with fewer than ``trials``;
            rerunning on the same storage goes on. ``None``: no limit.
        progress: Show a tqdm bar.

    Raises:
        BudgetError: even the cheapest ``(K, T)`` of the space is over ``budget_ms`` here.
        ValueError: a bad argument, or a stored study of the same name made with other settings (they
            include a digest of the prior, the model and each reward: :data:`COMPONENTS`).
        ImportError: Optuna is not installed.
    """
    from tqdm.auto import tqdm

    started = time.monotonic()
    optuna = _import_optuna()
    if isinstance(trials, bool) or not isinstance(trials, numbers.Integral) or trials < 1:
        raise ValueError(f"trials must be an integer >= 1, got {trials!r}")
    if budget_ms is not None and (
        isinstance(budget_ms, bool) or not isinstance(budget_ms, numbers.Real) or not (math.isfinite(budget_ms) and budget_ms > 0)
    ):
        raise ValueError(f"budget_ms must be a positive number of milliseconds or None, got {budget_ms!r}")
    if time_limit_s is not None and (
        isinstance(time_limit_s, bool)
        or not isinstance(time_limit_s, numbers.Real)
        or not (math.isfinite(time_limit_s) and time_limit_s > 0)
    ):
        raise ValueError(f"time_limit_s must be a positive number of seconds or None, got {time_limit_s!r}")
    seeds = check_seeds(seeds, "seeds")
    auto = isinstance(search_space, str) and search_space == "auto"
    space = SearchSpace() if search_space is None or auto else search_space
    if not isinstance(space, SearchSpace):
        raise ValueError(f"search_space must be a SearchSpace or 'auto', got {search_space!r}")
    prob, known = make_problem(problem, base_config=base_config, episode_steps=episode_steps)
    prob.check_reward_roles(seeds[0], "tune_config")
    ladder: tuple[Rung, ...] = ()
    if auto:  # λ and ω′ centred on the problem's own score spreads at each rung of σ (tuning.spreads)
        sigma_range = space.resolve(prob.env.action_space).noise_std
        assert sigma_range is not None  # resolved
        ladder = sigma_ladder(prob, seeds[0], sigma_range)
        space = spread_space([r.spreads for r in ladder], space)
        ladder = tuple(r for r in ladder if r.config is not None)
        if not any(r.index == 0 for r in ladder):  # the base's σ has nothing to scale: no line search
            ladder = ()
    goal = resolve_objective(objective, known, prob.basic_weight, loglik_weight)
    budgeted = budget_ms is not None
    space = _space_for(space, prob.base, prob.env.action_space, budgeted)
    neutral = compute_neutral_horizons(prob.base) if auto and not budgeted else None
    prune = auto if prune is None else bool(prune)
    settings = {
        "problem": prob.label,
        "objective": goal.describe(),
        "episode_steps": episode_steps,
        "seeds": list(seeds),
        "budget_ms": None if budget_ms is None else float(budget_ms),
        "space": space.as_dict() if budgeted else {k: v for k, v in space.as_dict().items() if k not in ("samples", "horizons")},
        "base": config_line(prob.base),
        **{name: component_digest(getattr(prob, name)) for name in COMPONENTS},
    }
    if neutral is not None:  # keys only where set: studies made before them keep their names
        settings["horizons_at_base_compute"] = [[t, k] for t, k in neutral.items()]
    if prune:
        settings["prune"] = "median"
    if ladder:
        settings["sigma_ladder"] = [[r.index, config_line(r.config)] for r in ladder if r.config is not None]
    settings = json.loads(json.dumps(settings))
    digest = hashlib.sha256(json.dumps(settings, sort_keys=True).encode()).hexdigest()[:10]
    name = study_name if study_name is not None else f"{prob.label}-{digest}"

    verbosity = optuna.logging.get_verbosity()
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    try:
        _prepare_storage(storage)
        startup = max(2, min(10, int(trials) // 3))
        median = optuna.pruners.MedianPruner(n_startup_trials=min(startup, PRUNE_AFTER), n_warmup_steps=0)
        pruner = median if prune else optuna.pruners.NopPruner()
        study = optuna.create_study(
            study_name=name,
            storage=storage,
            sampler=optuna.samplers.TPESampler(seed=seed, n_startup_trials=startup),
            pruner=pruner,
            direction="maximize",
            load_if_exists=True,
        )
        there = study.user_attrs.get("settings")
        if there is None:
            study.set_user_attr("settings", settings)
        elif there != settings:
            raise ValueError(
                f"the study {name!r} in {storage} was made with other settings ("
                + "; ".join(_settings_diff(there, settings))
                + "): use the same settings to resume it, or another study_name (--study-name)"
            )
        limit = None if time_limit_s is None else _Clock(started, float(time_limit_s))
        run = _Run(prob, goal, space, None if budget_ms is None else float(budget_ms), seeds, episode_steps, timing_repeats,
                   neutral, prune, limit, ladder)  # fmt: skip
        return _run_study(optuna, study, run, int(trials), progress, tqdm, storage)
    finally:
        optuna.logging.set_verbosity(verbosity)


@dataclass(frozen=True)
class _Run:
    """One tuning run's fixed parts."""

    problem: Problem
    objective: TuneObjective
    space: SearchSpace
    budget_ms: float | None
    seeds: tuple[int, ...]
    episode_steps: int
    timing_repeats: int
    neutral: dict[int, int] | None = None
    prune: bool = False
    clock: _Clock | None = None
    ladder: tuple[Rung, ...] = ()

    def next_rung(self, study: Any) -> Rung | None:
        """The σ ladder's next rung to enqueue, from the study's finished rungs (``None``: done, or one is waiting)."""
        import optuna

        states = optuna.trial.TrialState
        if not self.ladder or study.get_trials(deepcopy=False, states=(states.WAITING,)):
            return None
        values: dict[int, float] = {}
        for t in study.get_trials(deepcopy=False, states=(states.COMPLETE, states.PRUNED)):
            if "rung" in t.user_attrs:
                complete = t.state == states.COMPLETE and t.value is not None
                values[int(t.user_attrs["rung"])] = float(t.value) if complete else -math.inf  # pruned: worse
        by_index = {r.index: r for r in self.ladder}
        index = next_rung(values, min(by_index), max(by_index))
        return None if index is None else by_index.get(index)


@dataclass
class _Clock:
    """``time_limit_s``: when the call started, its limit, and this call's episode times."""

    started: float
    limit_s: float
    episode_s: list[float] = dataclasses.field(default_factory=list)

    def elapsed(self) -> float:
        return time.monotonic() - self.started

    def fits(self, episodes: int) -> bool:
        """Whether a trial of ``episodes`` episodes, at this call's median episode time, ends within the limit."""
        if not self.episode_s:  # nothing measured yet: the first trial always runs
            return True
        return self.elapsed() + float(np.median(self.episode_s)) * episodes <= self.limit_s


def _timer(study: Any, run: _Run) -> PlanTimer:
    """The budget's timer, its cache the study's timings on this machine."""
    key = f"plan_ms@{machine_key()}"
    prob = run.problem
    return PlanTimer(
        lambda k, t: prob.plan_call(dataclasses.replace(prob.base, samples=k, horizon=t), run.seeds[0]),
        dict(study.user_attrs.get(key, {})),
        repeats=run.timing_repeats,
        on_measure=lambda cache: study.set_user_attr(key, dict(cache)),
    )


def _episodes(
    trial: Any, run: _Run, cfg: MPPIConfig, prior_eps: dict[int, EpisodeScore], can_prune: bool
) -> tuple[list[EpisodeScore], float, bool]:
    """A trial's episodes seed by seed, each seed's running mean reported.

    Returns:
        The episodes, their mean score, and ``True`` if the pruner stopped the trial.
    """
    wrapper = run.problem.wrap(cfg)
    episodes: list[EpisodeScore] = []
    scores: list[float] = []
    for step, s in enumerate(run.seeds):
        start = time.monotonic()
        episodes.append(run.problem.planner_episode(cfg, s, wrapper))
        if run.clock is not None:
            run.clock.episode_s.append(time.monotonic() - start)
        scores.append(run.objective.score(episodes[-1], prior_eps[s]))
        if run.prune and step < len(run.seeds) - 1:  # every trial reports (the median is over finished ones)
            trial.report(float(np.mean(scores)), step)
            if can_prune and trial.should_prune():
                return episodes, float(np.mean(scores)), True
    return episodes, float(np.mean(scores)), False


def _trial_episodes(trial: Any) -> list[EpisodeScore]:
    """A trial's episodes as stored in its ``user_attrs`` (those of the first of the tuning seeds, in order)."""
    return [EpisodeScore(**e) for e in trial.user_attrs.get("episodes", [])]


def _falls(trial: Any, prior_eps: dict[int, EpisodeScore], seeds: Sequence[int]) -> tuple[int, int]:
    """``(seeds the trial's episode terminated on and the prior's did not, episodes)``.

    The trial's episodes are those of the first of ``seeds``, in order.
    """
    episodes = _trial_episodes(trial)
    return sum(e.terminated and not prior_eps[s].terminated for e, s in zip(episodes, seeds, strict=False)), len(episodes)


def _warn_of_falls(finished: Sequence[Any], best: Any, prior_eps: dict[int, EpisodeScore], seeds: Sequence[int]) -> None:
    """A ``ResidualMPPIWarning`` where the hand-picked row or the chosen one falls on a seed the prior does not."""
    import warnings

    from residual_mppi_gym.errors import ResidualMPPIWarning

    hand = next((t for t in finished if t.user_attrs.get("hand_picked") and "episodes" in t.user_attrs), None)
    for trial, what in ((hand, "the hand-picked row (trial 0)"), (best, "the chosen row")):
        if trial is None or (what == "the chosen row" and hand is not None and trial.number == hand.number):
            continue
        fell, played = _falls(trial, prior_eps, seeds)
        if fell:
            advice = (
                "tuning started from a row that falls: give a first guess from the score spreads (docs/quickstart.md) "
                "or plan with terminated= and MPPIConfig(do_no_harm=True) (docs/do_no_harm.md)"
                if what.startswith("the hand")
                else "check it on held-out seeds (compare_configs) before using it; docs/do_no_harm.md"
            )
            warnings.warn(
                f"tune_config: {what} {trial.user_attrs['config']} ended by termination on {fell} of {played} tuning "
                f"seeds where the prior did not: {advice}",
                ResidualMPPIWarning,
                stacklevel=3,
            )


def _warn_if_no_gain(
    best: Any, goal: TuneObjective, prior_eps: dict[int, EpisodeScore], prior_scores: Sequence[float], seeds: Sequence[int]
) -> None:
    """A ``ResidualMPPIWarning`` where the chosen row is not clearly above the prior acting alone on the tuning seeds.

    Clearly: its mean paired gain over the prior, seed by seed, is above 0 and (two or more seeds) above its
    standard error. ``prior_scores`` are the prior's own scores on ``seeds``, in order.
    """
    import warnings

    from residual_mppi_gym.errors import ResidualMPPIWarning

    pairs = zip(_trial_episodes(best), seeds, prior_scores, strict=False)
    gains = [goal.score(e, prior_eps[s]) - own for e, s, own in pairs]
    if not gains:
        return
    gain = float(np.mean(gains))
    se = float(np.std(gains, ddof=1) / math.sqrt(len(gains))) if len(gains) > 1 else 0.0
    if gain > 0 and gain > se:
        return
    warnings.warn(
        f"tune_config: the chosen row {best.user_attrs['config']} is not clearly better than the prior acting alone on "
        f"the tuning seeds ({gain:+.4g} a seed against it, paired SE {se:.2g}, {len(gains)} seed(s)): with this model and "
        "add-on the planner may not improve on the prior here; keep the prior, or check the model's error and the "
        "add-on's scale, and compare on held-out seeds (compare_configs) before planning with it",
        ResidualMPPIWarning,
        stacklevel=3,
    )


def _run_study(optuna: Any, study: Any, run: _Run, trials: int, progress: bool, tqdm: Any, storage: str | None) -> TuneResult:
    states = optuna.trial.TrialState
    prob, goal, space, budget_ms, seeds = run.problem, run.objective, run.space, run.budget_ms, run.seeds
    budgeted = budget_ms is not None
    for stale in study.get_trials(deepcopy=False, states=(states.RUNNING,)):  # cut off by an interrupted run
        study.tell(stale.number, state=states.FAIL)

    # The prior alone on every seed (the trade-off's reference, and the table's), kept in the study.
    prior_eps = {int(k): EpisodeScore(**v) for k, v in study.user_attrs.get("prior", {}).items()}
    for s in seeds:
        if s not in prior_eps:
            prior_eps[s] = prob.prior_episode(s)
    study.set_user_attr("prior", {str(k): v.as_dict() for k, v in sorted(prior_eps.items())})

    timer = None
    if budget_ms is not None:
        timer = _timer(study, run)
        check_budget(timer, space.samples, space.horizons, budget_ms)

    kept = (states.COMPLETE, states.WAITING, states.PRUNED)
    if not any(t.user_attrs.get("hand_picked") for t in study.get_trials(deepcopy=False, states=kept)):
        study.enqueue_trial(_base_params(prob.base, space, budgeted, run.neutral), user_attrs={"hand_picked": True})

    done = study.get_trials(deepcopy=False, states=(states.COMPLETE, states.PRUNED))
    completed = sum(t.state == states.COMPLETE or "pruned_after" in t.user_attrs for t in done)
    over, stopped_at = 0, None
    with tqdm(total=trials, initial=min(completed, trials), desc="tune", unit="trial", disable=not progress) as bar:
        while completed < trials:
            clock = run.clock
            if clock is not None and not clock.fits(len(seeds)):
                stopped_at = (
                    f"stopped by the {clock.limit_s:g} s time limit after {completed} of {trials} trials "
                    f"({clock.elapsed():.0f} s; a trial takes about {float(np.median(clock.episode_s)) * len(seeds):.0f} s): "
                    "rerun on the same storage to go on"
                )
                break
            rung = run.next_rung(study)
            if rung is not None and rung.config is not None:  # the σ ladder's next rung (search_space="auto")
                attrs = {"spread_scaled": True, "rung": rung.index}
                study.enqueue_trial(_base_params(rung.config, space, budgeted, run.neutral), user_attrs=attrs)
            trial = study.ask()
            within, value, stopped = True, math.nan, False
            try:
                cfg = _trial_config(trial, prob, space, budgeted, run.neutral)
                trial.set_user_attr("config", config_line(cfg))
                if timer is not None and budget_ms is not None:
                    within, ms = timer.within(cfg.samples, cfg.horizon, budget_ms)
                    trial.set_user_attr("plan_ms", ms)
                hand_picked = bool(trial.user_attrs.get("hand_picked"))
                if within or hand_picked:  # the hand-picked row is scored even over budget, as the table's reference
                    episodes, value, stopped = _episodes(trial, run, cfg, prior_eps, can_prune=run.prune and not hand_picked)
                    trial.set_user_attr("episodes", [e.as_dict() for e in episodes])
                    trial.set_user_attr("score", value)
            except BaseException:  # an error or an interrupt: the trial is not left RUNNING
                study.tell(trial, state=states.FAIL)
                raise
            if not within:
                trial.set_user_attr("over_budget", True)
                study.tell(trial, state=states.PRUNED)
                over += 1
                if over > _OVER_BUDGET_PER_TRIAL * trials:
                    raise RuntimeError(
                        f"{over} suggested (K, T) pairs were over the {budget_ms:g} ms budget; offer choices "
                        "nearer the budget (--samples, --horizons) or raise it"
                    )
                continue
            if stopped:
                trial.set_user_attr("pruned_after", len(trial.user_attrs["episodes"]))
                study.tell(trial, state=states.PRUNED)
            else:
                study.tell(trial, value)
            completed += 1
            bar.update(1)
            bar.set_postfix_str(f"best {study.best_value:.4g}")

    finished = study.get_trials(deepcopy=False, states=(states.COMPLETE, states.PRUNED, states.FAIL))
    rows = tuple(_row(t, budgeted) for t in finished if "config" in t.user_attrs)
    best = study.best_trial
    _warn_of_falls(finished, best, prior_eps, seeds)
    prior_scores = [goal.score(prior_eps[s], prior_eps[s]) for s in seeds]
    _warn_if_no_gain(best, goal, prior_eps, prior_scores, seeds)
    hand = [r.value for r in rows if r.hand_picked and math.isfinite(r.value)]
    return TuneResult(
        config=parse_config_line(best.user_attrs["config"]),
        value=float(best.value),
        objective=goal.describe(),
        trials=rows,
        prior_value=float(np.mean(prior_scores)),
        prior_episodes=tuple(prior_eps[s] for s in seeds),
        hand_picked_value=hand[0] if hand else None,
        seeds=seeds,
        episode_steps=run.episode_steps,
        budget_ms=budget_ms,
        study_name=study.study_name,
        storage=storage,
        stopped=stopped_at,
    )
