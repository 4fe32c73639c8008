"""Is each argument the kind of thing its name says? The one check the wrapper, the policy and the tuner share.

``ResidualMPPIWrapper(env, prior, addon_reward, dynamics)`` and ``ResidualMPPIPolicy(prior, addon_reward,
dynamics)`` take four things a user can easily mix up: a dynamics model ``f(obs, action) -> next_obs``, an add-on
and a basic reward ``r(obs, action, next_obs) -> (N,)``, and a prior (an SB3 model or a ``PriorPolicy``). A
model where the reward belongs would plan with nonsense, or fail far from the call that caused it. So at
construction each is told apart, first by what it is and its call signature (:func:`check_components`):

* a prior: a :class:`~residual_mppi_gym.priors.PriorPolicy` or a Stable-Baselines3 model;
* a stateful dynamics model: ``initial_state``, ``step`` and ``observe`` (:func:`~residual_mppi_gym.dynamics.base.is_stateful`);
* a dynamics model: a callable that takes 2 positional arguments and not 3 (``nn.Module``: its ``forward``);
* a reward: a callable that takes 3 and not 2;

and then by the shape of what it returns on two probe rows from the spaces (:func:`probe_components`): a model
``(N, n)``, a reward ``(N,)``. The error names the argument, says what arrived and, where another argument looks
like what this one should be, which two were swapped.

Example:
    >>> def torque(obs, action, next_obs):
    ...     return -action.pow(2).sum(-1)
    >>> def still(obs, action):
    ...     return obs
    >>> check_components(prior=None, addon_reward=still, dynamics=torque, owner="Wrapper")  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    residual_mppi_gym.errors.ComponentError: Wrapper: dynamics= looks like a reward: ... did you swap addon_reward and dynamics?
"""

from __future__ import annotations

import inspect
import sys
from collections.abc import Callable, Mapping
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from residual_mppi_gym.dynamics.base import is_stateful
from residual_mppi_gym.errors import ComponentError, ShapeError, SpaceMismatchError
from residual_mppi_gym.priors.base import PriorPolicy

__all__ = ["DYNAMICS", "PRIOR", "REWARD", "check_components", "check_prior_spaces", "kind_of", "probe_components"]

#: The kinds an argument can be told to be (:func:`kind_of`).
PRIOR, DYNAMICS, REWARD = "prior", "dynamics model", "reward"

#: What each argument should be, and how to say it.
EXPECTED = {
    "prior": (PRIOR, "a prior: an SB3 model (SAC, PPO, ...) or a PriorPolicy"),
    "addon_reward": (REWARD, "a reward r_R(obs (N, n), action (N, m), next_obs (N, n)) -> (N,)"),
    "dynamics": (DYNAMICS, "a dynamics model f(obs (N, n), action (N, m)) -> next_obs (N, n)"),
    "basic_reward": (REWARD, "a reward r(obs (N, n), action (N, m), next_obs (N, n)) -> (N,)"),
}

#: How each kind is recognised, for the messages.
LOOKS = {
    PRIOR: "a prior ({name}: an SB3 model or a PriorPolicy)",
    DYNAMICS: "a dynamics model: it takes (obs, action){signature}",
    REWARD: "a reward: it takes (obs, action, next_obs){signature}",
}


def _is_prior(obj: Any) -> bool:
    """A ``PriorPolicy`` or an SB3 model (SB3 is only looked at if something already imported it)."""
    if isinstance(obj, PriorPolicy):
        return True
    base_class = sys.modules.get("stable_baselines3.common.base_class")
    return base_class is not None and isinstance(obj, base_class.BaseAlgorithm)


def _signature(obj: Any) -> inspect.Signature | None:
    """The call signature of ``obj`` (an ``nn.Module``'s ``forward``), or ``None`` when Python cannot say."""
    target = obj.forward if isinstance(obj, torch.nn.Module) else obj
    try:
        return inspect.signature(target)
    except (TypeError, ValueError):
        return None


def _accepts(signature: inspect.Signature, count: int) -> bool:
    """Whether a call with ``count`` positional arguments binds to ``signature``."""
    try:
        signature.bind(*range(count))
    except TypeError:
        return False
    return True


