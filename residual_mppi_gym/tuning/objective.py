"""How ``tune`` scores a planner configuration: short seeded episodes in the real env.

Two objectives (:class:`TuneObjective`):

* ``"total"``, where the basic reward is known: the full task, per episode
  ``ω·Σ_t r_t + Σ_t r_R,t`` with ``r`` the env's own reward (the reward the prior was trained on),
  exactly the ``total`` that ``residual-mppi evaluate`` reports;
* ``"tradeoff"``, where it is not (the user has only the prior and the add-on): per step, the add-on
  gained over the prior acting alone plus ``ω_trade`` times how likely the prior finds the executed
  actions, relative to its own choice,
  ``(mean_t r_R,t − mean_t r_R,t^prior) + ω_trade · mean_t [log π(u_t|x_t) − log π(ū(x_t)|x_t)]``,
  ``ū`` the prior's mode. The prior itself scores 0, a planner that leaves the prior's actions
  alone scores 0, and ``ω_trade`` states how many units of add-on per step one nat of the prior's
  log-likelihood per step is worth: the prior's log-likelihood stands in for the basic reward it was
  trained on (the residual objective's own reading, ``r ≈ ω′ log π``).
"""

from __future__ import annotations

import math
import numbers
import warnings
from collections.abc import Callable, Sequence
from dataclasses import KW_ONLY, asdict, dataclass
from typing import Any, Literal, cast

import gymnasium as gym
import numpy as np
import torch

from residual_mppi_gym.components import check_components, check_prior_spaces, probe_components
from residual_mppi_gym.errors import ResidualMPPIWarning
from residual_mppi_gym.eval.episodes import run_episode
from residual_mppi_gym.planner.config import MPPIConfig
from residual_mppi_gym.priors.adapt import as_prior
from residual_mppi_gym.priors.base import PriorPolicy, require_box
from residual_mppi_gym.rewards.base import transition_reward
from residual_mppi_gym.rewards.roles import RewardRoles
from residual_mppi_gym.spaces.codec import ObservationCodec
from residual_mppi_gym.tasks.base import StepFn, Task
from residual_mppi_gym.types import RewardFn
from residual_mppi_gym.utils.cli_args import MAX_SEED
from residual_mppi_gym.utils.finite import require_finite_action
from residual_mppi_gym.wrappers.residual_mppi import ResidualMPPIWrapper

ObjectiveName = Literal["total", "tradeoff"]
OBJECTIVE_NAMES: tuple[str, ...] = ("auto", "total", "tradeoff")


@dataclass(frozen=True)
class EpisodeScore:
    """One episode's accounting, for a trial's table.

    Attributes:
        seed: The reset seed (the planner is reseeded with it too).
        steps: Steps taken.
        basic: ``Σ_t r_t``, the env's own reward.
        addon: ``Σ_t r_R,t`` on the executed transitions.
        total: ``ω·basic + addon``.
        loglik_gap: ``mean_t [log π(u_t|x_t) − log π(ū(x_t)|x_t)]``, 0 where the executed action is
            the prior's mode (≤ 0 for a unimodal prior, up to a squashed policy's Jacobian).
        deviation: ``mean_t mean_i |u_t,i − ū_i(x_t)|``: how far the executed actions are from the
            prior's (0: the planner changed nothing).
        planning_ms: Mean planning time per step (0 for the prior).
        terminated: Whether the env ended the episode by termination (a fall) before the step limit.
        effort: ``Σ_t Σ_i u_t,i²`` of the executed actions (action units): the control effort the add-on's
            gain cost.
    """

    seed: int
    steps: int
    basic: float
    addon: float
    total: float
    loglik_gap: float
    deviation: float
    planning_ms: float
    terminated: bool = False
    effort: float = 0.0

    def as_dict(self) -> dict[str, Any]:  # noqa: D102
        return asdict(self)


#: How a trial's episode that terminates where the prior's does not is scored (:meth:`TuneObjective.score`).
TERMINATION_RULE = (
    "a seed the planner terminates and the prior does not scores min(s, s_prior) − P, "
    "P = |s_prior| (total) or |the prior's mean add-on per step| (tradeoff), 1 if 0"
)


