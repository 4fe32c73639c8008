"""The observation statistics (SB3's ``VecNormalize``) an SB3 prior reads its observations through.

SB3's usual recipe trains under ``VecNormalize(venv, norm_obs=True)``: the networks then only ever
see ``clip((x − mean) / sqrt(var + ε), ±clip_obs)``. The planner hands a prior raw observations, so
an :class:`~residual_mppi_gym.priors.SB3Prior` of such a model must normalize them itself with the
statistics it was trained under, or it plans on inputs it never saw (on Pendulum a PPO under
``VecNormalize`` scores −209 with its statistics, −1187 without).

Where the statistics come from (:func:`resolve_statistics`), first match wins:

1. ``vec_normalize=`` given: that ``VecNormalize``;
2. else the model's own env: ``model.get_env()`` is (or wraps) a ``VecNormalize`` — the model
   object a user just trained still holds it — and SB3's ``unwrap_vec_normalize`` finds it;
3. else none: the networks read raw observations.

Either way the prior keeps a **frozen copy** (:func:`frozen_copy`): ``training=False``,
``norm_reward=False``, the observation statistics deep-copied over a stats-only env, so stepping
the user's env further (or training on) changes neither the prior nor the user's objects. A
``VecNormalize`` with ``norm_obs=False`` normalizes nothing and is dropped (nothing is lost).

Example:
    >>> from stable_baselines3 import PPO
    >>> from stable_baselines3.common.env_util import make_vec_env
    >>> from stable_baselines3.common.vec_env import VecNormalize
    >>> venv = VecNormalize(make_vec_env("Pendulum-v1", n_envs=1, seed=0))
    >>> stats, source = resolve_statistics(PPO("MlpPolicy", venv, seed=0, device="cpu"), None)
    >>> source, stats.training, stats is venv
    ('model.get_env()', False, False)
"""

from __future__ import annotations

import copy
import functools
from typing import Any

from residual_mppi_gym.errors import SpaceMismatchError

#: ``resolve_statistics``'s source for ``vec_normalize=``.
FROM_ARGUMENT = "vec_normalize="
#: ``resolve_statistics``'s source for the model's own env.
FROM_MODEL_ENV = "model.get_env()"


def require_vec_normalize(obj: Any, what: str = "vec_normalize") -> Any:
    """``obj`` if it is an SB3 ``VecNormalize``, else a ``TypeError`` saying what arrived.

    Args:
        obj: The candidate.
        what: The argument's name, for the message.
    """
    from stable_baselines3.common.vec_env import VecNormalize

    if not isinstance(obj, VecNormalize):
        hint = (
            " (a path: load it with residual_mppi_gym.assets.load_vec_normalize(path, trusted=True) first)"
            if isinstance(obj, (str, bytes)) or hasattr(obj, "__fspath__")
            else ""
        )
        raise TypeError(
            f"{what} must be a stable_baselines3 VecNormalize (the statistics the model was trained under), "
            f"got {type(obj).__name__}{hint}"
        )
    return obj


def frozen_copy(vec_normalize: Any) -> Any | None:
    """A frozen ``VecNormalize`` holding a copy of ``vec_normalize``'s observation statistics.

    The copy wraps a ``DummyVecEnv`` of stats-only envs of the same spaces (it can normalize, not
    step), with ``training=False`` and ``norm_reward=False``; the original is left as it is.

    Returns:
        The copy, or ``None`` when ``vec_normalize.norm_obs`` is false (no statistics to apply).
    """
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    from residual_mppi_gym.priors.statistics_files import StatsOnlyEnv

    vec = require_vec_normalize(vec_normalize)
    if not vec.norm_obs:
        return None
    stub = functools.partial(StatsOnlyEnv, vec.observation_space, vec.action_space)
    frozen = VecNormalize(
        DummyVecEnv([stub]),
        training=False,
        norm_obs=True,
        norm_reward=False,
        clip_obs=float(vec.clip_obs),
        clip_reward=float(vec.clip_reward),
        gamma=float(vec.gamma),
        epsilon=float(vec.epsilon),
        norm_obs_keys=None if vec.norm_obs_keys is None else list(vec.norm_obs_keys),
    )
    frozen.obs_rms = copy.deepcopy(vec.obs_rms)
    frozen.ret_rms = copy.deepcopy(vec.ret_rms)
    return frozen


def model_statistics(model: Any) -> Any | None:
    """The ``VecNormalize`` the model's env is or wraps (SB3's ``unwrap_vec_normalize``), else ``None``."""
    from stable_baselines3.common.vec_env import unwrap_vec_normalize

    get_env = getattr(model, "get_env", None)
    env = get_env() if callable(get_env) else None
    return None if env is None else unwrap_vec_normalize(env)


def resolve_statistics(model: Any, vec_normalize: Any | None) -> tuple[Any | None, str | None]:
    """The frozen statistics an SB3 prior of ``model`` normalizes with, and where they came from.

    Args:
        model: The SB3 model.
        vec_normalize: ``VecNormalize`` given by the caller, or ``None`` (then the model's env's).

    Returns:
        ``(frozen VecNormalize or None, source)``: source :data:`FROM_ARGUMENT`,
        :data:`FROM_MODEL_ENV`, or ``None`` (no statistics).

    Raises:
        TypeError: ``vec_normalize`` is not a ``VecNormalize``.
        SpaceMismatchError: its observation space is not the model's.
    """
    source = FROM_ARGUMENT if vec_normalize is not None else FROM_MODEL_ENV
    found = vec_normalize if vec_normalize is not None else model_statistics(model)
    if found is None:
        return None, None
    frozen = frozen_copy(require_vec_normalize(found, source))
    if frozen is None:
        return None, None
    expected = model.observation_space
    if frozen.observation_space != expected:
        raise SpaceMismatchError(
            f"the VecNormalize of {source} normalizes observations in {frozen.observation_space}, but the model reads "
            f"{expected}: pass the statistics the model was trained under"
        )
    return frozen, source
