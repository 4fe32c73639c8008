"""SB3Prior and TorchPrior: log-probs equal SB3's own, modes equal predict, spaces checked."""

import gymnasium as gym
import numpy as np
import pytest
import torch
from sb3_contrib import TQC
from stable_baselines3 import A2C, DDPG, PPO, SAC, TD3

from residual_mppi_gym import MPPIConfig, ResidualMPPI, ResidualMPPIWrapper
from residual_mppi_gym.dynamics import PendulumDynamics
from residual_mppi_gym.errors import SpaceMismatchError, UnsupportedSpaceError
from residual_mppi_gym.priors import SB3Prior, TorchPrior
from residual_mppi_gym.rewards.pendulum import torque_penalty


def pendulum(low=-2.0, high=2.0):
    env = gym.make("Pendulum-v1")
    if (low, high) != (-2.0, 2.0):  # asymmetric bounds exercise the rescaling
        env = gym.wrappers.RescaleAction(env, min_action=low, max_action=high)
    return env


def model_of(algo, env):
    kwargs = {"learning_starts": 0} if algo in (SAC, TQC, TD3, DDPG) else {}
    return algo("MlpPolicy", env, seed=0, device="cpu", **kwargs)


def obs_batch(n=64, seed=0):
    rng = np.random.default_rng(seed)
    th, thdot = rng.uniform(-np.pi, np.pi, n), rng.uniform(-8, 8, n)
    return torch.as_tensor(np.stack([np.cos(th), np.sin(th), thdot], 1), dtype=torch.float32)


@pytest.mark.parametrize("algo", [SAC, TQC])
@pytest.mark.parametrize("bounds", [(-2.0, 2.0), (0.0, 3.0)])
def test_squashed_log_prob_equals_actor_action_log_prob(algo, bounds):
    model = model_of(algo, pendulum(*bounds))
    prior = SB3Prior(model)
    obs = obs_batch()
    with torch.no_grad():
        sb3_actions, sb3_log_prob = model.actor.action_log_prob(obs)
    inside = sb3_actions.abs().max(-1).values < 0.999
    assert inside.sum() > 50
    ours = prior.log_prob(obs, prior.from_sb3(sb3_actions))
    np.testing.assert_allclose(ours[inside].numpy(), sb3_log_prob[inside].numpy(), atol=1e-4, rtol=1e-5)


@pytest.mark.parametrize("algo", [PPO, A2C])
@pytest.mark.parametrize("bounds", [(-2.0, 2.0), (0.0, 3.0)])
def test_gaussian_log_prob_equals_evaluate_actions(algo, bounds):
    model = model_of(algo, pendulum(*bounds))
    prior = SB3Prior(model)
    obs = obs_batch()
    actions = torch.as_tensor(np.random.default_rng(1).uniform(bounds[0], bounds[1], (64, 1)), dtype=torch.float32)
    with torch.no_grad():
        _, sb3_log_prob, _ = model.policy.evaluate_actions(obs, actions)
    np.testing.assert_allclose(prior.log_prob(obs, actions).numpy(), sb3_log_prob.numpy(), atol=1e-5)


@pytest.mark.parametrize("algo", [TD3, DDPG])
def test_deterministic_prior_is_a_gaussian_of_stated_std_around_the_actor(algo):
    model = model_of(algo, pendulum(0.0, 3.0))
    prior = SB3Prior(model, deterministic_std=0.2)
    obs = obs_batch()
    actions = torch.as_tensor(np.random.default_rng(1).uniform(0.0, 3.0, (64, 1)), dtype=torch.float32)
    with torch.no_grad():
        mu = model.actor(obs)
    expected = torch.distributions.Normal(mu, 0.2).log_prob(prior.to_sb3(actions)).sum(-1)
    np.testing.assert_allclose(prior.log_prob(obs, actions).numpy(), expected.numpy(), atol=1e-5)


@pytest.mark.parametrize("algo", [SAC, TQC, PPO, A2C, TD3, DDPG])
def test_mode_equals_deterministic_predict(algo):
    model = model_of(algo, pendulum(0.0, 3.0))
    prior = SB3Prior(model)
    obs = obs_batch(16)
    predicted, _ = model.predict(obs.numpy(), deterministic=True)
    np.testing.assert_allclose(prior.mode(obs).numpy(), predicted, atol=1e-5)
    assert prior.has_value and prior.value(obs).shape == (16,)


def test_sac_value_is_min_over_q_heads_at_the_mode():
    model = model_of(SAC, pendulum())
    prior = SB3Prior(model)
    obs = obs_batch(8)
    with torch.no_grad():
        mean, _, _ = model.actor.get_action_dist_params(obs)
        q = torch.cat(model.critic(obs, torch.tanh(mean)), dim=1).min(1).values
    np.testing.assert_allclose(prior.value(obs).numpy(), q.numpy(), atol=1e-6)


def _sb3_value(model, obs):
    """The critic's value at the deterministic action, by SB3's own whole-batch calls."""
    if isinstance(model, (PPO, A2C)):
        return model.policy.predict_values(obs).squeeze(-1)
    action = model.policy.actor(obs, deterministic=True) if isinstance(model, (SAC, TQC)) else model.actor(obs)
    q = model.critic(obs, action)
    return torch.cat(q, dim=1).min(1).values if isinstance(q, tuple) else q.mean(dim=2).min(dim=1).values


