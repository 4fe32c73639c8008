"""gSDE priors (``use_sde=True``): SB3Prior's log-prob and mode equal SB3's own, whatever the noise weights.

SB3's ``StateDependentNoiseDistribution`` is ``N(μ(x), diag(Σ_i z_i(x)² σ_ij² + ε))`` (tanh-squashed for
SAC/TQC and PPO with ``squash_output``); its exploration matrix (the sampled noise weights) chooses which
action ``sample()`` returns but is not part of the density. So what is matched here: ``log_prob`` against
``actor.action_log_prob`` at SB3's own samples (SAC, TQC), against ``evaluate_actions`` and
``get_distribution(obs).log_prob`` (PPO, A2C), before and after ``reset_noise``; ``mode`` against
``predict(deterministic=True)``.
"""

import gymnasium as gym
import numpy as np
import pytest
import torch
from sb3_contrib import TQC
from stable_baselines3 import A2C, PPO, SAC

from residual_mppi_gym import MPPIConfig, ResidualMPPIWrapper
from residual_mppi_gym.dynamics import PendulumDynamics
from residual_mppi_gym.priors import SB3Prior
from residual_mppi_gym.rewards.pendulum import torque_penalty


def pendulum(low=-2.0, high=2.0):
    env = gym.make("Pendulum-v1")
    if (low, high) != (-2.0, 2.0):  # asymmetric bounds exercise the rescaling
        env = gym.wrappers.RescaleAction(env, min_action=low, max_action=high)
    return env


def gsde_model(algo, env=None, **policy_kwargs):
    """An untrained gSDE model whose noise-weight log-stds are spread out (not SB3's uniform init)."""
    kwargs = {"learning_starts": 0} if algo in (SAC, TQC) else {}
    model = algo("MlpPolicy", env or pendulum(), use_sde=True, seed=0, device="cpu", policy_kwargs=policy_kwargs, **kwargs)
    net = model.policy.actor if algo in (SAC, TQC) else model.policy
    center = -2.0 if algo in (SAC, TQC) else -1.0  # SAC/TQC: most samples clear of tanh's saturation
    with torch.no_grad():
        net.log_std.copy_(torch.empty_like(net.log_std).normal_(center, 0.5, generator=torch.Generator().manual_seed(0)))
    return model


def obs_batch(n=64, seed=0):
    rng = np.random.default_rng(seed)
    th, thdot = rng.uniform(-np.pi, np.pi, n), rng.uniform(-8, 8, n)
    return torch.as_tensor(np.stack([np.cos(th), np.sin(th), thdot], 1), dtype=torch.float32)


@pytest.mark.parametrize("algo", [SAC, TQC])
@pytest.mark.parametrize("bounds", [(-2.0, 2.0), (0.0, 3.0)])
@pytest.mark.parametrize("policy_kwargs", [{}, {"use_expln": True, "clip_mean": 0.0}], ids=["default", "expln-noclip"])
def test_gsde_squashed_log_prob_equals_actor_action_log_prob(algo, bounds, policy_kwargs):
    model = gsde_model(algo, pendulum(*bounds), **policy_kwargs)
    prior = SB3Prior(model)
    assert prior.use_sde and "gSDE" in repr(prior)
    obs = obs_batch()
    for _ in range(2):  # two exploration matrices: SB3 samples differently, the density is the same
        model.actor.reset_noise()
        with torch.no_grad():
            sb3_actions, sb3_log_prob = model.actor.action_log_prob(obs)
        inside = sb3_actions.abs().max(-1).values < 0.999  # clear of the boundary clamp (boundary_eps)
        assert inside.sum() > 50
        ours = prior.log_prob(obs, prior.from_sb3(sb3_actions))
        np.testing.assert_allclose(ours[inside].numpy(), sb3_log_prob[inside].numpy(), atol=1e-4, rtol=1e-5)


@pytest.mark.parametrize("algo", [PPO, A2C])
@pytest.mark.parametrize(
    "policy_kwargs",
    [{}, {"full_std": False}, {"use_expln": True}, {"squash_output": True}],
    ids=["full", "shared", "expln", "squash"],
)
def test_gsde_gaussian_log_prob_equals_evaluate_actions(algo, policy_kwargs):
    model = gsde_model(algo, pendulum(0.0, 3.0), **policy_kwargs)
    prior = SB3Prior(model)
    obs = obs_batch()
    # actions in SB3's scale: (-1, 1) when squashed, else the env's units (here [0, 3])
    low, high = (-0.99, 0.99) if policy_kwargs.get("squash_output") else (0.0, 3.0)
    sb3_actions = torch.as_tensor(np.random.default_rng(1).uniform(low, high, (64, 1)), dtype=torch.float32)
    with torch.no_grad():
        _, from_evaluate, _ = model.policy.evaluate_actions(obs, sb3_actions)
        model.policy.reset_noise()  # new noise weights: the density does not read them
        from_distribution = model.policy.get_distribution(obs).log_prob(sb3_actions)
    ours = prior.log_prob(obs, prior.from_sb3(sb3_actions))
    np.testing.assert_allclose(ours.numpy(), from_evaluate.numpy(), atol=1e-5)
    np.testing.assert_allclose(ours.numpy(), from_distribution.numpy(), atol=1e-5)


@pytest.mark.parametrize(("algo", "policy_kwargs"), [(SAC, {}), (TQC, {}), (PPO, {}), (PPO, {"squash_output": True}), (A2C, {})])
def test_gsde_mode_equals_predict_deterministic(algo, policy_kwargs):
    model = gsde_model(algo, pendulum(0.0, 3.0), **policy_kwargs)
    obs = obs_batch()
    expected, _ = model.predict(obs.numpy(), deterministic=True)
    np.testing.assert_allclose(SB3Prior(model).mode(obs).numpy(), expected, atol=1e-5)


@pytest.mark.parametrize(("algo", "policy_kwargs"), [(SAC, {}), (PPO, {}), (PPO, {"squash_output": True})])
def test_gsde_log_prob_shared_equals_log_prob_and_value_runs(algo, policy_kwargs):
    model = gsde_model(algo, pendulum(0.0, 3.0), **policy_kwargs)
    prior = SB3Prior(model)
    obs = obs_batch(4)
    actions = torch.as_tensor(np.random.default_rng(2).uniform(0.05, 2.95, (4, 8, 1)), dtype=torch.float32)
    shared = prior.log_prob_shared(obs, actions)
    rows = prior.log_prob(obs.repeat_interleave(8, dim=0), actions.reshape(32, 1)).view(4, 8)
    assert shared.shape == (4, 8) and torch.isfinite(shared).all()
    torch.testing.assert_close(shared, rows, atol=1e-5, rtol=1e-5)
    assert prior.value(obs).shape == (4,)


def test_gsde_squashed_boundary_actions_are_finite():
    """A planned action at the bound (the planner clamps there) is scored boundary_eps inside it: finite."""
    prior = SB3Prior(gsde_model(SAC))
    obs = obs_batch(3)
    lp = prior.log_prob(obs, torch.tensor([[-2.0], [2.0], [0.0]]))
    assert torch.isfinite(lp).all()


def test_gsde_sac_prior_plans_in_the_wrapper():
    env = ResidualMPPIWrapper(
        pendulum(), gsde_model(SAC), torque_penalty(), PendulumDynamics(), config=MPPIConfig(samples=32, horizon=3)
    )
    env.reset(seed=0)
    _, _, _, _, info = env.step(env.action_space.sample())
    assert np.isfinite(info["executed_action"]).all()
    assert env.planner.prior.use_sde
