"""Residual-MPPI (the paper's Algorithm 1), batched over samples and observations.

The planner knows nothing of Gymnasium environments: it takes an action ``Box`` for the
bounds and batched torch callables for the prior, the model and the rewards.

One call of :meth:`ResidualMPPI.plan_batch`, for ``B`` observations at once:

1. **Nominal** (Alg. 1 l.1–3): ``û_t = argmax π(·|x_t)``, ``x_{t+1} = F(x_t, û_t)``.
2. **Sample** (l.5): ``ε ~ N(0, Σ)``, shape ``(T, B, K, m)``; sample 0 is the nominal
   when ``include_nominal``; ``u = clip(û + ε)`` and ``ε ← u − û``.
3. **Roll out and score** (l.6–8), looping over the horizon only, all ``B·K`` rows in one
   batch: ``S_k = Σ_t γ^t r(x_t, u_t, x_{t+1}) − λ Σ_t û_tᵀΣ⁻¹ε_t``.
4. **Weight** (l.9–12): ``w = softmax((S − max S)/λ)`` over the best ``top_ratio`` share.
5. **Update** (l.13–14): ``Û ← Û + Σ_k w_k ε_k``.

Samples whose model state, observation or score is not finite get no weight; if a row
has none left, its nominal (the prior's own actions) is returned and ``info.fallback`` says so.
"""

from __future__ import annotations

import functools
import time
from dataclasses import asdict, dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from residual_mppi_gym.dynamics.base import as_stateful
from residual_mppi_gym.errors import NonFiniteActionError, PriorError, ShapeError, SpaceMismatchError
from residual_mppi_gym.nn.scope import precision as network_precision
from residual_mppi_gym.nn.scope import warn_if_slow
from residual_mppi_gym.planner.config import MPPIConfig
from residual_mppi_gym.planner.objectives import Objective, build_objective
from residual_mppi_gym.priors.base import PriorPolicy, check_same_box, require_box
from residual_mppi_gym.types import RewardFn

Tensor = torch.Tensor


def _in_config_precision(method: Any) -> Any:
    """Run a planning method with the network forwards in ``self.config.precision`` (``MPPIConfig.precision``)."""

    @functools.wraps(method)
    def wrapped(self: ResidualMPPI, *args: Any, **kwargs: Any) -> Any:
        with network_precision(self.config.precision):
            return method(self, *args, **kwargs)

    return wrapped


@dataclass(frozen=True)
class PlanDiagnostics:
    """Diagnostics of one plan for one observation (what a wrapper puts in ``info["plan"]``).

    Equality ignores ``planning_ms``: two plans are equal when they planned the same, however
    long it took (so seeded episodes compare equal, as ``check_env`` requires).

    Attributes:
        planning_ms: Wall-clock time of the planning call (ms).
        effective_sample_size: ``1/Σ_k w_k²``.
        best_score: ``max_k S_k`` (``-inf`` if no sample was valid).
        mean_score: Mean of ``S_k`` over valid samples.
        valid_fraction: Share of samples with finite states and scores.
        fallback: True when no sample was valid and the nominal (prior) action was returned.
        prior_action: ``(m,)`` the first nominal action.
        action: ``(m,)`` the first planned action.
    """

    planning_ms: float = field(compare=False)
    effective_sample_size: float
    best_score: float
    mean_score: float
    valid_fraction: float
    fallback: bool
    prior_action: np.ndarray = field(compare=False)
    action: np.ndarray = field(compare=False)

    def as_dict(self) -> dict[str, Any]:
        """A plain dict (e.g. for logging)."""
        return asdict(self)


@dataclass(frozen=True)
class PlanInfo:
    """Diagnostics of one planning call, one entry per observation in the batch.

    Attributes:
        planning_ms: Wall-clock time of the whole call (ms).
        effective_sample_size: ``(B,)`` ``1/Σ_k w_k²`` (1 = one sample took all weight).
        best_score: ``(B,)`` ``max_k S_k`` (``-inf`` if no sample was valid).
        mean_score: ``(B,)`` mean of ``S_k`` over valid samples.
        valid_fraction: ``(B,)`` share of samples with finite states and scores.
        fallback: ``(B,)`` True where no sample was valid and the nominal was returned.
        prior_action: ``(B, m)`` the first nominal action (the prior's action).
        action: ``(B, m)`` the first planned action.
    """

    planning_ms: float
    effective_sample_size: np.ndarray
    best_score: np.ndarray
    mean_score: np.ndarray
    valid_fraction: np.ndarray
    fallback: np.ndarray
    prior_action: np.ndarray
    action: np.ndarray

    def row(self, index: int = 0) -> PlanDiagnostics:
        """The diagnostics of observation ``index``."""
        return PlanDiagnostics(
            planning_ms=self.planning_ms,
            effective_sample_size=float(self.effective_sample_size[index]),
            best_score=float(self.best_score[index]),
            mean_score=float(self.mean_score[index]),
            valid_fraction=float(self.valid_fraction[index]),
            fallback=bool(self.fallback[index]),
            prior_action=self.prior_action[index].copy(),
            action=self.action[index].copy(),
        )


