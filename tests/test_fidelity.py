"""Planning fidelity (pipelines/fidelity.py): a perfect model ranks samples as the simulator does, a noisy one does not."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest
import torch

from residual_mppi_gym.pipelines.fidelity import FidelityConfig, measure_fidelity, top_k_gain_share
from residual_mppi_gym.tasks import get_task


class ObservationSimulator:
    """HalfCheetah's exact dynamics in observation space (the excluded x does not change the physics)."""

    dtype = torch.float64

    def __init__(self, noise: float = 0.0, seed: int = 0) -> None:
        env = get_task("halfcheetah").make_env()
        self.model, self.frame_skip = env.unwrapped.model, env.unwrapped.frame_skip
        self.data = mujoco.MjData(self.model)
        self.noise, self.rng = noise, np.random.default_rng(seed)
        env.close()

    def __call__(self, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        nq = self.model.nq
        out = np.empty(tuple(obs.shape))
        for i, (o, a) in enumerate(zip(obs.numpy(), action.numpy())):
            mujoco.mj_resetData(self.model, self.data)
            self.data.qpos[:] = np.concatenate([[0.0], o[: nq - 1]])
            self.data.qvel[:] = o[nq - 1 :]
            self.data.ctrl[:] = a
            mujoco.mj_step(self.model, self.data, nstep=self.frame_skip)
            out[i] = np.concatenate([self.data.qpos[1:], self.data.qvel])
        if self.noise:
            out += self.noise * self.rng.standard_normal(out.shape)
        return torch.as_tensor(out, dtype=obs.dtype)


def test_top_k_gain_share_known_values() -> None:
    true = np.array([0.0, 1.0, 2.0, 3.0])
    assert top_k_gain_share(true, true, 1) == pytest.approx(1.0)
    assert top_k_gain_share(np.array([0.0, 0.0, 1.0, 0.0]), true, 1) == pytest.approx((2.0 - 1.5) / (3.0 - 1.5))
    assert np.isnan(top_k_gain_share(np.arange(4.0), np.ones(4), 2))


def test_perfect_model_matches_the_simulator_and_noise_breaks_it() -> None:
    task = get_task("halfcheetah")
    config = FidelityConfig(episodes=1, every=10, max_steps=30, samples=64, top_k=5)
    result = measure_fidelity(
        task, {"exact": ObservationSimulator(), "noisy": ObservationSimulator(noise=3.0)}, config, progress=False
    )
    rows = result["models"]
    assert result["states"] == 3
    assert result["addon_spread"] > 0 and result["prior_term_spread"] > 0
    assert rows["exact"]["correlation"] > 0.999
    assert rows["exact"]["top_k_gain_share"] > 0.99
    assert rows["exact"]["abs_bias"] < 1e-3
    assert abs(rows["noisy"]["correlation"]) < 0.5
    assert rows["noisy"]["top_k_gain_share"] < 0.6


def test_config_rejects_bad_counts() -> None:
    with pytest.raises(ValueError, match="episodes"):
        FidelityConfig(episodes=0)


def test_prior_term_spread_scales_with_prior_weight() -> None:
    task = get_task("halfcheetah")
    small = measure_fidelity(
        task, {}, FidelityConfig(episodes=1, every=10, max_steps=20, samples=32, prior_weight=1e-3), progress=False
    )
    large = measure_fidelity(
        task, {}, FidelityConfig(episodes=1, every=10, max_steps=20, samples=32, prior_weight=1e-1), progress=False
    )
    assert large["prior_term_spread"] == pytest.approx(100 * small["prior_term_spread"], rel=1e-9)
    assert large["addon_spread"] == pytest.approx(small["addon_spread"], rel=1e-12)
