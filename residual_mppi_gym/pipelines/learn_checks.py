"""What :func:`~residual_mppi_gym.pipelines.learn_dynamics.learn_dynamics` refuses before it collects anything.

An env whose actions are not a ``Box`` (:func:`check_learnable`), a prior made for other spaces, and ``steps`` too
small for the held-out split (:func:`split_sizes`).
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from residual_mppi_gym.errors import SpaceMismatchError, UnsupportedSpaceError
from residual_mppi_gym.priors.base import check_same_box
from residual_mppi_gym.spaces.codec import observation_codec


def _space_text(space: Any) -> str:
    if isinstance(space, gym.spaces.Dict):
        return "Dict(" + ", ".join(f"{k}: {getattr(v, 'shape', v)}" for k, v in space.spaces.items()) + ")"
    return f"{type(space).__name__}{getattr(space, 'shape', '')}"


def check_learnable(env: gym.Env, prior: Any) -> None:
    """Refuse an env :func:`learn_dynamics` cannot learn a model of, or a prior made for other spaces.

    Raises:
        UnsupportedSpaceError: the env's actions are not a ``Box`` (e.g. ``Discrete``), or its
            observations neither a ``Box`` nor a ``Dict`` of them.
        SpaceMismatchError: the prior's observation or action space differs from the env's.
        TypeError: the prior has no ``predict``.
    """
    if not isinstance(env.action_space, gym.spaces.Box):
        raise UnsupportedSpaceError(
            "learn_dynamics learns a model for continuous control: the env's action space must be a gymnasium.spaces.Box, "
            f"got {env.action_space}. Residual-MPPI perturbs actions with Gaussian noise, which a "
            f"{type(env.action_space).__name__} space cannot take: use an env with continuous (Box) actions"
        )
    if not isinstance(env.observation_space, gym.spaces.Box):
        observation_codec(env.observation_space, "env observation space")  # a Dict of Boxes, or a clear error
    if not callable(getattr(prior, "predict", None)):
        raise TypeError(f"the prior must have SB3's predict(obs, deterministic=...), got {type(prior).__name__}")
    hint = "give the prior trained on this env (--prior), or the env it was trained on (--env-id, --env-kwargs)"
    obs, prior_obs = env.observation_space, getattr(prior, "observation_space", None)
    if prior_obs is not None:
        if isinstance(obs, gym.spaces.Dict):
            same = isinstance(prior_obs, gym.spaces.Dict) and (
                {k: s.shape for k, s in prior_obs.spaces.items()} == {k: s.shape for k, s in obs.spaces.items()}
            )
        else:
            same = type(prior_obs) is type(obs) and prior_obs.shape == obs.shape
        if not same:
            raise SpaceMismatchError(
                f"the prior was made for observations {_space_text(prior_obs)}, the env has {_space_text(obs)}: {hint}"
            )
    prior_act = getattr(prior, "action_space", None)
    if prior_act is not None:
        if not isinstance(prior_act, gym.spaces.Box):
            raise SpaceMismatchError(f"the prior acts in {prior_act}, the env in {env.action_space}: {hint}")
        try:
            check_same_box(env.action_space, prior_act, "the prior's actions vs the env's")
        except SpaceMismatchError as exc:
            raise SpaceMismatchError(f"{exc}: {hint}") from None


def split_sizes(steps: int, held_out: float | int, horizon: int) -> tuple[int, int]:
    """``(training, held-out)`` transitions of ``steps`` in all.

    Args:
        steps: Transitions to collect in all.
        held_out: A share of ``steps`` (a float in (0, 1)) or a number of transitions (an int).
        horizon: ``H``: each part must hold at least one window of ``H`` steps.

    Raises:
        ValueError: bad values, or ``steps`` too small for the split (saying the least that fits).

    Example:
        >>> split_sizes(1000, 0.2, 8), split_sizes(1000, 300, 8)
        ((800, 200), (700, 300))
    """
    if isinstance(steps, bool) or not isinstance(steps, (int, np.integer)) or steps < 1:
        raise ValueError(f"steps must be an integer >= 1 (transitions to collect), got {steps!r}")
    if isinstance(held_out, bool) or not isinstance(held_out, (int, float, np.integer, np.floating)):
        raise ValueError(f"held_out must be a share of steps (0 < x < 1) or a number of transitions, got {held_out!r}")
    if isinstance(held_out, (float, np.floating)):
        if not 0 < held_out < 1:
            raise ValueError(f"held_out as a share of steps must lie in (0, 1), got {held_out}")

        share = float(held_out)
        heldout = round(share * steps)
        least = next(s for s in range(2, 10**9) if round(share * s) >= horizon and s - round(share * s) >= horizon)
        fix = f"give steps >= {least}"
    else:
        if held_out < 1:
            raise ValueError(f"held_out as a number of transitions must be >= 1, got {held_out}")
        heldout = int(held_out)
        fix = f"give steps >= {heldout + horizon}" if heldout >= horizon else f"give held_out >= {horizon}"
    train = int(steps) - heldout
    if heldout < horizon or train < horizon:
        raise ValueError(
            f"steps={steps} is too small for the held-out split: it leaves {max(train, 0)} training and {heldout} held-out "
            f"transitions, and each part needs at least one window of horizon={horizon} steps; {fix} "
            "(or lower the horizon)"
        )
    return train, heldout
