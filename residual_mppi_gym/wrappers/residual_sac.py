"""Residual-SAC's env side: a residual policy on top of a prior, and RQL's augmented reward.

Residual-SAC (the paper's RL baseline, Sec. 4.1; RQL, Li et al., NeurIPS 2023) trains a new
policy on the augmented MDP ``(X, U, ω′·log π(u|x) + r_R, p)`` (Sec. 2.1), which needs the prior
``π`` but not its reward. Following the paper's "Residual-SAC Training" appendix (residual policy
learning, Silver et al. 2018) the new policy outputs an *additive correction* to the prior's
action. Both pieces are Gymnasium wrappers, so a stock SB3 SAC trains on them:

* :class:`RQLRewardWrapper` (inner) returns ``ω′·log π(u|x) + r_R(x, u, x′)`` for the action ``u``
  it receives — the action the env executes — and ``x`` the observation that action was taken
  in. The log-likelihood is the prior's (:meth:`~residual_mppi_gym.priors.PriorPolicy.log_prob`,
  SB3's distributions, one batched ``(1, n), (1, m)`` call as the planner makes for its ``K·B``
  rows); a squashed (SAC/TQC) prior scores an action at the bound as if it were
  ``boundary_eps`` inside it, as the planner scores its clamped samples.
* :class:`ResidualActionWrapper` (outer) exposes the residual's action space and executes
  ``u = clip(mode π(x) + a, low, high)``.

``ResidualActionWrapper(RQLRewardWrapper(env, ...), ...)`` therefore scores ``log π`` at the
**executed** action, prior plus residual after the clip: the action whose consequences the
critic learns, and the one the augmented MDP's policy takes. Not at the residual ``a`` (which is
no action of the prior's action space) and not at the unclipped sum (an action never executed,
possibly outside the support).

:class:`ResidualPolicy` is the trained result as a policy of the env's own action space
(``predict``: the prior's mode plus the residual SAC's deterministic action, clipped), for
evaluation next to any other policy.

Example:
    >>> import gymnasium as gym
    >>> import numpy as np
    >>> from stable_baselines3 import SAC
    >>> from residual_mppi_gym.priors import SB3Prior
    >>> prior = SB3Prior(SAC("MlpPolicy", "Pendulum-v1", seed=0))
    >>> addon = lambda x, u, x1: -(u**2).sum(-1)
    >>> env = ResidualActionWrapper(RQLRewardWrapper(gym.make("Pendulum-v1"), prior, addon, prior_weight=0.1), prior)
    >>> env.action_space
    Box(-4.0, 4.0, (1,), float32)
    >>> _ = env.reset(seed=0)
    >>> _, reward, _, _, info = env.step(np.zeros(1, dtype=np.float32))  # no correction: the prior's mode
    >>> bool(np.allclose(info["executed_action"], info["prior_action"]))
    True
    >>> bool(np.isclose(reward, 0.1 * info["prior_log_prob"] + info["addon_reward"]))
    True
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np
import torch

from residual_mppi_gym.errors import SpaceMismatchError
from residual_mppi_gym.priors.adapt import as_prior
from residual_mppi_gym.priors.base import PriorPolicy, require_box
from residual_mppi_gym.types import DictRewardFn, RewardFn
from residual_mppi_gym.utils.finite import require_finite_action
from residual_mppi_gym.wrappers.common import AddonTransitionWrapper


def residual_space(action_space: gym.spaces.Box, scale: float) -> gym.spaces.Box:
    """The residual's Box: ``±scale·(high − low)/2`` around zero (float32, SB3's actions).

    ``scale`` is in SB3's normalized units: ``1`` reaches half the action range from the prior's
    action, ``2`` (the default of :class:`ResidualActionWrapper`) every action from every prior action.

    Raises:
        ValueError: a non-positive ``scale`` or an unbounded action space.
    """
    box = require_box(action_space, "env action space")
    if not scale > 0:
        raise ValueError(f"residual scale must be positive, got {scale}")
    if not (np.all(np.isfinite(box.low)) and np.all(np.isfinite(box.high))):
        raise ValueError(f"a residual needs a bounded action space to be scaled to, got low={box.low}, high={box.high}")
    bound = (scale * (box.high.astype(np.float64) - box.low) / 2.0).astype(np.float32)
    return gym.spaces.Box(-bound, bound, dtype=np.float32)


def _rows(obs: Any) -> torch.Tensor | dict[str, torch.Tensor]:
    """One observation as a batch of one: ``(1, n)`` or ``{key: (1, *shape_k)}`` float32 tensors."""
    if isinstance(obs, Mapping):
        return {k: torch.as_tensor(np.asarray(v), dtype=torch.float32).unsqueeze(0) for k, v in obs.items()}
    return torch.as_tensor(np.asarray(obs), dtype=torch.float32).reshape(1, -1)


class ResidualPolicy:
    """``u = clip(mode π(x) + a(x), low, high)``: a residual policy on a prior, in the env's action space.

    Args:
        residual: The residual policy: anything with SB3's ``predict`` (a SAC trained on a
            :class:`ResidualActionWrapper`), acting in the residual's space.
        prior: The prior (a :class:`~residual_mppi_gym.priors.PriorPolicy` or an SB3 model).
        action_space: The env's action space (the clip's bounds).
    """

    def __init__(self, residual: Any, prior: Any, action_space: gym.spaces.Box) -> None:
        if not callable(getattr(residual, "predict", None)):
            raise TypeError(f"residual must have SB3's predict(obs, deterministic=...), got {type(residual).__name__}")
        self.residual = residual
        self.prior: PriorPolicy = as_prior(prior)
        self.action_space = require_box(action_space, "env action space")

    def compose(self, prior_action: np.ndarray, residual: np.ndarray) -> np.ndarray:
        """``clip(prior_action + residual)`` in the env's dtype.

        Raises:
            NonFiniteActionError: the prior's action or the residual is not finite (``np.clip``
                keeps a NaN: it would be the action).
        """
        require_finite_action(prior_action, "the prior's mode (ResidualPolicy)")
        require_finite_action(residual, "the residual policy's action (ResidualPolicy)")
        out = np.clip(np.asarray(prior_action, dtype=np.float64) + residual, self.action_space.low, self.action_space.high)
        return np.asarray(out, dtype=self.action_space.dtype)

    def prior_action(self, observation: Any) -> np.ndarray:
        """The prior's mode at one observation: ``(m,)``."""
        return self.prior.mode(_rows(observation))[0].double().numpy()  # type: ignore[arg-type]

    def predict(
        self, observation: Any, state: Any = None, episode_start: Any = None, deterministic: bool = True
    ) -> tuple[np.ndarray, None]:
        """SB3's ``predict`` for one observation: the executed action ``(m,)`` (``deterministic``: the residual's mode)."""
        residual, _ = self.residual.predict(observation, deterministic=deterministic)
        return self.compose(self.prior_action(observation), np.asarray(residual, dtype=np.float64).reshape(-1)), None

    def __call__(self, observation: Any) -> np.ndarray:
        """The deterministic executed action at one observation."""
        return self.predict(observation, deterministic=True)[0]


