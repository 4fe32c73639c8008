"""What :func:`~residual_mppi_gym.tuning.tune_config` found: every trial's row, the best configuration, their table."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from residual_mppi_gym.planner.config import MPPIConfig
from residual_mppi_gym.tuning.objective import EpisodeScore
from residual_mppi_gym.tuning.space import config_line


@dataclass(frozen=True)
class TrialRow:
    """One trial of the table.

    Attributes:
        number: Optuna's trial number.
        state: ``"complete"``, ``"over budget"``, ``"failed"``, ``"pruned after N"`` (stopped by score after ``N``
            seeds, ``prune=True``) or ``"pruned"``.
        hand_picked: Whether this is the base configuration.
        spread_scaled: Whether this is a rung of the σ ladder, the base's spread-scaled row at a σ
            (``search_space="auto"``'s trials after the base, marked ``†`` in the table).
        value: The objective (``nan`` unless scored on every seed: complete, or the hand-picked row over budget;
            a trial pruned by score has only its first seeds' episodes, so no value).
        noise_std: ``σ`` (the first dimension's, for a per-dimension base).
        temperature: ``λ``.
        prior_weight: ``ω′``.
        samples: ``K``.
        horizon: ``T``.
        plan_ms: The budget timing of ``(K, T)`` on this machine (``nan`` without a budget).
        step_ms: Mean planning ms per step in the trial's episodes. Equality ignores both timings,
            so seeded runs compare equal.
        total: Mean ``ω·Σr + Σr_R`` over the seeds.
        addon: Mean ``Σr_R``.
        deviation: Mean ``|u − ū|`` (0: the executed actions are the prior's).
        steps: Mean episode length over the seeds.
        terminated: Episodes that ended by termination (a fall), of the ``episodes`` run.
        effort: Mean ``Σ_t Σ_i u_t,i²`` of the executed actions (the control effort; ``nan`` in trials stored
            before it was recorded).
        episodes: Episodes run (the seeds', fewer for a trial pruned by score, 0 unscored).
    """

    number: int
    state: str
    hand_picked: bool
    value: float
    noise_std: float
    temperature: float
    prior_weight: float
    samples: int
    horizon: int
    plan_ms: float = field(compare=False)
    step_ms: float = field(compare=False)
    total: float
    addon: float
    deviation: float
    steps: float = math.nan
    terminated: int = 0
    effort: float = math.nan
    episodes: int = 0
    spread_scaled: bool = False


@dataclass(frozen=True)
class TuneResult:
    """What :func:`tune_config` found.

    Attributes:
        config: The best configuration (the base's other fields kept).
        value: Its objective on the tuning seeds.
        objective: What was maximised (:meth:`TuneObjective.describe`).
        trials: Every finished, pruned or failed trial, by number.
        prior_value: The prior acting alone, under the same objective and seeds.
        prior_episodes: The prior's episodes, one per seed.
        hand_picked_value: The base configuration's objective (scored even when over budget).
        seeds: The tuning seeds.
        episode_steps: The tuning episodes' length limit.
        budget_ms: The per-step budget, if any.
        study_name: The Optuna study's name.
        storage: Its storage URL (``None``: in memory).
        stopped: Why it stopped with fewer finished trials than asked (``time_limit_s``), else ``None``.
    """

    config: MPPIConfig
    value: float
    objective: str
    trials: tuple[TrialRow, ...]
    prior_value: float
    prior_episodes: tuple[EpisodeScore, ...]
    hand_picked_value: float | None
    seeds: tuple[int, ...]
    episode_steps: int
    budget_ms: float | None
    study_name: str
    storage: str | None
    stopped: str | None = None

    def config_line(self) -> str:
        """The best configuration as a ready ``MPPIConfig(...)`` line."""
        return config_line(self.config)

    def table(self) -> str:
        """The trials as a Markdown table: the prior alone first, the hand-picked row marked ``*``, the best in bold."""
        head = (
            "| # | state | value | σ | λ | ω′ | K | T | plan ms | ms/step | total | add-on | effort Σu² | mean abs(u − ū) | "
            "steps | terminated |"
        )
        lines = [head, "|" + "---|" * (head.count("|") - 1)]
        best = max((r.value for r in self.trials if r.state == "complete"), default=math.nan)
        prior = self.prior_episodes
        total, addon, effort = (float(np.mean([getattr(e, k) for e in prior])) for k in ("total", "addon", "effort"))
        n = len(prior)
        steps, ended = float(np.mean([e.steps for e in prior])), sum(e.terminated for e in prior)
        lines.append(
            f"| prior | — | {self.prior_value:.4g} | — | — | — | — | — | — | — | {total:.4g} | {addon:.4g} | {effort:.4g} | 0 | "
            f"{steps:.4g} | {ended}/{n} |"
        )
        for r in self.trials:
            value = _fmt(r.value, ".4g")
            if r.state == "complete" and r.value == best:
                value = f"**{value}**"
            cells = [
                f"{r.number}{'*' if r.hand_picked else '†' if r.spread_scaled else ''}",
                r.state,
                value,
                f"{r.noise_std:.3g}",
                f"{r.temperature:.3g}",
                f"{r.prior_weight:.3g}",
                str(r.samples),
                str(r.horizon),
                _fmt(r.plan_ms, ".3g"),
                _fmt(r.step_ms, ".3g"),
                _fmt(r.total, ".4g"),
                _fmt(r.addon, ".4g"),
                _fmt(r.effort, ".4g"),
                _fmt(r.deviation, ".3g"),
                _fmt(r.steps, ".4g"),
                f"{r.terminated}/{r.episodes}" if r.episodes else "—",
            ]
            lines.append("| " + " | ".join(cells) + " |")
        return "\n".join(lines)


def _fmt(value: float, spec: str) -> str:
    return "—" if not math.isfinite(value) else format(value, spec)
