"""``compare_configs``: planner configurations against each other and the prior on the same (held-out) seeds.

Every policy runs one episode per seed, so the seeds pair them: a difference is taken seed by seed and
reported as its mean and standard error ``SE = std/√n`` (``ddof=1``), with how many seeds it wins.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import gymnasium as gym
import numpy as np

from residual_mppi_gym.planner.config import MPPIConfig
from residual_mppi_gym.tasks.base import Task
from residual_mppi_gym.tuning.objective import EpisodeScore, TuningProblem, check_seeds, make_problem, resolve_objective

PRIOR = "prior"
#: The per-episode quantities a comparison reports, and their column labels.
FIELDS = {
    "score": "score",
    "total": "total",
    "basic": "basic",
    "addon": "add-on",
    "effort": "effort Σu²",
    "deviation": "mean abs(u − ū)",
}


def mean_se(values: Sequence[float]) -> tuple[float, float]:
    """Mean and standard error (``std(ddof=1)/√n``; ``nan`` for one value)."""
    x = np.asarray(values, dtype=np.float64)
    se = float(x.std(ddof=1) / math.sqrt(len(x))) if len(x) > 1 else math.nan
    return float(x.mean()), se


def _pm(mean: float, se: float, sign: bool = False) -> str:
    text = f"{mean:+.4g}" if sign else f"{mean:.4g}"
    return text if not math.isfinite(se) else f"{text} ± {se:.2g}"


@dataclass(frozen=True)
class Comparison:
    """Per-seed results of the prior and each configuration.

    Attributes:
        objective: What ``score`` is (:meth:`~residual_mppi_gym.tuning.objective.TuneObjective.describe`).
        seeds: The reset seeds, shared by every policy.
        episode_steps: The episodes' length limit.
        configs: Name -> configuration, in the order given.
        episodes: Name -> one :class:`EpisodeScore` per seed (``"prior"`` first).
        scores: Name -> the objective per seed.
    """

    objective: str
    seeds: tuple[int, ...]
    episode_steps: int
    configs: dict[str, MPPIConfig]
    episodes: dict[str, tuple[EpisodeScore, ...]]
    scores: dict[str, tuple[float, ...]]

    def values(self, name: str, field: str) -> list[float]:
        """``field`` (``"score"`` or an :class:`EpisodeScore` field) of ``name``, per seed."""
        if field == "score":
            return list(self.scores[name])
        return [float(getattr(e, field)) for e in self.episodes[name]]

    def paired(self, name: str, reference: str, field: str = "score") -> tuple[float, float, int]:
        """``name − reference`` per seed: mean, SE, and the number of seeds where it is > 0."""
        diff = np.subtract(self.values(name, field), self.values(reference, field))
        mean, se = mean_se(diff.tolist())
        return mean, se, int((diff > 0).sum())

    def falls_beyond(self, name: str, reference: str = PRIOR) -> int:
        """Seeds whose ``name`` episode ended by termination and whose ``reference`` episode did not."""
        return sum(a.terminated and not b.terminated for a, b in zip(self.episodes[name], self.episodes[reference], strict=True))

    def table(self) -> str:
        """Markdown: each policy's mean ± SE, then the paired differences (each config − the first, − the prior)."""
        head = ["policy", *FIELDS.values(), "ms/step", "steps", "terminated"]
        lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        for name in self.episodes:
            cells = [_pm(*mean_se(self.values(name, f))) for f in FIELDS]
            cells.append(f"{np.mean(self.values(name, 'planning_ms')):.3g}")
            cells.append(f"{np.mean(self.values(name, 'steps')):.4g}")
            cells.append(f"{sum(e.terminated for e in self.episodes[name])}/{len(self.seeds)}")
            lines.append(f"| {name} | " + " | ".join(cells) + " |")
        n = len(self.seeds)
        names = list(self.configs)
        pairs = [(b, names[0]) for b in names[1:]] + [(a, PRIOR) for a in names]
        if pairs:
            diff_head = [f"paired difference ({n} seeds)", "score", "wins", "total", "basic", "add-on", "effort Σu²",
                         "mean abs(u − ū)", "steps", "falls the other has not"]  # fmt: skip
            lines += ["", "| " + " | ".join(diff_head) + " |", "|" + "---|" * len(diff_head)]
            for a, b in pairs:
                mean, se, wins = self.paired(a, b)
                cells = [f"{a} − {b}", _pm(mean, se, sign=True), f"{wins}/{n}"]
                fields = ("total", "basic", "addon", "effort", "deviation", "steps")
                cells += [_pm(*self.paired(a, b, f)[:2], sign=True) for f in fields]
                cells.append(f"{self.falls_beyond(a, b)}/{n}")
                lines.append("| " + " | ".join(cells) + " |")
        return "\n".join(lines)


def compare_configs(
    problem: TuningProblem | Task | Callable[[], gym.Env],
    configs: Mapping[str, MPPIConfig],
    *,
    seeds: Sequence[int],
    episode_steps: int = 200,
    objective: str = "auto",
    loglik_weight: float = 1.0,
    progress: bool = True,
) -> Comparison:
    """The prior and each of ``configs`` for one episode per seed, scored as :func:`tune_config` scores.

    Args:
        problem: What is compared on (as :func:`~residual_mppi_gym.tuning.tune_config`'s ``problem``).
        configs: Name -> configuration (``{"hand-picked": task.config, "tuned": result.config}``); the
            first is the reference of the paired differences.
        seeds: Reset seeds (use seeds the tuning did not see).
        episode_steps: The episodes' length limit.
        objective: See :func:`~residual_mppi_gym.tuning.tune_config`.
        loglik_weight: See :func:`~residual_mppi_gym.tuning.tune_config`.
        progress: Show a tqdm bar.

    Raises:
        ValueError: no configuration, a name ``"prior"``, or bad seeds.
    """
    from tqdm.auto import tqdm

    seeds = check_seeds(seeds, "seeds")
    configs = dict(configs)
    if not configs or PRIOR in configs or not all(isinstance(c, MPPIConfig) for c in configs.values()):
        raise ValueError(f"configs must map names other than {PRIOR!r} to MPPIConfig objects, got {configs!r}")
    prob, known = make_problem(problem, episode_steps=episode_steps)
    goal = resolve_objective(objective, known, prob.basic_weight, loglik_weight)
    prob.check_reward_roles(seeds[0], "compare_configs")
    episodes: dict[str, tuple[EpisodeScore, ...]] = {}
    with tqdm(total=len(seeds) * (1 + len(configs)), desc="compare", unit="episode", disable=not progress) as bar:
        runs: list[EpisodeScore] = []
        for s in seeds:
            runs.append(prob.prior_episode(s))
            bar.update(1)
        episodes[PRIOR] = tuple(runs)
        for name, cfg in configs.items():
            wrapper = prob.wrap(cfg)
            runs = []
            for s in seeds:
                runs.append(prob.planner_episode(cfg, s, wrapper))
                bar.update(1)
            episodes[name] = tuple(runs)
    prior_by_seed = dict(zip(seeds, episodes[PRIOR]))
    scores = {name: tuple(goal.score(e, prior_by_seed[e.seed]) for e in eps) for name, eps in episodes.items()}
    return Comparison(goal.describe(), seeds, episode_steps, configs, episodes, scores)