def kind_of(obj: Any) -> str | None:
    """:data:`PRIOR`, :data:`DYNAMICS` or :data:`REWARD` where ``obj`` is plainly one, else ``None``.

    ``None``: not callable, or a signature that takes both 2 and 3 arguments, or none Python can read.

    Example:
        >>> kind_of(lambda obs, action: obs), kind_of(lambda obs, action, next_obs: obs[:, 0]), kind_of(lambda *a: 0)
        ('dynamics model', 'reward', None)
    """
    if _is_prior(obj):
        return PRIOR
    if is_stateful(obj):
        return DYNAMICS
    if not callable(obj):
        return None
    signature = _signature(obj)
    if signature is None:
        return None
    two, three = _accepts(signature, 2), _accepts(signature, 3)
    if two and not three:
        return DYNAMICS
    if three and not two:
        return REWARD
    return None


def _parameters(signature: inspect.Signature) -> str:
    """``(obs, action, *rest)``: the parameter names, without annotations or defaults."""
    star: dict[Any, str] = {inspect.Parameter.VAR_POSITIONAL: "*", inspect.Parameter.VAR_KEYWORD: "**"}
    return "(" + ", ".join(star.get(p.kind, "") + p.name for p in signature.parameters.values()) + ")"


def _looks(obj: Any, kind: str) -> str:
    signature = _signature(obj) if kind != PRIOR else None
    name = getattr(obj, "__name__", type(obj).__name__)
    where = f" (its signature: {name}{_parameters(signature)})" if signature is not None else ""
    return LOOKS[kind].format(name=type(obj).__name__, signature=where)


def _arg(name: str, names: Mapping[str, str] | None) -> str:
    """How the caller spells argument ``name``: ``names[name]`` (e.g. a command line's ``--addon``), else ``name=``."""
    return names[name] if names and name in names else f"{name}="


def _bare(name: str, names: Mapping[str, str] | None) -> str:
    return names[name] if names and name in names else name


def _swap_hint(name: str, kinds: Mapping[str, str | None], names: Mapping[str, str] | None) -> str:
    """Which other argument holds what ``name`` should (``"did you swap a and b?"``), or how to pass them."""
    wanted = EXPECTED[name][0]
    partners = [other for other, kind in kinds.items() if other != name and kind == wanted and EXPECTED[other][0] != kind]
    if partners:
        first, second = sorted((name, partners[0]), key=list(EXPECTED).index)
        return f"did you swap {_bare(first, names)} and {_bare(second, names)}?"
    if names:
        return "give each its own option (" + ", ".join(_arg(n, names) for n in EXPECTED) + ")"
    return "pass each by its keyword (prior=, addon_reward=, dynamics=, basic_reward=) to be sure which is which"


def _prefix(owner: str) -> str:
    return f"{owner}: " if owner else ""


def check_components(
    *,
    prior: Any,
    addon_reward: Any,
    dynamics: Any,
    basic_reward: Any = None,
    owner: str,
    prior_optional: bool = False,
    names: Mapping[str, str] | None = None,
    required: bool = True,
) -> None:
    """Refuse an argument that plainly is another argument's kind (a reward as ``dynamics=``, a model as a reward, ...).

    Nothing is called: the kinds come from what the objects are and their signatures (:func:`kind_of`);
    :func:`probe_components` then calls them.

    Args:
        prior: The ``prior=`` argument (``None`` allowed when ``prior_optional``: the ``"full"`` objective).
        addon_reward: The ``addon_reward=`` argument.
        dynamics: The ``dynamics=`` argument.
        basic_reward: The ``basic_reward=`` argument, or ``None``.
        owner: What was being built, for the message (``"ResidualMPPIWrapper"``, ``"TuningProblem"``, ...; ``""``:
            no prefix).
        prior_optional: Whether ``prior=None`` is allowed.
        names: How the caller spells each argument, e.g. ``{"addon_reward": "--addon"}`` on a command line
            (default: ``addon_reward=``).
        required: Whether ``prior``, ``addon_reward`` and ``dynamics`` must be given (``False``: check those given,
            as a :class:`~residual_mppi_gym.tuning.TuningProblem` of a task preset, which brings the rest).

    Raises:
        ComponentError: (a ``TypeError``) naming the argument, what it looks like, and the swap if another
            argument looks like what it should be.
    """
    given = {"prior": prior, "dynamics": dynamics, "addon_reward": addon_reward, "basic_reward": basic_reward}
    given = {name: value for name, value in given.items() if value is not None}
    kinds = {name: kind_of(value) for name, value in given.items()}
    # the rewards and the model first: a prior in their place is the clearest sign, and they name their partner
    for name in ("dynamics", "addon_reward", "basic_reward", "prior"):
        if name not in given:
            continue
        wanted, what = EXPECTED[name]
        kind, value = kinds[name], given[name]
        arg = _arg(name, names)
        if kind is not None and kind != wanted:
            raise ComponentError(f"{_prefix(owner)}{arg} looks like {_looks(value, kind)}, but {arg} must be {what}; "
                                 f"{_swap_hint(name, kinds, names)}")  # fmt: skip
        if name != "prior" and not callable(value) and not is_stateful(value):
            raise ComponentError(f"{_prefix(owner)}{arg} must be {what}, got a {type(value).__name__}, which is not callable")
    for name in ("prior", "addon_reward", "dynamics") if required else ():
        if name not in given and not (name == "prior" and prior_optional):
            raise ComponentError(f"{_prefix(owner)}{_arg(name, names)} is required: {EXPECTED[name][1]}")


