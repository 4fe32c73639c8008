"""The planner's objectives: the paper's method and its MPPI baselines.

Each objective is resolved once, at planner construction, into a per-step reward
callable and flags, so the hot path has no branching on the objective's name.

| objective  | nominal Û            | step reward                 | terminal            |
|------------|----------------------|-----------------------------|---------------------|
| residual   | prior mode, rolled   | ``r_R + ω′ log π(u∣x)``     | —                   |
| greedy     | prior mode, rolled   | ``r_R``                     | —                   |
| guided     | prior mode, rolled   | ``ω r + r_R``               | —                   |
| full       | zeros (no prior)     | ``ω r + r_R``               | —                   |
| valued     | prior mode, rolled   | ``ω r + r_R``               | ``ω V(x_T)``        |

``MPPIConfig.value_weight = κ > 0`` adds the terminal ``κ V(x_T)`` to residual, greedy and
guided (docs/algorithm.md, "A terminal value on the residual objective").
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass
from typing import NamedTuple

import torch

from residual_mppi_gym.errors import MissingComponentError, ShapeError
from residual_mppi_gym.priors.base import PriorPolicy
from residual_mppi_gym.types import RewardFn

Tensor = torch.Tensor
StepReward = Callable[[Tensor, Tensor, Tensor], Tensor]


class ScoreTerm(NamedTuple):
    """One term of the step reward, scored (and its spread over samples reported) on its own.

    Attributes:
        name: Its key in ``PlanInfo.score_spread``: ``"basic"`` (``ω·r``) or ``"addon"`` (``r_R``).
        reward: ``(N, n), (N, m), (N, n) -> (N,)``, unweighted.
        weight: Its factor in the step reward (``ω`` for the basic reward), or ``None`` for 1.
    """

    name: str
    reward: StepReward
    weight: float | None = None


@dataclass(frozen=True)
class Objective:
    """A resolved objective.

    The step reward of the residual objective is ``step_reward + log_prob_weight·log π``;
    the planner evaluates ``log π`` itself, because at ``t = 0`` all samples share ``x_0``
    and the prior's network runs once per observation instead of once per sample.

    Attributes:
        name: The objective's name.
        prior_nominal: Whether the nominal sequence comes from the prior (else zeros).
        step_reward: ``(N, n), (N, m), (N, n) -> (N,)``, the undiscounted step reward
            without the ``log π`` term: the sum of ``terms``, weighted.
        log_prob_weight: ``ω′`` of ``log π(u|x)`` in the step reward (0: not evaluated).
        terminal_value: ``(N, n) -> (N,)`` added as ``γ^T·value(x_T)``, or ``None``.
        terms: ``step_reward`` split into its terms, in the order they are summed; the planner
            scores them one by one, so it can report each term's spread over the samples
            (``PlanInfo.score_spread``). Empty: ``step_reward`` is one term, ``"reward"``.
        critic: ``(N, n) -> (N,)`` the prior's unweighted value ``V``, for ``value_margin``, or ``None``.
    """

    name: str
    prior_nominal: bool
    step_reward: StepReward
    log_prob_weight: float = 0.0
    terminal_value: Callable[[Tensor], Tensor] | None = None
    terms: tuple[ScoreTerm, ...] = ()
    critic: Callable[[Tensor], Tensor] | None = None


def _rows_checked(fn: Callable[..., Tensor], name: str, kind: str, meaning: str, advice: str) -> Callable[..., Tensor]:
    """Wrap a batched function of ``(N, ...)`` rows so an output that is not one value per row raises ``ShapeError``."""

    def call(obs: Tensor, *args: Tensor) -> Tensor:
        out = fn(obs, *args)
        n_rows = obs.shape[0]
        if not isinstance(out, torch.Tensor) or out.shape != (n_rows,):
            got = tuple(out.shape) if isinstance(out, torch.Tensor) else type(out).__name__
            raise ShapeError(
                f"{name} must return a torch tensor of shape (N,) = ({n_rows},){kind} for a batch of {n_rows} "
                f"transitions{meaning}, got {got}{advice}"
            )
        return out

    call.__name__ = f"checked_{name}"
    return call


def checked(fn: Callable[..., Tensor], name: str) -> Callable[..., Tensor]:
    """Wrap a batched reward so a wrong output shape raises a clear ``ShapeError``."""
    return _rows_checked(fn, name, "", "", "; reduce per-dimension terms with .sum(-1) and return one reward per row")


def checked_predicate(fn: Callable[..., Tensor], name: str = "terminated") -> Callable[..., Tensor]:
    """Wrap a batched termination predicate: ``(N,)`` bool out (0/1 numbers accepted), else a clear ``ShapeError``."""
    call = _rows_checked(fn, name, " of bools", " (True where the episode would end)", "")

    def predicate(obs: Tensor, *args: Tensor) -> Tensor:
        out = call(obs, *args)
        return out if out.dtype == torch.bool else out != 0

    predicate.__name__ = call.__name__
    return predicate


def build_objective(
    name: str,
    *,
    addon_reward: RewardFn,
    prior: PriorPolicy | None,
    basic_reward: RewardFn | None,
    prior_weight: float,
    basic_weight: float,
    value_weight: float = 0.0,
) -> Objective:
    """Resolve an objective's name and components into an :class:`Objective`.

    Raises:
        MissingComponentError: if the objective needs a prior, a basic reward or a value
            function that was not given.
    """
    if not callable(addon_reward):
        raise TypeError(f"addon_reward must be callable (obs, action, next_obs) -> (N,), got {type(addon_reward).__name__}")
    r_add = checked(addon_reward, "addon_reward")
    if name in ("residual", "greedy", "guided", "valued") and prior is None:
        raise MissingComponentError(f"objective={name!r} samples around the prior's actions: pass a prior")
    if name in ("guided", "full", "valued"):
        if basic_reward is None:
            raise MissingComponentError(
                f"objective={name!r} scores the full reward ω·r + r_R: pass basic_reward=(obs, action, next_obs) -> (N,)"
            )
        r_basic = checked(basic_reward, "basic_reward")

        def full_reward(obs: Tensor, action: Tensor, next_obs: Tensor) -> Tensor:
            return basic_weight * r_basic(obs, action, next_obs) + r_add(obs, action, next_obs)

        # full_reward's sum, term by term: the planner adds them in this order (the same float result).
        full_terms = (ScoreTerm("basic", r_basic, basic_weight), ScoreTerm("addon", r_add))
    addon_terms = (ScoreTerm("addon", r_add),)
    added_value = _critic(prior, value_weight, name) if value_weight else None
    if name == "residual":
        return Objective(name, True, r_add, log_prob_weight=float(prior_weight), terminal_value=added_value, terms=addon_terms)
    if name == "greedy":
        return Objective(name, True, r_add, terminal_value=added_value, terms=addon_terms)
    if name == "guided":
        return Objective(name, True, full_reward, terminal_value=added_value, terms=full_terms)
    if name == "full":
        return Objective(name, False, full_reward, terms=full_terms)
    if name == "valued":
        return Objective(name, True, full_reward, terminal_value=_critic(prior, basic_weight, name), terms=full_terms)
    raise ValueError(f"unknown objective {name!r}")


def with_critic(objective: Objective, prior: PriorPolicy | None) -> Objective:
    """``objective`` with its :attr:`Objective.critic` set: the prior's value, unweighted (``value_margin``)."""
    return dataclasses.replace(objective, critic=_critic(prior, 1.0, "value_margin"))


def _critic(prior: PriorPolicy | None, weight: float, objective: str) -> Callable[[Tensor], Tensor]:
    """``x_T -> weight·V(x_T)`` from the prior's critic, ``(N, n) -> (N,)``."""
    if prior is None or not prior.has_value:
        what = {"valued": "objective='valued'", "value_margin": "MPPIConfig.value_margin (and do_no_harm)"}.get(
            objective, f"MPPIConfig.value_weight on objective={objective!r}"
        )
        raise MissingComponentError(f"{what} needs a prior with a value function; {type(prior).__name__} has none")
    value = checked(prior.value, "prior.value")

    def terminal(obs: Tensor) -> Tensor:
        return weight * value(obs)

    return terminal
