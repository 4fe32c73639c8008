"""Stable-Baselines3 policies as Residual-MPPI priors, with SB3's own distribution classes.

Supported algorithms and how each one's ``log π(u|x)`` is computed:

* **SAC, TQC** — squashed diagonal Gaussian: what ``actor.get_action_dist_params`` computes
  (its layers in row blocks: *Precision and speed* below), then a fresh
  ``SquashedDiagGaussianDistribution`` (never the actor's shared, stateful ``action_dist``).
  Equal to ``actor.action_log_prob`` up to float32 rounding.
* **PPO, A2C** — diagonal Gaussian from ``action_net`` and ``log_std``; a fresh
  ``DiagGaussianDistribution``. Equal to ``policy.evaluate_actions``. The mode is the mean
  clipped to the bounds, as SB3's ``predict`` clips.
* **gSDE** (``use_sde=True``: SAC, TQC, PPO, A2C) — SB3's ``StateDependentNoiseDistribution``:
  ``N(μ(x), diag(σ²(x)))`` with ``σ²(x)_j = Σ_i z_i(x)² exp(log_std)_ij² + ε`` (``z`` the
  policy's latent features, ``ε`` = 1e-6), squashed by tanh for SAC/TQC (and PPO with
  ``squash_output=True``); a fresh distribution with the policy's settings (``full_std``,
  ``use_expln``, ``epsilon``). This density does not involve the *exploration matrix* (the noise
  weights SB3 samples and ``reset_noise`` redraws): those only choose which action ``sample()``
  returns, through the state-dependent noise ``z(x)ᵀW``; the distribution of the action over
  the weights ``W ~ N(0, exp(log_std)²)`` is this Gaussian. So ``log_prob`` equals SB3's
  ``policy.get_distribution(obs).log_prob(a)`` / ``evaluate_actions`` (PPO, A2C) and
  ``actor.action_log_prob`` at its sampled actions (SAC, TQC), whatever noise weights are
  current, and the mode is ``predict(deterministic=True)``'s action.
* **TD3, DDPG** — deterministic actors: a Gaussian ``N(μ(x), σ²I)`` of stated std
  ``deterministic_std`` (in SB3's [-1, 1] scale) around the actor's action. This is *our*
  modelling choice — these policies have no likelihood — and makes Residual-MPPI's
  ``ω′ log π`` a quadratic pull towards the actor's action.

**Scaling.** SAC/TQC/TD3/DDPG act in [-1, 1]; the env's Box is reached by SB3's affine
``unscale_action``. The planner works in env units; this adapter maps both ways. The
Jacobian of that affine map is a constant, so it is left out of ``log_prob`` (it cancels in
the MPPI weights).

**Dict observations.** Models with a ``Dict`` observation space (``MultiInputPolicy``, e.g.
SAC with ``HerReplayBuffer``) are supported: every method takes either flat ``(N, n)`` rows
in the layout of :attr:`SB3Prior.observation_codec` (what the planner passes) or a dict
``{key: (N, *shape_k)}`` of tensors, and feeds the networks the dict (SB3's
``preprocess_obs`` and ``CombinedExtractor`` run as in SB3's own calls).

**Observation statistics.** A model trained under SB3's ``VecNormalize`` reads normalized
observations: the prior normalizes the planner's raw ones with a frozen copy of the statistics
of ``vec_normalize=``, or else of the ``VecNormalize`` the model's own env is or wraps
(``model.get_env()``), as :mod:`residual_mppi_gym.priors.statistics` describes. ``repr(prior)``
says which.

**Gradients.** The adapter evaluates the networks under ``torch.no_grad``: priors are
frozen during planning.

**Boundary actions.** A squashed Gaussian's density at exactly ±1 is degenerate
(``atanh(±1) = ±∞``; SB3 returns about −370 per dimension from its clamping). The planner
clamps samples to the bounds, so samples *at* the bound are common. Before the log-prob,
squashed actions are clamped to ``±(1 − boundary_eps)`` (default 1e-3): a sample at the
bound is scored as if it were ``boundary_eps`` inside it — finite, and ordered like its
neighbours.

**Precision and speed.** The networks SB3's calls run (the actor's ``latent_pi`` /
``policy_net`` / ``mu``, the critics' ``q_networks``, the value trunk) go through
:func:`~residual_mppi_gym.nn.mlp_forward` / :func:`~residual_mppi_gym.nn.mlp_heads`: the same
layers in L2-sized row blocks on CPU, the heads stacked into one matmul, then SB3's own
distribution classes. In float32 (the default) that is SB3's own result up to float32 rounding
(bit-identical where the heads are one layer: PPO, A2C): measured by ``benchmarks/prior_forward.py``
(one thread, the 2-core AMD EPYC, loaded), ``log π`` of the shipped 2×256 SAC actors at 10,000 rows
~2× faster than SB3's whole-batch calls, their critics' value ~2.2×, a whole Hopper plan 1.27×;
PPO's Tanh actors at 5,000 rows about level. Under ``precision("bf16")`` (:mod:`residual_mppi_gym.nn.scope`;
the planner with ``MPPIConfig(precision="bf16")``) the hidden layers multiply in bfloat16 (features
extractors under ``torch.autocast``) while the output heads (``mu``, ``log_std``, ``action_net``,
``value_net``, each Q network's last layer) and the distributions run in float32: ``mode``,
``log_prob`` and ``value`` are float32 from bfloat16-rounded hidden activations. An architecture
``mlp_forward`` does not take (not a ``Sequential`` of ``Linear`` layers and elementwise
activations) runs as the module itself, as in SB3.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping
from typing import TYPE_CHECKING, Any, cast

import gymnasium as gym
import torch

from residual_mppi_gym.errors import SpaceMismatchError, UnsupportedSpaceError
from residual_mppi_gym.nn import current_precision, mlp_forward, mlp_heads
from residual_mppi_gym.priors.base import Observation, PriorPolicy, require_box
from residual_mppi_gym.spaces.codec import ObservationCodec

if TYPE_CHECKING:
    from stable_baselines3.common.distributions import Distribution

Tensor = torch.Tensor


def _algo_kind(model: Any) -> str:
    from stable_baselines3 import SAC, TD3
    from stable_baselines3.common.on_policy_algorithm import OnPolicyAlgorithm

    squashed: tuple[type[Any], ...] = (SAC,)
    try:
        from sb3_contrib import TQC

        squashed += (TQC,)
    except ImportError:  # pragma: no cover - sb3-contrib is optional
        pass
    if isinstance(model, squashed):
        return "squashed"
    if isinstance(model, TD3):  # DDPG subclasses TD3
        return "deterministic"
    if isinstance(model, OnPolicyAlgorithm):
        return "gaussian"
    raise TypeError(
        f"SB3Prior supports SAC, TQC, PPO, A2C, TD3 and DDPG models, got {type(model).__name__}; "
        "wrap other policies with TorchPrior"
    )


class SB3Prior(PriorPolicy):
    """An SB3 model as a batched torch prior.

    Example:
        >>> from stable_baselines3 import SAC
        >>> from residual_mppi_gym.priors import SB3Prior
        >>> model = SAC("MlpPolicy", "Pendulum-v1", seed=0)
        >>> prior = SB3Prior(model)
        >>> obs = torch.zeros(4, 3)
        >>> prior.mode(obs).shape, prior.log_prob(obs, prior.mode(obs)).shape
        (torch.Size([4, 1]), torch.Size([4]))

    Args:
        model: A trained SAC, TQC, PPO, A2C, TD3 or DDPG model with a ``Box`` action space
            and a ``Box`` or ``Dict``-of-``Box`` observation space.
        deterministic_std: For TD3/DDPG, the std of the Gaussian placed around the actor's
            action, in SB3's [-1, 1] scale. Ignored for stochastic policies.
        boundary_eps: Squashed actions are clamped to ``±(1 − boundary_eps)`` before their
            log-prob (see the module docstring).
        vec_normalize: Optional ``VecNormalize`` whose observation statistics the model
            was trained with; observations are normalized the same way before the networks
            (for a Dict model, the keys in its ``norm_obs_keys``). ``None``: those of the
            ``VecNormalize`` ``model.get_env()`` is or wraps, if any. A frozen copy is kept
            (:mod:`residual_mppi_gym.priors.statistics`).

    Attributes:
        observation_space: The Box of the rows the prior reads (for a Dict model, the flat Box).
        observation_codec: For a Dict model, how flat rows split into its keys; else ``None``.
        statistics_source: Where the observation statistics came from (``"vec_normalize="``,
            ``"model.get_env()"``, a file), or ``None`` when the networks read raw observations.
        use_sde: Whether the policy uses gSDE (SB3's state-dependent noise distribution).

    Raises:
        TypeError: ``model`` is not a supported SB3 model, or ``vec_normalize`` not a ``VecNormalize``.
        SpaceMismatchError: ``vec_normalize`` normalizes another observation space than the model's.
    """

    def __init__(
        self,
        model: Any,
        *,
        deterministic_std: float = 0.1,
        boundary_eps: float = 1e-3,
        vec_normalize: Any | None = None,
    ) -> None:
        self.kind = _algo_kind(model)
        self.model = model
        self.policy = model.policy
        self.action_space = require_box(model.action_space, "prior (SB3 model) action space")
        space = model.observation_space
        if isinstance(space, gym.spaces.Dict):
            self.observation_codec: ObservationCodec | None = ObservationCodec(space, what="prior (SB3 model) observation space")
            self.observation_space = self.observation_codec.flat_space
        elif isinstance(space, gym.spaces.Box):
            self.observation_codec, self.observation_space = None, space
        else:
            raise UnsupportedSpaceError(
                f"SB3Prior needs a Box or Dict-of-Box observation space, got {type(space).__name__} ({space})"
            )
        if not 0.0 < boundary_eps < 1.0:
            raise ValueError(f"boundary_eps must be in (0, 1), got {boundary_eps}")
        if deterministic_std <= 0:
            raise ValueError(f"deterministic_std must be positive, got {deterministic_std}")
        from residual_mppi_gym.priors.statistics import resolve_statistics

        self.deterministic_std = float(deterministic_std)
        self.boundary_eps = float(boundary_eps)
        self.m = int(self.action_space.shape[0])
        self.scaled = self.kind in ("squashed", "deterministic") or bool(getattr(self.policy, "squash_output", False))
        net = self.policy.actor if self.kind == "squashed" else self.policy
        self.use_sde = self.kind != "deterministic" and bool(getattr(net, "use_sde", False))
        # The action distribution whose settings a fresh gSDE distribution copies (never used itself: it keeps state).
        self._sde_source: Any = net.action_dist if self.use_sde else None
        # tanh-squashed actions (SAC/TQC, PPO/A2C with gSDE and squash_output): clamped inside ±1 for the log-prob.
        self._tanh = self.kind == "squashed" or getattr(self._sde_source, "bijector", None) is not None
        self._vec_normalize, self.statistics_source = resolve_statistics(model, vec_normalize)
        self._sync()

    def __repr__(self) -> str:
        algo = type(self.model).__name__ + (", gSDE" if self.use_sde else "")
        if self._vec_normalize is None:
            return f"{type(self).__name__}({algo}, raw observations)"
        return (
            f"{type(self).__name__}({algo}, observations normalized by the VecNormalize statistics of "
            f"{self.statistics_source} (frozen copy, clip_obs={self._vec_normalize.clip_obs}))"
        )

    @classmethod
    def from_file(
        cls,
        path: str | os.PathLike[str],
        algo: str | None = None,
        *,
        trusted: bool = False,
        device: str = "cpu",
        **kwargs: Any,
    ) -> SB3Prior:
        """A prior from an SB3 ``model.zip``, or a prior folder (``model.zip``, ``manifest.json``, statistics).

        SB3's loader unpickles a zip's serialized entries and a ``.pkl`` of statistics is a
        pickle: both can execute code, so a path needs ``trusted=True`` (only for files you made
        or trust). A path into the package's shipped priors loads pickle-free and hash-checked
        without it (:func:`residual_mppi_gym.assets.load_prior_files`).

        Args:
            path: The zip or the folder.
            algo: ``"SAC"``, ``"PPO"``, ... (read from a folder's manifest when it names one).
            trusted: Allow the code-executing loaders for ``path``.
            device: Torch device of the policy.
            **kwargs: The constructor's other arguments (``deterministic_std``, ``boundary_eps``).

        Raises:
            UntrustedFileError: a user path without ``trusted=True``.
        """
        from residual_mppi_gym.priors.loading import read_prior_folder

        model, vec_normalize = read_prior_folder(path, algo=algo, trusted=trusted, device=device)
        prior = cls(model, vec_normalize=vec_normalize, **kwargs)
        if vec_normalize is not None:
            prior.statistics_source = f"the files of {os.fspath(path)!r}"
        return prior

    def _sync(self) -> None:
        """Cache device, dtype and scaling tensors of the policy's current placement."""
        param = next(self.policy.parameters())
        self.device, self._dtype = param.device, param.dtype
        low = torch.as_tensor(self.action_space.low, device=self.device, dtype=self._dtype)
        high = torch.as_tensor(self.action_space.high, device=self.device, dtype=self._dtype)
        self._low, self._high = low, high
        self._half_range = (high - low) / 2.0
        self._mid = (high + low) / 2.0
        self._key_stats: dict[str, tuple[Tensor, Tensor]] = {}
        if self._vec_normalize is not None:
            vec = self._vec_normalize

            def stats(rms: Any) -> tuple[Tensor, Tensor]:
                mean = torch.as_tensor(rms.mean, device=self.device, dtype=self._dtype)
                return mean, torch.sqrt(torch.as_tensor(rms.var, device=self.device, dtype=self._dtype) + vec.epsilon)

            if self.observation_codec is None:
                self._obs_mean, self._obs_std = stats(vec.obs_rms)
            else:
                keys = list(vec.norm_obs_keys or []) if getattr(vec, "norm_obs", True) else []
                self._key_stats = {k: stats(vec.obs_rms[k]) for k in keys}
            self._obs_clip = float(vec.clip_obs)

    def to(self, device: torch.device | str | None = None) -> SB3Prior:
        """Move the SB3 policy to ``device``; returns ``self``."""
        if device is not None:
            self.policy.to(device)
            self._sync()
        return self

    # -- conversions -------------------------------------------------------------------
    def _obs(self, obs: Observation) -> Tensor | dict[str, Tensor]:
        """What the networks read: a normalized ``(N, n)`` tensor, or a dict for a Dict model."""
        codec = self.observation_codec
        if codec is None:
            if isinstance(obs, Mapping):
                n = cast(gym.spaces.Box, self.observation_space).shape[0]  # a Box without a codec
                raise SpaceMismatchError(f"this prior reads (N, {n}) tensors, got a dict")
            obs = obs.to(device=self.device, dtype=self._dtype)
            if self._vec_normalize is not None:
                obs = torch.clamp((obs - self._obs_mean) / self._obs_std, -self._obs_clip, self._obs_clip)
            return obs
        parts = obs if isinstance(obs, Mapping) else codec.unflatten_batch(obs)
        missing = [k for k in codec.keys if k not in parts]
        if missing:
            raise SpaceMismatchError(f"the observations lack key(s) {missing}; the prior reads keys {list(codec.keys)}")
        out = {k: parts[k].to(device=self.device, dtype=self._dtype) for k in codec.keys}
        for key, (mean, std) in self._key_stats.items():
            out[key] = torch.clamp((out[key] - mean) / std, -self._obs_clip, self._obs_clip)
        return out

    @staticmethod
    def _like(obs: Observation) -> Tensor:
        """A tensor whose device and dtype the outputs take."""
        return next(iter(obs.values())) if isinstance(obs, Mapping) else obs

    def to_sb3(self, action: Tensor) -> Tensor:
        """Env-unit actions -> the scale the SB3 networks use (``[-1, 1]`` when scaled)."""
        action = action.to(device=self.device, dtype=self._dtype)
        return (action - self._mid) / self._half_range if self.scaled else action

    def from_sb3(self, action: Tensor) -> Tensor:
        """Inverse of :meth:`to_sb3`."""
        return action * self._half_range + self._mid if self.scaled else action

    # -- distributions -----------------------------------------------------------------
    def _params(self, obs: Tensor | dict[str, Tensor]) -> tuple[Tensor, Tensor, Tensor | None]:
        """``(N, m)`` mean (pre-squash for SAC/TQC), log-std, and (gSDE) ``(N, d)`` latent features.

        The log-std is ``(N, m)`` (SAC/TQC, TD3/DDPG), ``(m,)`` (PPO/A2C) or, with gSDE, the
        ``(d, m)`` (or ``(d, 1)``) parameter of the noise weights; the latent features are
        ``None`` without gSDE. SB3's ``get_action_dist_params`` (SAC/TQC),
        ``mlp_extractor.forward_actor`` + ``action_net`` (PPO/A2C) or ``actor`` (TD3/DDPG), with
        the MLPs in row blocks (the module docstring's *Precision and speed*).
        """
        from stable_baselines3.sac.policies import LOG_STD_MAX, LOG_STD_MIN

        p = current_precision()
        if self.kind == "squashed":
            actor = self.policy.actor
            features = self._features(actor, obs, actor.features_extractor, p)
            if self.use_sde:  # mu: Linear, or Linear + Hardtanh(±clip_mean); latent_sde = latent_pi
                latent = mlp_forward(actor.latent_pi, features, p)
                return actor.mu(latent), actor.log_std, latent
            mean, log_std = mlp_heads(actor.latent_pi, features, (actor.mu, actor.log_std), p)
            return mean, torch.clamp(log_std, LOG_STD_MIN, LOG_STD_MAX), None
        if self.kind == "gaussian":
            policy = self.policy
            features = self._features(policy, obs, policy.pi_features_extractor, p)
            if self.use_sde:  # latent_sde = latent_pi
                latent = mlp_forward(policy.mlp_extractor.policy_net, features, p)
                return policy.action_net(latent), policy.log_std, latent
            (mean,) = mlp_heads(policy.mlp_extractor.policy_net, features, (policy.action_net,), p)
            return mean, policy.log_std, None
        actor = self.policy.actor  # TD3/DDPG: mu = [Linear, ReLU, …, Linear, Tanh]; its last Linear in float32
        mean = mlp_forward(actor.mu, self._features(actor, obs, actor.features_extractor, p), p)
        return mean, torch.full_like(mean, math.log(self.deterministic_std)), None

    def _features(self, owner: Any, obs: Tensor | dict[str, Tensor], extractor: Any, p: str) -> Tensor:
        """SB3's ``extract_features``; under ``"bf16"`` any matmul of the extractor (a CNN, a custom one) in bfloat16."""
        from stable_baselines3.common.policies import BaseModel

        if p != "bf16":
            return BaseModel.extract_features(owner, obs, extractor)
        with torch.autocast(self.device.type, dtype=torch.bfloat16):
            features = BaseModel.extract_features(owner, obs, extractor)
        return features.to(self._dtype)

    def _critic_value(self, obs: Tensor | dict[str, Tensor]) -> Tensor:
        """:meth:`value`'s networks, in row blocks; ``(N,)``."""
        p = current_precision()
        policy = self.policy
        if self.kind == "gaussian":
            features = self._features(policy, obs, policy.vf_features_extractor, p)
            (value,) = mlp_heads(policy.mlp_extractor.value_net, features, (policy.value_net,), p)
            return value.squeeze(-1)
        action = self._distribution(*self._params(obs)).mode()
        critic = policy.critic
        x = torch.cat([self._features(critic, obs, critic.features_extractor, p), action], dim=1)
        # SAC/TD3: (N, 1) per network; TQC: (N, n_quantiles). The min over networks of each one's mean.
        heads = [mlp_forward(q_net, x, p).mean(dim=1) for q_net in critic.q_networks]
        return torch.stack(heads, dim=1).min(dim=1).values

    def _distribution(self, mean: Tensor, log_std: Tensor, latent_sde: Tensor | None = None) -> Distribution:
        """A fresh SB3 distribution (never the policy's shared, stateful ``action_dist``).

        With gSDE (``latent_sde`` given) a ``StateDependentNoiseDistribution`` of the policy's own
        settings; its density does not read the exploration matrix (the module docstring).
        """
        from stable_baselines3.common.distributions import (
            DiagGaussianDistribution,
            SquashedDiagGaussianDistribution,
            StateDependentNoiseDistribution,
        )

        # torch's argument validation is off here, as under ``python -O``: a non-finite network output
        # then yields NaN actions / log-probs, which the planner reports (PriorError) or masks, the
        # same with and without -O, instead of an obscure "Expected parameter loc ..." ValueError.
        previous = torch.distributions.Distribution._validate_args
        torch.distributions.Distribution.set_default_validate_args(False)
        try:
            if latent_sde is not None:
                src = self._sde_source
                sde = StateDependentNoiseDistribution(
                    self.m,
                    full_std=src.full_std,
                    use_expln=src.use_expln,
                    squash_output=src.bijector is not None,
                    learn_features=src.learn_features,
                    epsilon=src.epsilon,
                )
                sde.latent_sde_dim = src.latent_sde_dim  # what get_std reads when full_std is False
                return sde.proba_distribution(mean, log_std, latent_sde)
            cls = SquashedDiagGaussianDistribution if self.kind == "squashed" else DiagGaussianDistribution
            return cls(self.m).proba_distribution(mean, log_std)
        finally:
            torch.distributions.Distribution.set_default_validate_args(previous)

    def _sb3_actions_for_log_prob(self, action: Tensor) -> Tensor:
        if action.shape[-1] != self.m:
            raise SpaceMismatchError(f"SB3Prior.log_prob: expected actions with {self.m} dimensions, got {tuple(action.shape)}")
        a = self.to_sb3(action)
        if self._tanh:
            bound = 1.0 - self.boundary_eps
            a = torch.clamp(a, -bound, bound)
        return a

    @torch.no_grad()
    def mode(self, obs: Observation) -> Tensor:
        """``(N, n)`` (or a dict of ``(N, *shape_k)``) ``-> (N, m)``: the action SB3's deterministic ``predict`` takes."""
        action = self._distribution(*self._params(self._obs(obs))).mode()
        action = torch.clamp(self.from_sb3(action), self._low, self._high)
        ref = self._like(obs)
        return action.to(device=ref.device, dtype=ref.dtype)

    @torch.no_grad()
    def log_prob(self, obs: Observation, action: Tensor) -> Tensor:
        """``(N, n)`` (or a dict of ``(N, *shape_k)``), ``(N, m) -> (N,)``: SB3's log-likelihood of env-unit actions."""
        a = self._sb3_actions_for_log_prob(action)
        lp = self._distribution(*self._params(self._obs(obs))).log_prob(a)
        ref = self._like(obs)
        return lp.to(device=ref.device, dtype=ref.dtype)

    @torch.no_grad()
    def log_prob_shared(self, obs: Observation, action: Tensor) -> Tensor:
        """``(B, n)`` (or a dict of ``(B, *shape_k)``), ``(B, K, m) -> (B, K)``: one forward per observation."""
        batch, samples, m = action.shape
        a = self._sb3_actions_for_log_prob(action).reshape(batch * samples, m)
        mean, log_std, latent = self._params(self._obs(obs))
        mean = mean.repeat_interleave(samples, dim=0)
        if latent is not None:  # gSDE: the (d, m) log_std is the weights' parameter, shared by every row
            latent = latent.repeat_interleave(samples, dim=0)
        elif log_std.dim() == 2:
            log_std = log_std.repeat_interleave(samples, dim=0)
        lp = self._distribution(mean, log_std, latent).log_prob(a)
        ref = self._like(obs)
        return lp.view(batch, samples).to(device=ref.device, dtype=ref.dtype)

    # -- value -----------------------------------------------------------------------------
    @property
    def has_value(self) -> bool:  # noqa: D102
        return True

    @torch.no_grad()
    def value(self, obs: Observation) -> Tensor:
        """``(N, n)`` (or a dict of ``(N, *shape_k)``) ``-> (N,)``: the prior's critic at its own action.

        SAC/TD3/DDPG: ``min_i Q_i(x, π(x))`` over the critic heads; TQC: each head's mean
        over its quantiles, then the min over heads; PPO/A2C: the value head ``V(x)``.
        """
        v = self._critic_value(self._obs(obs))
        ref = self._like(obs)
        return v.to(device=ref.device, dtype=ref.dtype)