class ResidualActionWrapper(AddonTransitionWrapper, gym.utils.RecordConstructorArgs):
    """Act with a residual ``a``: execute ``clip(mode π(x) + a, low, high)``.

    ``info`` gains ``prior_action`` (the prior's mode at ``x``), ``residual_action`` (``a``) and
    ``executed_action`` (what the env received, which
    :func:`~residual_mppi_gym.eval.episodes.run_episode` scores the add-on on).

    A residual, a prior's mode or an executed action that is not finite raises
    :class:`~residual_mppi_gym.errors.NonFiniteActionError` and nothing is executed (``np.clip``
    keeps a NaN).

    Args:
        env: The env (usually a :class:`RQLRewardWrapper`).
        prior: The prior (a :class:`~residual_mppi_gym.priors.PriorPolicy` or an SB3 model)
            whose action space is the env's.
        scale: The residual's range, see :func:`residual_space`.
    """

    def __init__(self, env: gym.Env[Any, Any], prior: Any, scale: float = 2.0) -> None:
        gym.utils.RecordConstructorArgs.__init__(self, prior=prior, scale=scale)
        gym.Wrapper.__init__(self, env)
        self.prior = as_prior(prior)
        box = require_box(env.action_space, "env action space")
        if self.prior.action_space.shape != box.shape:
            raise SpaceMismatchError(
                f"the prior acts in shape {self.prior.action_space.shape}, the env in {box.shape}: they must be the same space"
            )
        self.env_action_space = box
        self.action_space = residual_space(box, scale)
        self.scale = float(scale)

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:  # noqa: D102
        obs = self.step_start()
        residual = require_finite_action(action, "the residual action given to ResidualActionWrapper.step")
        residual = np.asarray(residual, dtype=np.float64).reshape(self.action_space.shape)
        prior_action = self.prior.mode(_rows(obs))[0].double().numpy()  # type: ignore[arg-type]
        require_finite_action(prior_action, "the prior's mode (ResidualActionWrapper)")
        executed = np.clip(prior_action + residual, self.env_action_space.low, self.env_action_space.high)
        executed = executed.astype(self.env_action_space.dtype)
        require_finite_action(executed, "the executed action (ResidualActionWrapper)")
        next_obs, reward, terminated, truncated, info = self.env.step(executed)
        self.step_end(next_obs)
        info = dict(info)
        info.update(prior_action=prior_action, residual_action=residual, executed_action=executed)
        return next_obs, reward, terminated, truncated, info


