"""What the benchmarks share: the shipped HalfCheetah prior and model; the model and the prior as they were before."""

from __future__ import annotations

import copy
import math
import platform
import types

import torch
from torch import nn

from residual_mppi_gym.dynamics import MLPDynamics
from residual_mppi_gym.nn import Mish


def shipped_halfcheetah(device: str = "cpu"):
    """``(SB3Prior, MLPDynamics, task)``: the shipped ``halfcheetah_sac`` prior and ``halfcheetah_mlp`` model."""
    from residual_mppi_gym.assets import load_dynamics, load_prior
    from residual_mppi_gym.priors import SB3Prior
    from residual_mppi_gym.tasks import get_task

    task = get_task("halfcheetah")
    prior = SB3Prior(load_prior(task.prior, device=device))
    return prior, load_dynamics("halfcheetah_mlp", device=device), task


class UserModel(nn.Module):
    """An ``MLPDynamics`` as a user writes it in plain torch: ``nn.Mish``, the whole batch at once, float32.

    ``x + σ_Δ·net((x − μ_x)/σ_x, (u − μ_u)/σ_u) + μ_Δ`` with the same weights and statistics:
    exactly what ``MLPDynamics`` computed before issue 15 (for a Box model), so a planner given
    this model is the planner as it was ("before").
    """

    def __init__(self, model: MLPDynamics) -> None:
        super().__init__()
        if model.observation_codec is not None:
            raise ValueError("UserModel copies Box models only")
        self.net = copy.deepcopy(model.net)
        for i, module in enumerate(self.net):
            if isinstance(module, Mish):
                self.net[i] = nn.Mish()
        for name in ("obs_mean", "obs_std", "act_mean", "act_std", "delta_mean", "delta_std"):
            self.register_buffer(name, getattr(model, name).detach().clone())
        self.eval()

    def forward(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """``(N, n), (N, m) -> (N, n)``."""
        z = torch.cat([(x - self.obs_mean) / self.obs_std, (u - self.act_mean) / self.act_std], dim=-1)
        return x + self.net(z) * self.delta_std + self.delta_mean


class _WholeBatchCalls:
    """``SB3Prior._params`` / ``_critic_value`` by SB3's own calls on the whole batch (float32; no gSDE: latent ``None``)."""

    def _params(self, obs):
        from stable_baselines3.common.policies import BasePolicy

        if self.kind == "squashed":
            mean, log_std, _ = self.policy.actor.get_action_dist_params(obs)
            return mean, log_std, None
        if self.kind == "gaussian":
            features = BasePolicy.extract_features(self.policy, obs, self.policy.pi_features_extractor)
            return self.policy.action_net(self.policy.mlp_extractor.forward_actor(features)), self.policy.log_std, None
        mean = self.policy.actor(obs)
        return mean, torch.full_like(mean, math.log(self.deterministic_std)), None

    def _critic_value(self, obs):
        if self.kind == "gaussian":
            return self.policy.predict_values(obs).squeeze(-1)
        q = self.policy.critic(obs, self._distribution(*self._params(obs)).mode())
        if isinstance(q, tuple):
            return torch.cat(q, dim=1).min(dim=1).values
        return q.mean(dim=2).min(dim=1).values  # TQC: (N, n_critics, n_quantiles)


def whole_batch_prior(prior):
    """A copy of an ``SB3Prior`` that runs SB3's own whole-batch calls, as ``SB3Prior`` did before its row blocks.

    ``SB3Prior`` runs the actor's and critics' MLPs through ``mlp_forward`` / ``mlp_heads`` (row
    blocks, stacked heads); the copy calls ``actor.get_action_dist_params``, ``forward_actor`` +
    ``action_net``, ``actor(obs)``, ``critic(obs, a)`` and ``predict_values`` on the whole batch
    (float32 only), sharing the networks: the "before" of ``benchmarks/prior_forward.py`` and of
    the planner's "before" in ``benchmarks/planner_latency.py``.
    """
    clone = copy.copy(prior)
    for name in ("_params", "_critic_value"):
        setattr(clone, name, types.MethodType(getattr(_WholeBatchCalls, name), clone))
    return clone


def machine_line(device: str, extra: str = "") -> str:
    """One line naming the machine, torch and the device."""
    import os

    try:
        from residual_mppi_gym.nn import cpu_has_bf16_units

        bf16 = {True: "bf16 units: yes", False: "bf16 units: no", None: "bf16 units: unknown"}[cpu_has_bf16_units()]
    except ImportError:  # pragma: no cover
        bf16 = ""
    name = torch.cuda.get_device_name() if device.startswith("cuda") else platform.processor() or platform.machine()
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    return (
        f"machine: {platform.machine()} {name}, {os.cpu_count()} CPUs ({bf16}), torch {torch.__version__}, "
        f"device {device}, load average {load:.2f} at start{extra}"
    )