@dataclass(frozen=True)
class TuneObjective:
    """What a trial maximises (see the module's docstring).

    Attributes:
        name: ``"total"`` or ``"tradeoff"``.
        basic_weight: ``ω`` of the full task ``ω·r + r_R``.
        loglik_weight: ``ω_trade``, units of add-on per step one nat of ``log π`` per step is worth
            (``"tradeoff"`` only).
    """

    name: ObjectiveName
    basic_weight: float = 1.0
    loglik_weight: float = 1.0

    def __post_init__(self) -> None:
        if self.name not in ("total", "tradeoff"):
            raise ValueError(f"TuneObjective.name must be 'total' or 'tradeoff', got {self.name!r}")
        for field in ("basic_weight", "loglik_weight"):
            value = getattr(self, field)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ValueError(f"TuneObjective.{field} must be a finite float, got {value!r}")
            object.__setattr__(self, field, float(value))

    def score(self, episode: EpisodeScore, prior: EpisodeScore) -> float:
        """The score of ``episode``, given the prior's episode of the same seed.

        **A termination the prior does not have** (the planner fell where the prior did not): the
        seed scores ``min(s, s_prior) − P`` instead of ``s`` (:data:`TERMINATION_RULE`), strictly below
        the prior's score on that seed whatever the add-on gained before the fall. ``P`` is the size
        of the prior's score, ``|s_prior|`` (``"total"``); for ``"tradeoff"``, whose prior scores 0 by
        construction, the size of the prior's mean add-on per step (1 if that is 0 too).
        """
        if self.name == "total":
            value = episode.total
        else:
            gain = episode.addon / episode.steps - prior.addon / prior.steps
            value = gain + self.loglik_weight * episode.loglik_gap
        if episode.terminated and not prior.terminated:
            reference = self.score(prior, prior)
            size = abs(reference) if self.name == "total" else abs(prior.addon / prior.steps)
            return min(value, reference) - (size if size > 0 else 1.0)
        return value

    def describe(self) -> str:
        """One line: what is maximised."""
        if self.name == "total":
            return f"total: mean over seeds of ω·Σr + Σr_R per episode (ω={self.basic_weight:g}, r: the env's reward)"
        return (
            "tradeoff: mean over seeds of (mean_t r_R − mean_t r_R of the prior alone) "
            f"+ {self.loglik_weight:g}·mean_t[log π(u_t|x_t) − log π(mode|x_t)] (the basic reward unknown)"
        )


#: The most reset seeds :func:`parse_seeds` expands (each is an episode of every trial).
MAX_SEEDS = 10_000


def check_seeds(seeds: Sequence[int], what: str) -> tuple[int, ...]:
    """``seeds`` as a tuple of distinct ints; ``what`` names them in the error."""
    ok = isinstance(seeds, Sequence) and not isinstance(seeds, str) and len(seeds) > 0
    ok = ok and all(isinstance(s, numbers.Integral) and not isinstance(s, bool) for s in seeds)
    if not ok:
        raise ValueError(f"{what} must be a non-empty sequence of integer reset seeds, got {seeds!r}")
    out = tuple(int(s) for s in seeds)
    outside = [s for s in out if not 0 <= s <= MAX_SEED]
    if outside:
        raise ValueError(f"{what} must lie in 0..{MAX_SEED} (NumPy's seeding range), got {outside[0]}")
    if len(set(out)) != len(out):
        raise ValueError(f"{what} must not repeat a seed, got {list(out)}")
    return out