def _probe_rows(
    observation_space: gym.spaces.Box, action_space: gym.spaces.Box, dtype: torch.dtype, device: torch.device | str
) -> tuple[torch.Tensor, torch.Tensor]:
    """Two rows ``(2, n)``, ``(2, m)`` inside the spaces: zeros clipped to the observation bounds, the actions' centre."""
    n, m = observation_space.shape[0], action_space.shape[0]
    low, high = observation_space.low, observation_space.high
    obs = torch.as_tensor(np.clip(np.zeros(n), low, high), dtype=dtype, device=device).expand(2, n)
    act = torch.as_tensor((action_space.low + action_space.high) / 2.0, dtype=dtype, device=device).expand(2, m)
    return obs, act


def _shape(value: Any) -> Any:
    return tuple(value.shape) if isinstance(value, torch.Tensor) else type(value).__name__


def _call(owner: str, name: str, names: Mapping[str, str] | None, fn: Callable[..., Any], *args: torch.Tensor) -> Any:
    """``fn(*args)``; a ``TypeError`` of the call itself (wrong arguments) becomes a :class:`ComponentError` naming ``name``."""
    call = "f(obs, action)" if len(args) == 2 else "r(obs, action, next_obs)"
    try:
        return fn(*args)
    except TypeError as exc:
        raise ComponentError(
            f"{_prefix(owner)}{_arg(name, names)} failed when called as {call} on two probe rows of the env's spaces "
            f"({type(exc).__name__}: {exc}); it must be {EXPECTED[name][1]}"
        ) from exc
    except RuntimeError as exc:  # torch's shape errors: a model or reward of other dimensions than the env's
        shapes = ", ".join(f"{tuple(a.shape)}" for a in args)
        raise ShapeError(
            f"{_prefix(owner)}{_arg(name, names)} failed when called as {call} on two probe rows of the env's spaces "
            f"(shapes {shapes}): {type(exc).__name__}: {exc}. Is it made for this env's observations and actions?"
        ) from exc


def check_model_spaces(
    dynamics: Any, observation_space: gym.spaces.Box, action_space: gym.spaces.Box, *, owner: str = ""
) -> None:
    """A model that states its spaces (``MLPDynamics``, ...) must have been made for the env's shapes.

    Raises:
        SpaceMismatchError: naming both shapes (e.g. a shipped model of another env).
    """
    for what, expected in (("observation", observation_space), ("action", action_space)):
        space = getattr(dynamics, f"{what}_space", None)
        if isinstance(space, gym.spaces.Box) and tuple(space.shape) != tuple(expected.shape):
            raise SpaceMismatchError(
                f"{_prefix(owner)}the dynamics model ({type(dynamics).__name__}) was made for {what}s of shape "
                f"{tuple(space.shape)}, but the env's {what} space has shape {tuple(expected.shape)}: is it a model "
                "of another env?"
            )