@pytest.mark.parametrize("algo", [SAC, TQC, PPO, A2C, TD3, DDPG])
def test_row_blocked_forwards_equal_sb3_whole_batch_calls(algo):
    # 20,000 rows are several of mlp_forward's row blocks (2,048 rows of 256 per thread): the
    # blocked, head-stacked forwards give SB3's own whole-batch numbers up to float32 rounding.
    model = model_of(algo, pendulum(0.0, 3.0))
    prior = SB3Prior(model, deterministic_std=0.2)
    obs = obs_batch(20_000, seed=3)
    with torch.no_grad():
        if algo in (SAC, TQC):
            sb3_actions, expected = model.actor.action_log_prob(obs)
            actions = prior.from_sb3(sb3_actions)
            inside = sb3_actions.abs().max(-1).values < 0.999
        else:
            actions = torch.as_tensor(np.random.default_rng(1).uniform(0.0, 3.0, (20_000, 1)), dtype=torch.float32)
            inside = torch.ones(20_000, dtype=torch.bool)
            if algo in (PPO, A2C):
                _, expected, _ = model.policy.evaluate_actions(obs, actions)
            else:
                expected = torch.distributions.Normal(model.actor(obs), 0.2).log_prob(prior.to_sb3(actions)).sum(-1)
        value = _sb3_value(model, obs)
    assert inside.sum() > 10_000
    np.testing.assert_allclose(prior.log_prob(obs, actions)[inside].numpy(), expected[inside].numpy(), atol=1e-4, rtol=1e-5)
    np.testing.assert_allclose(prior.value(obs).numpy(), value.numpy(), atol=1e-4, rtol=1e-5)
    predicted, _ = model.predict(obs.numpy(), deterministic=True)
    np.testing.assert_allclose(prior.mode(obs).numpy(), predicted, atol=1e-5)


def test_boundary_actions_have_finite_log_prob_ordered_like_their_neighbours():
    model = model_of(SAC, pendulum())
    prior = SB3Prior(model)
    obs = obs_batch(4)
    at_bound = prior.log_prob(obs, torch.full((4, 1), 2.0))
    near = prior.log_prob(obs, torch.full((4, 1), 2.0 * (1 - 1e-3)))
    assert torch.isfinite(at_bound).all()
    np.testing.assert_allclose(at_bound.numpy(), near.numpy(), atol=1e-4)  # scored boundary_eps inside


def test_log_prob_follows_float64_planning():
    model = model_of(SAC, pendulum())
    prior = SB3Prior(model)
    obs = obs_batch(4).double()
    out = prior.log_prob(obs, torch.zeros(4, 1, dtype=torch.float64))
    assert out.dtype == torch.float64 and prior.mode(obs).dtype == torch.float64


def test_discrete_prior_is_refused():
    with pytest.raises(UnsupportedSpaceError, match=r"Box, got Discrete"):
        SB3Prior(PPO("MlpPolicy", "CartPole-v1", device="cpu"))


def test_non_sb3_object_is_refused():
    with pytest.raises(TypeError, match="SAC, TQC, PPO"):
        SB3Prior(object())


def test_prior_trained_on_other_observations_is_refused_by_the_wrapper():
    prior_model = PPO("MlpPolicy", "MountainCarContinuous-v0", device="cpu")  # obs (2,), act (1,) in [-1, 1]
    env = gym.wrappers.RescaleAction(pendulum(), -1.0, 1.0)  # same action Box, obs (3,)
    with pytest.raises(SpaceMismatchError, match=r"prior was made for observations of shape \(2,\).*\(3,\): is it the prior of"):
        ResidualMPPIWrapper(env, prior_model, torque_penalty(), PendulumDynamics())


def test_prior_with_other_action_bounds_is_refused():
    model = model_of(SAC, pendulum(0.0, 3.0))
    with pytest.raises(SpaceMismatchError, match=r"bounds differ: the env's: low=\[-2.\], high=\[2.\]; the prior's: low="):
        ResidualMPPI(SB3Prior(model), PendulumDynamics(), torque_penalty(), pendulum().action_space, MPPIConfig())


def test_torch_prior_sums_independent_dimensions_and_uses_the_mean():
    space = gym.spaces.Box(-1.0, 1.0, (2,))
    prior = TorchPrior(lambda x: torch.distributions.Normal(0.5 * x, 0.1), action_space=space)
    x = torch.tensor([[1.0, 4.0]])
    np.testing.assert_allclose(prior.mode(x).numpy(), [[0.5, 1.0]])  # clipped to the bounds
    expected = torch.distributions.Normal(0.5 * x, 0.1).log_prob(torch.zeros(1, 2)).sum(-1)
    np.testing.assert_allclose(prior.log_prob(x, torch.zeros(1, 2)).numpy(), expected.numpy())


def test_torch_prior_rejects_a_non_distribution():
    prior = TorchPrior(lambda x: x, action_space=gym.spaces.Box(-1.0, 1.0, (2,)))
    with pytest.raises(TypeError, match="Distribution"):
        prior.log_prob(torch.zeros(1, 2), torch.zeros(1, 2))


@pytest.mark.parametrize("algo", [SAC, PPO, TD3])
def test_shared_log_prob_equals_per_sample_log_prob(algo):
    prior = SB3Prior(model_of(algo, pendulum(0.0, 3.0)))
    obs = obs_batch(3)
    actions = torch.as_tensor(np.random.default_rng(2).uniform(0.0, 3.0, (3, 5, 1)), dtype=torch.float32)
    per_sample = prior.log_prob(obs.repeat_interleave(5, 0), actions.reshape(15, 1)).view(3, 5)
    np.testing.assert_allclose(
        prior.log_prob_shared(obs, actions).numpy(), per_sample.numpy(), rtol=1e-5, atol=2e-5
    )  # float32 GEMMs of other batch sizes