def parse_seeds(text: str) -> tuple[int, ...]:
    """Seeds from ``"0,1,2"`` or ranges ``"100-109"`` (inclusive), mixed by commas.

    Example:
        >>> parse_seeds("0,1,10-12")
        (0, 1, 10, 11, 12)

    Raises:
        ValueError: saying which part is not a seed or a range.
    """
    seeds: list[int] = []
    for part in (p.strip() for p in text.split(",")):
        try:
            if "-" in part[1:]:
                low, high = int(part[0] + part[1:].split("-", 1)[0]), int(part[1:].split("-", 1)[1])
                if high < low:
                    raise ValueError
            else:
                low = high = int(part)
        except ValueError:
            raise ValueError(f"expected seeds like '0,1' or '100-109', got {part!r} in {text!r}") from None
        if len(seeds) + high - low + 1 > MAX_SEEDS:
            raise ValueError(f"expected at most {MAX_SEEDS} seeds (one episode each per trial), got {text!r}")
        seeds.extend(range(low, high + 1))
    return check_seeds(seeds, "seeds")


def resolve_objective(objective: str, known: bool, basic_weight: float, loglik_weight: float) -> TuneObjective:
    """``"auto"``: ``"total"`` where the basic reward is known, else ``"tradeoff"``.

    Raises:
        ValueError: an unknown name, or ``"total"`` without a basic reward.
    """
    if objective not in OBJECTIVE_NAMES:
        raise ValueError(f"objective must be one of {OBJECTIVE_NAMES}, got {objective!r}")
    if objective == "total" and not known:
        raise ValueError(
            "objective='total' needs the basic reward (pass basic_reward=..., or a task that has one); "
            "without it use objective='tradeoff' (the add-on gain against the prior's log-likelihood)"
        )
    name = objective if objective != "auto" else ("total" if known else "tradeoff")
    return TuneObjective(name, basic_weight=basic_weight, loglik_weight=loglik_weight)  # type: ignore[arg-type]