class ResidualMPPI:
    """The Residual-MPPI planner.

    Example:
        >>> import torch, gymnasium as gym
        >>> from residual_mppi_gym import MPPIConfig, ResidualMPPI
        >>> from residual_mppi_gym.priors import TorchPrior
        >>> space = gym.spaces.Box(-1.0, 1.0, (1,))
        >>> prior = TorchPrior(lambda x: torch.distributions.Normal(-0.5 * x, 0.3), action_space=space)
        >>> planner = ResidualMPPI(
        ...     prior=prior,
        ...     dynamics=lambda x, u: x + 0.1 * u,
        ...     addon_reward=lambda x, u, x1: -((x1 - 1.0) ** 2).sum(-1),
        ...     action_space=space,
        ...     config=MPPIConfig(horizon=4, samples=256, noise_std=0.3, temperature=0.1, prior_weight=0.1),
        ... )
        >>> planner.plan([0.0]).shape, planner.plan_sequence([0.0]).shape
        ((1,), (4, 1))

    Args:
        prior: The prior policy (``None`` only for ``objective="full"``).
        dynamics: ``f(obs, act) -> next_obs`` on ``(N, n), (N, m)``, or a
            :class:`~residual_mppi_gym.types.StatefulDynamics`.
        addon_reward: ``r_R(obs, act, next_obs) -> (N,)``.
        action_space: The env's action ``Box``; samples are clipped to its bounds.
        config: Planning hyperparameters.
        basic_reward: ``r(obs, act, next_obs) -> (N,)``, needed by guided/full/valued.
        observation_space: Optional observation ``Box`` to check observations against.
    """

    def __init__(
        self,
        prior: PriorPolicy | None,
        dynamics: Any,
        addon_reward: RewardFn,
        action_space: gym.Space,
        config: MPPIConfig | None = None,
        basic_reward: RewardFn | None = None,
        observation_space: gym.Space | None = None,
    ) -> None:
        self.config = config = config if config is not None else MPPIConfig()
        if not isinstance(config, MPPIConfig):
            raise TypeError(f"config must be an MPPIConfig, got {type(config).__name__}")
        self.action_space = require_box(action_space, "env action space")
        if len(self.action_space.shape) != 1:
            raise SpaceMismatchError(f"the action space must be 1-D (m,), got shape {self.action_space.shape}")
        if prior is not None:
            if not isinstance(prior, PriorPolicy):
                raise TypeError(
                    f"prior must be a PriorPolicy (e.g. SB3Prior(model), TorchPrior(fn, ...)), got {type(prior).__name__}"
                )
            check_same_box(self.action_space, prior.action_space, "prior action space vs env action space")
            prior_obs = prior.observation_space
            if observation_space is not None and prior_obs is not None and prior_obs.shape != observation_space.shape:
                raise SpaceMismatchError(
                    f"prior observation space has shape {prior_obs.shape} but the env's has {observation_space.shape}"
                )
        self.observation_space = observation_space
        self.prior = prior
        self.dynamics = as_stateful(dynamics)
        self.objective: Objective = build_objective(
            config.objective,
            addon_reward=addon_reward,
            prior=prior,
            basic_reward=basic_reward,
            prior_weight=config.prior_weight,
            basic_weight=config.basic_weight,
        )
        self.m = int(self.action_space.shape[0])
        if len(config.noise_std) not in (1, self.m):
            raise SpaceMismatchError(
                f"MPPIConfig.noise_std has {len(config.noise_std)} values; expected 1 or one per action dimension ({self.m})"
            )
        self.device = torch.device(config.device)
        warn_if_slow(config.precision, self.device)
        self.dtype = config.dtype
        if prior is not None:
            prior.to(self.device)
        factory = {"device": self.device, "dtype": self.dtype}
        self._low = torch.as_tensor(self.action_space.low, **factory)
        self._high = torch.as_tensor(self.action_space.high, **factory)
        sigma = torch.as_tensor(config.noise_std, **factory).expand(self.m).clone()
        self.noise_std = sigma
        self._sigma_inv = sigma.pow(-2)  # diagonal of Σ⁻¹
        self._discounts = [config.discount**t for t in range(config.horizon)]
        self._terminal_discount = config.discount**config.horizon
        self._generator = torch.Generator(device=self.device)
        self.reset(config.seed)
        self.last_info: PlanInfo | None = None

    # -- public API ----------------------------------------------------------------------
    def reset(self, seed: int | None = None) -> None:
        """Reseed the planner's generator (``None``: a fresh seed from the OS)."""
        if seed is None:
            self._generator.seed()
        else:
            self._generator.manual_seed(int(seed))

    def plan(
        self, obs: Any, *, env: Any | None = None, state: Tensor | None = None, first_action: Any | None = None
    ) -> np.ndarray:
        """Plan from one observation ``(n,)``; return the action to execute, ``(m,)``.

        Keyword arguments are those of :meth:`plan_batch`, for one row.
        """
        return self.plan_sequence(obs, env=env, state=state, first_action=first_action)[0]

    def plan_sequence(
        self, obs: Any, *, env: Any | None = None, state: Tensor | None = None, first_action: Any | None = None
    ) -> np.ndarray:
        """Plan from one observation ``(n,)``; return the updated sequence ``Û``, ``(T, m)``."""
        obs_t = self._as_batch(obs, single=True)
        first = None if first_action is None else self._as_actions(first_action, 1)
        sequence = self.plan_batch(obs_t, env=env, state=state, first_action=first)
        return sequence[0].cpu().numpy()

    @_in_config_precision
    @torch.inference_mode()
    def plan_batch(
        self, obs: Any, *, env: Any | None = None, state: Tensor | None = None, first_action: Any | None = None
    ) -> Tensor:
        """Plan from ``B`` observations at once.

        Args:
            obs: ``(B, n)`` observations.
            env: Passed to a stateful model's ``initial_state(obs, env)`` (a simulator
                copies the live env's physics state from it); ignored by plain models.
            state: Optional ``(B, d)`` model states, overriding ``initial_state``.
            first_action: Optional ``(B, m)`` actions replacing the nominal's first action.

        Returns:
            ``(B, T, m)`` updated action sequences ``Û``. Diagnostics are in :attr:`last_info`.
        """
        start = time.perf_counter()
        cfg = self.config
        obs = self._as_batch(obs)
        batch, samples, horizon, m = obs.shape[0], cfg.samples, cfg.horizon, self.m
        rows = batch * samples
        if first_action is not None:
            first_action = self._as_actions(first_action, batch)
        if state is None:
            state = self.dynamics.initial_state(obs, env)
        state = torch.as_tensor(state).to(device=self.device, dtype=self.dtype)
        if state.shape[0] != batch:
            raise ShapeError(f"state has {state.shape[0]} rows but {batch} observations were given")

        nominal = self._nominal(obs, state, first_action)  # (T, B, m)

        # Sample ε ~ N(0, Σ), keep sample 0 as the nominal, clip to bounds, recompute ε.
        eps = torch.randn((horizon, batch, samples, m), generator=self._generator, device=self.device, dtype=self.dtype)
        eps.mul_(self.noise_std)
        if cfg.include_nominal:
            eps[:, :, 0].zero_()
        nominal_b = nominal.unsqueeze(2)  # (T, B, 1, m)
        actions = torch.clamp(nominal_b + eps, self._low, self._high)
        eps = actions - nominal_b

        # Roll all B·K sequences through the model, scoring as we go.
        x = obs.repeat_interleave(samples, dim=0)
        s = x if state is obs else state.repeat_interleave(samples, dim=0)  # a plain model's state is its observation
        score = torch.zeros(rows, device=self.device, dtype=self.dtype)
        valid = torch.ones(rows, device=self.device, dtype=torch.bool)
        step_reward = self.objective.step_reward
        prior_weight = self.objective.log_prob_weight
        for t in range(horizon):
            u = actions[t].reshape(rows, m)
            s, x_next, finite = self._step(s, x, u)
            valid &= finite
            reward = step_reward(x, u, x_next)
            if prior_weight:
                reward = reward + prior_weight * self._log_prob(obs, x, u, actions[0], first=t == 0)
            score += self._discounts[t] * reward
            x = x_next
        if self.objective.terminal_value is not None:
            score += self._terminal_discount * self.objective.terminal_value(x)
        score -= self._control_cost(nominal_b, eps).reshape(rows)

        # Softmax weights over valid (and top-ratio) samples.
        score = score.view(batch, samples)
        valid = (valid.view(batch, samples)) & torch.isfinite(score)
        masked = torch.where(valid, score, torch.full_like(score, -torch.inf))
        if cfg.top_k < samples:
            kth = torch.topk(masked, cfg.top_k, dim=1).values[:, -1:]
            masked = torch.where(masked >= kth, masked, torch.full_like(masked, -torch.inf))
        best = masked.max(dim=1, keepdim=True).values
        fallback = ~torch.isfinite(best)  # (B, 1): no valid sample
        weights = torch.softmax((masked - torch.where(fallback, 0.0, best)) / cfg.temperature, dim=1)
        weights = torch.where(fallback, 0.0, weights)

        sequence = nominal + torch.einsum("bk,tbkm->tbm", weights, eps)
        sequence = torch.clamp(sequence, self._low, self._high).transpose(0, 1).contiguous()  # (B, T, m)

        n_valid = valid.sum(dim=1)
        mean_score = torch.where(valid, score, 0.0).sum(dim=1) / n_valid.clamp(min=1)
        if self.device.type == "cuda":
            torch.cuda.synchronize(self.device)
        self.last_info = PlanInfo(
            planning_ms=(time.perf_counter() - start) * 1e3,
            effective_sample_size=(1.0 / weights.pow(2).sum(dim=1).clamp(min=1e-30)).where(~fallback[:, 0], 0.0).cpu().numpy(),
            best_score=best[:, 0].cpu().numpy(),
            mean_score=torch.where(n_valid > 0, mean_score, torch.nan).cpu().numpy(),
            valid_fraction=(n_valid.to(self.dtype) / samples).cpu().numpy(),
            fallback=fallback[:, 0].cpu().numpy(),
            prior_action=nominal[0].cpu().numpy(),
            action=sequence[:, 0].cpu().numpy(),
        )
        return sequence

    # -- steps of the algorithm ----------------------------------------------------------
    def _nominal(self, obs: Tensor, state: Tensor, first_action: Tensor | None) -> Tensor:
        """Algorithm 1 lines 1–3: ``(T, B, m)`` prior modes rolled through the model."""
        horizon = self.config.horizon
        if not self.objective.prior_nominal:
            zero = torch.zeros((horizon, obs.shape[0], self.m), device=self.device, dtype=self.dtype)
            nominal = torch.clamp(zero, self._low, self._high)
            if first_action is not None:
                nominal[0] = torch.clamp(first_action, self._low, self._high)
            return nominal
        actions = []
        x, s = obs, state
        for t in range(horizon):
            if t == 0 and first_action is not None:
                u = first_action
            else:
                u = self.prior.mode(x)  # type: ignore[union-attr]
                if u.shape != (obs.shape[0], self.m):
                    raise ShapeError(f"prior.mode returned shape {tuple(u.shape)}, expected {(obs.shape[0], self.m)}")
                u = u.to(self.dtype)
                finite = torch.isfinite(u).all(dim=-1)
                if not bool(finite.all()):
                    if t == 0:
                        raise self._prior_error(obs, u, finite)
                    # At a model-predicted state the nominal holds its previous action (those samples are
                    # still scored; the executed first action comes from the real observation).
                    u = torch.where(finite.unsqueeze(-1), u, actions[-1])
            u = torch.clamp(u.to(self.dtype), self._low, self._high)
            actions.append(u)
            if t < horizon - 1:
                s, x, _ = self._step(s, x, u)
        return torch.stack(actions)

    @staticmethod
    def _prior_error(obs: Tensor, action: Tensor, finite: Tensor) -> PriorError:
        """A :class:`PriorError` naming the observation rows whose prior mode is not finite."""
        rows = torch.nonzero(~finite).flatten().tolist()
        first = rows[0]
        shown = rows[:10] + (["..."] if len(rows) > 10 else [])
        return PriorError(
            f"the prior's action (its mode) is not finite for observation row(s) {shown} of {obs.shape[0]}: "
            f"row {first} observation {obs[first].cpu().numpy()} gave {action[first].cpu().numpy()}. The observation is "
            "finite, so the prior itself is broken (NaN/inf weights, or normalisation statistics with zero variance). "
            "Nothing was executed; to execute a stated safe action instead, pass safe_action= to the wrapper or policy"
        )

    def _log_prob(self, obs: Tensor, x: Tensor, u: Tensor, first_actions: Tensor, first: bool) -> Tensor:
        """``log π(u_t|x_t)`` for all rows, ``(B·K,)``; at ``t = 0`` one prior forward per observation."""
        prior = self.prior
        if first:
            lp = prior.log_prob_shared(obs, first_actions)  # type: ignore[union-attr]
            expected: tuple[int, ...] = first_actions.shape[:2]
        else:
            lp = prior.log_prob(x, u)  # type: ignore[union-attr]
            expected = (x.shape[0],)
        if lp.shape != expected:
            raise ShapeError(f"prior log-prob returned shape {tuple(lp.shape)}, expected {expected}")
        return lp.reshape(-1)

    def _step(self, s: Tensor, x: Tensor, u: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """One model step; rows that turn non-finite keep their previous state and are flagged."""
        s_next = self.dynamics.step(s, u)
        x_next = self.dynamics.observe(s_next)
        if x_next.shape != x.shape:
            raise ShapeError(
                f"the dynamics model returned observations of shape {tuple(x_next.shape)}; expected {tuple(x.shape)} "
                "(N rows × the env's observation size)"
            )
        finite = torch.isfinite(x_next).all(dim=-1)
        if s_next is x_next:  # the state is the observation
            x_next = torch.where(finite.unsqueeze(-1), x_next, x)
            return x_next, x_next, finite
        finite &= torch.isfinite(s_next.reshape(s_next.shape[0], -1)).all(dim=-1)
        s_next = torch.where(finite.view(-1, *([1] * (s_next.dim() - 1))), s_next, s)
        x_next = torch.where(finite.unsqueeze(-1), x_next, x)
        return s_next, x_next, finite

    def _control_cost(self, nominal: Tensor, eps: Tensor) -> Tensor:
        """``λ Σ_t û_tᵀΣ⁻¹ε_t`` (or its ``|ε|`` variant), ``(B, K)``."""
        kind = self.config.control_cost
        if kind == "none":
            return torch.zeros(eps.shape[1:3], device=self.device, dtype=self.dtype)
        noise = eps.abs() if kind == "abs" else eps
        return self.config.temperature * torch.einsum("tbkm,tbkm->bk", (nominal * self._sigma_inv).expand_as(noise), noise)

    # -- conversions -----------------------------------------------------------------------
    def _as_batch(self, obs: Any, single: bool = False) -> Tensor:
        obs_t = torch.as_tensor(np.asarray(obs) if not isinstance(obs, torch.Tensor) else obs)
        obs_t = obs_t.to(device=self.device, dtype=self.dtype)
        if single:
            if obs_t.dim() != 1:
                raise ShapeError(f"plan() takes one observation of shape (n,), got {tuple(obs_t.shape)}; use plan_batch")
            obs_t = obs_t.unsqueeze(0)
        if obs_t.dim() != 2:
            raise ShapeError(f"observations must have shape (B, n), got {tuple(obs_t.shape)}")
        if self.observation_space is not None and obs_t.shape[1:] != self.observation_space.shape:
            raise SpaceMismatchError(
                f"observations have shape {tuple(obs_t.shape[1:])}, the observation space {self.observation_space.shape}"
            )
        if not torch.isfinite(obs_t).all():
            raise ValueError("the observation given to the planner contains NaN or inf")
        return obs_t

    def _as_actions(self, action: Any, batch: int) -> Tensor:
        act = torch.as_tensor(np.asarray(action) if not isinstance(action, torch.Tensor) else action)
        act = act.to(device=self.device, dtype=self.dtype).reshape(batch, -1)
        if act.shape[1] != self.m:
            raise SpaceMismatchError(f"first_action has {act.shape[1]} dimensions, the action space {self.m}")
        if not bool(torch.isfinite(act).all()):
            raise NonFiniteActionError(
                f"first_action (the incoming action that becomes the nominal's first) is not finite: {act.cpu().numpy()}"
            )
        return act