def probe_components(
    observation_space: gym.spaces.Box,
    action_space: gym.spaces.Box,
    dynamics: Any,
    addon_reward: Any,
    dtype: torch.dtype,
    *,
    basic_reward: Any = None,
    owner: str = "ResidualMPPIWrapper",
    device: torch.device | str = "cpu",
    names: Mapping[str, str] | None = None,
) -> None:
    """Call a plain dynamics model and the rewards once on two rows of the (flat) spaces; fail clearly on bad shapes.

    Args:
        observation_space: The planner's flat observation ``Box`` ``(n,)``.
        action_space: The action ``Box`` ``(m,)``.
        dynamics: The model (a stateful one is not called: it needs the env's state).
        addon_reward: ``r_R`` on flat rows.
        dtype: The planner's dtype.
        basic_reward: ``r`` on flat rows, or ``None``.
        owner: What was being built, for the message.
        device: The planner's device (the probe rows are made there).
        names: How the caller spells each argument (:func:`check_components`).

    Raises:
        ShapeError: the model's output is not ``(2, n)`` or a reward's not ``(2,)``; when the shape is the other
            kind's (a model returning ``(2,)``, a reward ``(2, n)``) the message says the two look swapped.
        ComponentError: a call failed on its arguments (a ``TypeError``): not the callable the argument names.
        SpaceMismatchError: the model states other spaces than the env's (``MLPDynamics`` of another env).
    """
    n, m = observation_space.shape[0], action_space.shape[0]
    check_model_spaces(dynamics, observation_space, action_space, owner=owner)
    obs, act = _probe_rows(observation_space, action_space, dtype, device)
    with torch.inference_mode():
        next_obs = obs
        if not is_stateful(dynamics):
            next_obs = _call(owner, "dynamics", names, dynamics, obs, act)
            if not isinstance(next_obs, torch.Tensor) or next_obs.shape != (2, n):
                got = _shape(next_obs)
                hint = "Is the model made for this env?"
                if got == (2,):
                    hint = (
                        "It returned one value per row, as a reward does: "
                        f"did you swap {_bare('addon_reward', names)} and {_bare('dynamics', names)}?"
                    )
                raise ShapeError(
                    f"{_prefix(owner)}{_arg('dynamics', names)} f(obs, action) must map (N, {n}) observations and "
                    f"(N, {m}) actions to (N, {n}); for N=2 it returned {got}. {hint}"
                )
        rewards = [("addon_reward", addon_reward)] + ([("basic_reward", basic_reward)] if basic_reward is not None else [])
        for name, reward_fn in rewards:
            reward = _call(owner, name, names, reward_fn, obs, act, next_obs)
            if not isinstance(reward, torch.Tensor) or reward.shape != (2,):
                got = _shape(reward)
                hint = ""
                if got == (2, n) and kind_of(reward_fn) != REWARD:
                    first, second = _bare(name, names), _bare("dynamics", names)
                    hint = f": it returned (N, n) rows, as a dynamics model does; did you swap {first} and {second}?"
                raise ShapeError(
                    f"{_prefix(owner)}{_arg(name, names)} r(obs, action, next_obs) must return shape (N,) = (2,) for N=2 "
                    f"rows, got {got}{hint}"
                )


def check_prior_spaces(
    prior: PriorPolicy,
    observation_space: gym.spaces.Box,
    action_space: gym.spaces.Box,
    *,
    owner: str,
    names: Mapping[str, str] | None = None,
) -> None:
    """A prior that states its spaces must read the env's observations and emit its actions (shapes).

    Raises:
        SpaceMismatchError: naming the argument and both shapes (e.g. the prior of another env).
    """
    stated = {"observation": prior.observation_space, "action": prior.action_space}
    for what, expected in (("observation", observation_space), ("action", action_space)):
        space = stated[what]
        if isinstance(space, gym.spaces.Box) and tuple(space.shape) != tuple(expected.shape):
            raise SpaceMismatchError(
                f"{_prefix(owner)}{_arg('prior', names)} was made for {what}s of shape {tuple(space.shape)}, but the env's "
                f"{what} space has shape {tuple(expected.shape)}: is it the prior of another env?"
            )