@dataclass(frozen=True)
class Problem:
    """Everything a trial needs: the env, the prior, the model, the rewards and the base configuration.

    Attributes:
        label: A name for the study (the task's, or the env's id).
        env: The env the episodes run in (already limited to the episode length).
        prior: The prior, as a :class:`~residual_mppi_gym.priors.PriorPolicy`.
        dynamics: The planning model, shared by every trial.
        addon_reward: The batched add-on ``r_R``.
        basic_reward: The batched basic reward the planner may use (guided objectives), or ``None``.
        basic_weight: ``ω``.
        base: The base configuration (the hand-picked row): every field ``tune`` does not choose.
        step_addon: The exact per-step add-on from the simulator's quantities, if any.
        terminated: The env's termination as a batched predicate, for ``MPPIConfig.termination`` /
            ``do_no_harm`` (a task's ``Task.terminated``), or ``None``.
    """

    label: str
    env: gym.Env
    prior: PriorPolicy
    dynamics: Any
    addon_reward: RewardFn
    basic_reward: RewardFn | None
    basic_weight: float
    base: MPPIConfig
    step_addon: StepFn | None = None
    terminated: Any | None = None

    @property
    def codec(self) -> ObservationCodec | None:
        """The flattening of a Dict observation space, or ``None``."""
        space = self.env.observation_space
        return ObservationCodec(space, what="env observation space") if isinstance(space, gym.spaces.Dict) else None

    def wrap(self, config: MPPIConfig) -> ResidualMPPIWrapper:
        """The env under a planner of ``config``."""
        return ResidualMPPIWrapper(
            self.env,
            self.prior,
            self.addon_reward,
            self.dynamics,
            config=config,
            basic_reward=self.basic_reward,
            basic_weight=self.basic_weight,
            terminated=self.terminated,
        )

    def plan_call(self, config: MPPIConfig, seed: int) -> Callable[[], Any]:
        """One planning step of ``config`` from the first observation of episode ``seed``, to be timed."""
        wrapper = self.wrap(config)
        obs, _ = wrapper.reset(seed=seed)
        codec = wrapper.observation_codec
        flat = obs if codec is None else codec.flatten(obs)
        state = wrapper.planner.initial_state(flat, wrapper.env)
        return lambda: wrapper.planner.plan(flat, state=state)

    def _loglik_and_deviation(self, rows: list[tuple[np.ndarray, np.ndarray, np.ndarray]]) -> tuple[float, float]:
        obs = torch.as_tensor(np.stack([r[0] for r in rows]), dtype=torch.float32)
        executed = torch.as_tensor(np.stack([r[1] for r in rows]), dtype=torch.float32)
        mode = torch.as_tensor(np.stack([r[2] for r in rows]), dtype=torch.float32)
        with torch.inference_mode():
            gap = self.prior.log_prob(obs, executed) - self.prior.log_prob(obs, mode)
        return float(gap.double().mean()), float((executed - mode).abs().double().mean())

    def _episode(self, env: gym.Env, act: Callable[[Any], np.ndarray], seed: int, planned: bool) -> EpisodeScore:
        codec = self.codec
        rows: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []

        def on_step(obs: Any, executed: Any, next_obs: Any, info: dict[str, Any]) -> None:
            flat = np.asarray(obs if codec is None else codec.flatten(obs), dtype=np.float32)
            mode = info["prior_action"] if planned else executed
            rows.append((flat, np.asarray(executed, dtype=np.float32), np.asarray(mode, dtype=np.float32)))

        with warnings.catch_warnings():  # tuning tries inert configurations on purpose; the table shows them
            warnings.simplefilter("ignore", ResidualMPPIWarning)
            result = run_episode(
                env,
                act,
                self.addon_reward,
                seed=seed,
                basic_weight=self.basic_weight,
                step_addon=self.step_addon,
                on_step=on_step if planned else None,
            )
        gap, deviation = self._loglik_and_deviation(rows) if planned else (0.0, 0.0)
        return EpisodeScore(
            seed, result.steps, result.basic, result.addon, result.total, gap, deviation, result.planning_ms,
            bool(result.terminated), float(result.effort or 0.0),
        )  # fmt: skip

    def collect_reward_roles(self, seed: int, roles: RewardRoles) -> RewardRoles:
        """``roles`` filled with the prior's steps (its mode) of episode ``seed``, until full or the episode ends.

        The rewards are called on the env's own observations, as :func:`~residual_mppi_gym.eval.episodes.run_episode`
        calls them.
        """
        obs, _ = self.env.reset(seed=seed)
        done = False
        while not (done or roles.full):
            action = require_finite_action(self._prior_action(obs), "the prior's action")
            next_obs, reward, terminated, truncated, _ = self.env.step(action)
            basic = None if self.basic_reward is None else transition_reward(self.basic_reward, obs, action, next_obs)
            roles.add(env_reward=float(reward), addon=transition_reward(self.addon_reward, obs, action, next_obs), basic=basic)
            obs, done = next_obs, bool(terminated or truncated)
        return roles

    def check_reward_roles(self, seed: int, owner: str) -> None:
        """Warn when the add-on follows the env's own reward (:mod:`residual_mppi_gym.rewards.roles`).

        Judged over the prior's first ``ROLE_STEPS`` steps of episode ``seed`` (or the whole episode, if shorter);
        a :class:`~residual_mppi_gym.errors.ResidualMPPIWarning` names ``owner``.
        """
        advice = self.collect_reward_roles(seed, RewardRoles()).advice(owner)
        if advice is not None:
            warnings.warn(advice, ResidualMPPIWarning, stacklevel=3)

    def _prior_action(self, obs: Any) -> np.ndarray:
        """The prior's mode at one env observation, in the env's action dtype."""
        codec = self.codec
        flat = obs if codec is None else codec.flatten(obs)
        with torch.inference_mode():
            action = self.prior.mode(torch.as_tensor(np.asarray(flat), dtype=torch.float32)[None])
        return action[0].cpu().numpy().astype(self.env.action_space.dtype)

    def prior_episode(self, seed: int) -> EpisodeScore:
        """The prior acting alone (its mode) for one episode."""
        return self._episode(self.env, self._prior_action, seed, planned=False)

    def planner_episode(self, config: MPPIConfig, seed: int, wrapper: ResidualMPPIWrapper | None = None) -> EpisodeScore:
        """One episode under a planner of ``config`` (``wrapper``: one already built for it)."""
        env = wrapper if wrapper is not None else self.wrap(config)
        space = require_box(env.action_space, "env action space")
        centre = ((space.low + space.high) / 2.0).astype(space.dtype)  # the wrapper plans its own actions
        return self._episode(env, lambda obs: centre, seed, planned=True)


