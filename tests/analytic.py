"""A linear-Gaussian-quadratic system whose Residual-MPPI target has a closed-form mean.

With ``x_{t+1} = A x_t + B u_t``, a Gaussian prior ``π(u|x) = N(Kx + c, s²I)`` and the add-on
``r_R = -½ (x_{t+1} - g)ᵀ Q (x_{t+1} - g)``, the score ``S(U)`` is quadratic in ``U``, so the
distribution MPPI estimates, ``q*(U) ∝ exp(S(U)/λ)·N(U; 0, Σ)``, is Gaussian with a mean that
solves one linear system.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import gymnasium as gym
import numpy as np
import torch

from residual_mppi_gym.priors import TorchPrior


@dataclass
class LinearGaussianTask:
    A: np.ndarray = field(default_factory=lambda: np.array([[1.0, 0.1], [0.0, 1.0]]))
    B: np.ndarray = field(default_factory=lambda: np.array([[0.0], [0.1]]))
    K: np.ndarray = field(default_factory=lambda: np.array([[-0.5, -0.8]]))
    c: np.ndarray = field(default_factory=lambda: np.array([0.2]))
    s: float = 0.5
    Q: np.ndarray = field(default_factory=lambda: np.diag([4.0, 1.0]))
    g: np.ndarray = field(default_factory=lambda: np.array([1.0, 0.0]))
    bound: float = 100.0

    @property
    def action_space(self) -> gym.spaces.Box:
        return gym.spaces.Box(-self.bound, self.bound, (self.B.shape[1],), dtype=np.float64)

    def dynamics(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        A = torch.as_tensor(self.A, dtype=x.dtype)
        B = torch.as_tensor(self.B, dtype=x.dtype)
        return x @ A.T + u @ B.T

    def addon_reward(self, x: torch.Tensor, u: torch.Tensor, x1: torch.Tensor) -> torch.Tensor:
        d = x1 - torch.as_tensor(self.g, dtype=x.dtype)
        return -0.5 * (d @ torch.as_tensor(self.Q, dtype=x.dtype) * d).sum(-1)

    def prior(self, value=None) -> TorchPrior:
        def dist(x: torch.Tensor) -> torch.distributions.Distribution:
            mean = x @ torch.as_tensor(self.K, dtype=x.dtype).T + torch.as_tensor(self.c, dtype=x.dtype)
            return torch.distributions.Normal(mean, self.s)

        return TorchPrior(dist, action_space=self.action_space, value=value)

    def nominal(self, x0: np.ndarray, horizon: int) -> np.ndarray:
        """The prior's mode rolled through the model, ``(T, m)``."""
        out, x = [], np.asarray(x0, dtype=float)
        for _ in range(horizon):
            u = self.K @ x + self.c
            out.append(u)
            x = self.A @ x + self.B @ u
        return np.array(out)

    def log_prior(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """``log π(u|x)`` as a batched reward (for the guided/full objectives)."""
        return self.prior().log_prob(x, u)

    def terminal_value(self, x: torch.Tensor) -> torch.Tensor:
        """``V(x) = -½ (x - g)ᵀ Q_f (x - g)`` with ``Q_f = 2Q``."""
        d = x - torch.as_tensor(self.g, dtype=x.dtype)
        return -(d @ torch.as_tensor(self.Q, dtype=x.dtype) * d).sum(-1)

    def optimal_mean(
        self,
        x0: np.ndarray,
        horizon: int,
        prior_weight: float,
        temperature: float,
        noise_std: float,
        discount: float,
        addon_weight: float = 1.0,
        terminal_weight: float = 0.0,
    ) -> np.ndarray:
        """The mean of ``q*(U)``, ``(T, m)``.

        The score is ``Σ_t γ^t (addon_weight·r_R + prior_weight·log π) + terminal_weight·γ^T·V(x_T)``.
        """
        n, m = self.B.shape
        dim = horizon * m
        a, M = np.asarray(x0, dtype=float), np.zeros((n, dim))
        P = np.eye(dim) / noise_std**2
        b = np.zeros(dim)
        for t in range(horizon):
            E = np.zeros((m, dim))
            E[:, t * m : (t + 1) * m] = np.eye(m)
            G, h = E - self.K @ M, self.K @ a + self.c
            a1, M1 = self.A @ a, self.A @ M + self.B @ E
            w = discount**t / temperature
            P += w * (prior_weight / self.s**2 * G.T @ G + addon_weight * M1.T @ self.Q @ M1)
            b += w * (prior_weight / self.s**2 * G.T @ h + addon_weight * M1.T @ self.Q @ (self.g - a1))
            a, M = a1, M1
        if terminal_weight:
            w = terminal_weight * discount**horizon / temperature
            P += w * 2 * M.T @ self.Q @ M
            b += w * 2 * M.T @ self.Q @ (self.g - a)
        return np.linalg.solve(P, b).reshape(horizon, m)