class RQLRewardWrapper(AddonTransitionWrapper, gym.utils.RecordConstructorArgs):
    """Return RQL's augmented reward ``ω′·log π(u|x) + r_R(x, u, x′)``; the env's own reward only in ``info``.

    ``info`` gains ``basic_reward`` (the env's ``r``, never part of the returned reward: the
    augmented MDP does not know it), ``addon_reward`` (``r_R``) and ``prior_log_prob`` (``log π(u|x)``).

    Args:
        env: The env; its action space is the prior's.
        prior: The prior (a :class:`~residual_mppi_gym.priors.PriorPolicy` or an SB3 model).
        addon_reward: ``r_R(obs, action, next_obs) -> (N,)``, batched torch, evaluated on one
            transition (a Dict env's reward receives dicts, as in
            :class:`~residual_mppi_gym.wrappers.AddonRewardWrapper`).
        prior_weight: ``ω′``.
    """

    def __init__(self, env: gym.Env[Any, Any], prior: Any, addon_reward: RewardFn | DictRewardFn, prior_weight: float) -> None:
        gym.utils.RecordConstructorArgs.__init__(self, prior=prior, addon_reward=addon_reward, prior_weight=prior_weight)
        gym.Wrapper.__init__(self, env)
        if not callable(addon_reward):
            raise TypeError(f"addon_reward must be callable (obs, action, next_obs) -> (N,), got {type(addon_reward).__name__}")
        if not np.isfinite(prior_weight) or prior_weight < 0:
            raise ValueError(f"prior_weight ω′ must be finite and non-negative, got {prior_weight}")
        self.prior = as_prior(prior)
        self.set_addon_reward(addon_reward)
        self.prior_weight = float(prior_weight)

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:  # noqa: D102
        obs = self.step_start()
        require_finite_action(action, "the action given to RQLRewardWrapper.step")
        next_obs, reward, terminated, truncated, info = self.env.step(action)
        u = torch.as_tensor(np.asarray(action), dtype=torch.float32).reshape(1, -1)
        log_prob = float(self.prior.log_prob(_rows(obs), u)[0])  # type: ignore[arg-type]
        addon = self.transition_addon(obs, action, next_obs)
        self.step_end(next_obs)
        info = dict(info)
        info.update(basic_reward=float(reward), addon_reward=addon, prior_log_prob=log_prob)
        return next_obs, self.prior_weight * log_prob + addon, terminated, truncated, info