@dataclass(frozen=True)
class TuningProblem:
    """What is tuned and compared on: a task preset or an env factory, and the parts a preset would bring.

    The one description of the problem that :func:`~residual_mppi_gym.tuning.tune_config` and
    :func:`~residual_mppi_gym.tuning.compare_configs` take (they also take a task or a factory itself:
    ``TuningProblem(task)``). A :class:`~residual_mppi_gym.tasks.Task` fills in every part left ``None``
    (its prior, its default model, add-on, basic reward, ``ω`` and exact add-on); an env factory needs
    ``prior``, ``dynamics`` and ``addon_reward``.

    ``source, prior, addon_reward, dynamics`` come in the wrapper's order
    (``ResidualMPPIWrapper(env, prior, addon_reward, dynamics)``), the rest by keyword only. When the problem is
    made, each part is checked to be what its name says (a reward given as ``dynamics``, a prior as a reward, ...:
    :func:`~residual_mppi_gym.components.check_components`, nothing called); against the env's spaces (the model's
    and the rewards' shapes on two probe rows, the prior's spaces) when it is first tuned or compared, since that
    needs an env from ``source``.

    Attributes:
        source: A task preset, or a callable returning the env.
        prior: The prior (an SB3 model or a ``PriorPolicy``); a task's shipped one if ``None``.
        addon_reward: ``r_R``; a task's if ``None``.
        dynamics: The planning model, shared by all trials; a task's default if ``None``.
        basic_reward: The batched basic reward, where known (a task's if ``None``): its presence
            makes ``objective="auto"`` the full-task total, scored with the env's own reward.
        basic_weight: ``ω`` (a task's if ``None``, else 1).
        step_addon: The exact per-step add-on from the simulator's quantities (a task's if ``None``).
        terminated: The env's termination as a batched predicate ``(obs, action, next_obs) -> (N,)`` bool, for
            configurations with ``termination="mask"``/``"stop"`` or ``do_no_harm`` (a task's if ``None``).
        vec_normalize: The SB3 ``VecNormalize`` an SB3 ``prior`` was trained under: every trial's prior (and the
            prior alone's episodes) read ``(n,)`` raw observations through its observation statistics, as
            ``ResidualMPPIWrapper(..., vec_normalize=...)`` does (:func:`~residual_mppi_gym.priors.as_prior`).
            ``None``: the statistics of the ``VecNormalize`` the model's ``get_env()`` is or wraps, if any. A
            prior that is already a ``PriorPolicy`` (an ``SB3Prior``, a loaded prior with its statistics) reads
            observations its own way and refuses it (``TypeError``).
    """

    source: Task | Callable[[], gym.Env]
    prior: Any = None
    addon_reward: RewardFn | None = None
    dynamics: Any = None
    _: KW_ONLY
    basic_reward: RewardFn | None = None
    basic_weight: float | None = None
    step_addon: StepFn | None = None
    terminated: Any | None = None
    vec_normalize: Any | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.source, Task) and not callable(self.source):
            raise ValueError(
                f"TuningProblem: source must be a Task preset or a callable returning a gymnasium.Env, got "
                f"{type(self.source).__name__}"
            )
        check_components(prior=self.prior, addon_reward=self.addon_reward, dynamics=self.dynamics,
                         basic_reward=self.basic_reward, owner="TuningProblem", required=False)  # fmt: skip

    @classmethod
    def of(cls, problem: TuningProblem | Task | Callable[[], gym.Env]) -> TuningProblem:
        """``problem`` itself, or a task or env factory as a :class:`TuningProblem` with nothing else given."""
        return problem if isinstance(problem, TuningProblem) else cls(problem)


def make_problem(
    spec: TuningProblem | Task | Callable[[], gym.Env], *, base_config: MPPIConfig | None = None, episode_steps: int
) -> tuple[Problem, bool]:
    """A :class:`Problem` from a :class:`TuningProblem` (or a task or env factory), and whether the basic reward is known.

    Args:
        spec: What is tuned (see :class:`TuningProblem`).
        base_config: The hand-picked row (a task's planning row if ``None``, else ``MPPIConfig()``).
        episode_steps: The episodes' length limit.

    Raises:
        ValueError: a missing component, or ``episode_steps < 1``.
        ComponentError: a part is plainly another's kind (a reward as ``dynamics``, ...), the message naming it.
        ShapeError: on a Box env, the model or a reward returns the wrong shape on two probe rows.
        TypeError: ``vec_normalize`` is not a ``VecNormalize``, or comes with a prior that is already a ``PriorPolicy``.
        SpaceMismatchError: ``vec_normalize`` normalizes other observations than the prior's.
    """
    spec = TuningProblem.of(spec)
    problem, prior, dynamics, addon_reward = spec.source, spec.prior, spec.dynamics, spec.addon_reward
    basic_reward, basic_weight, step_addon = spec.basic_reward, spec.basic_weight, spec.step_addon
    terminated = spec.terminated
    if isinstance(episode_steps, bool) or not isinstance(episode_steps, int) or episode_steps < 1:
        raise ValueError(f"episode_steps must be an integer >= 1, got {episode_steps!r}")
    if isinstance(problem, Task):
        task = problem
        env = task.make_env()
        prior = task.load_prior() if prior is None else prior
        dynamics = task.dynamics() if dynamics is None else dynamics
        addon_reward = task.addon_reward if addon_reward is None else addon_reward
        basic_reward = task.basic_reward if basic_reward is None else basic_reward
        basic_weight = task.basic_weight if basic_weight is None else basic_weight
        base_config = task.config if base_config is None else base_config
        step_addon = task.step_addon if step_addon is None else step_addon
        terminated = task.terminated if terminated is None else terminated
        label = task.name
    elif callable(problem):
        missing = [n for n, v in (("prior", prior), ("dynamics", dynamics), ("addon_reward", addon_reward)) if v is None]
        if missing:
            raise ValueError(f"tuning on an env factory needs {', '.join(missing)} (a Task preset brings its own)")
        env = problem()
        if not isinstance(env, gym.Env):
            raise ValueError(f"the env factory must return a gymnasium.Env, got {type(env).__name__}")
        label = env.spec.id if env.spec is not None else type(env.unwrapped).__name__
    else:
        raise ValueError(f"expected a Task preset or a callable returning a gymnasium.Env, got {type(problem).__name__}")
    if base_config is not None and not isinstance(base_config, MPPIConfig):
        raise ValueError(f"base_config must be an MPPIConfig, got {type(base_config).__name__}")
    check_components(prior=prior, addon_reward=addon_reward, dynamics=dynamics, basic_reward=basic_reward, owner="TuningProblem")
    base = base_config if base_config is not None else MPPIConfig()
    observation_space, action_space = env.observation_space, env.action_space
    if isinstance(observation_space, gym.spaces.Box) and isinstance(action_space, gym.spaces.Box):
        probe_components(observation_space, action_space, dynamics, addon_reward, cast(torch.dtype, base.dtype),
                         basic_reward=basic_reward, owner="TuningProblem", device=base.device)  # fmt: skip
    prior_policy = as_prior(prior, vec_normalize=spec.vec_normalize)
    if isinstance(observation_space, gym.spaces.Box) and isinstance(action_space, gym.spaces.Box):
        check_prior_spaces(prior_policy, observation_space, action_space, owner="TuningProblem")
    known = basic_reward is not None
    problem_ = Problem(
        label=label,
        env=gym.wrappers.TimeLimit(env, max_episode_steps=episode_steps),
        prior=prior_policy,
        dynamics=dynamics,
        addon_reward=addon_reward,  # type: ignore[arg-type]  # checked above for a factory, the task's otherwise
        basic_reward=basic_reward,
        basic_weight=1.0 if basic_weight is None else float(basic_weight),
        base=base,
        step_addon=step_addon,
        terminated=terminated,
    )
    return problem_, known
