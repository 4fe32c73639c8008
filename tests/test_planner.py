"""Planner behaviour: objectives, bounds, top_ratio, determinism, non-finite models, bad input."""

import gymnasium as gym
import numpy as np
import pytest
import torch
from analytic import LinearGaussianTask

from residual_mppi_gym import MPPIConfig, ResidualMPPI
from residual_mppi_gym.errors import MissingComponentError, ShapeError, SpaceMismatchError, UnsupportedSpaceError
from residual_mppi_gym.priors import TorchPrior

X0 = np.array([-0.5, 0.3])


def make(task=None, objective="residual", **cfg):
    task = task or LinearGaussianTask()
    base = dict(horizon=4, samples=512, noise_std=0.5, temperature=0.5, prior_weight=1.0, seed=0, objective=objective)
    base.update(cfg)
    kwargs = {}
    if objective in ("guided", "full", "valued"):
        kwargs["basic_reward"] = lambda x, u, x1: -(u**2).sum(-1)
    return ResidualMPPI(
        task.prior(value=task.terminal_value), task.dynamics, task.addon_reward, task.action_space, MPPIConfig(**base), **kwargs
    )


# -- configuration --------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("horizon", 0),
        ("samples", -1),
        ("noise_std", 0.0),
        ("noise_std", [0.1, -1]),
        ("temperature", 0.0),
        ("prior_weight", -1.0),
        ("discount", 1.5),
        ("objective", "magic"),
        ("control_cost", "l1"),
        ("top_ratio", 0.0),
        ("dtype", "int32"),
        ("horizon", 2.5),
    ],
)
def test_config_rejects_bad_values_with_the_field_name(field, value):
    with pytest.raises(ValueError, match=f"MPPIConfig.{field}"):
        MPPIConfig(**{field: value})


def test_config_normalises_noise_and_dtype():
    cfg = MPPIConfig(noise_std=[0.1, 0.2], dtype="float64", samples=100, top_ratio=0.048)
    assert cfg.noise_std == (0.1, 0.2) and cfg.dtype is torch.float64 and cfg.top_k == 5
    with pytest.raises(AttributeError):
        cfg.samples = 3  # frozen


def test_noise_std_length_must_match_action_dimensions():
    task = LinearGaussianTask()
    with pytest.raises(SpaceMismatchError, match="noise_std"):
        ResidualMPPI(task.prior(), task.dynamics, task.addon_reward, task.action_space, MPPIConfig(noise_std=[0.1, 0.2]))


# -- objectives -------------------------------------------------------------------------------
@pytest.mark.parametrize("objective", ["residual", "greedy", "guided", "full", "valued"])
def test_every_objective_plans_a_finite_sequence_inside_bounds(objective):
    planner = make(objective=objective)
    seq = planner.plan_sequence(X0)
    assert seq.shape == (4, 1) and np.all(np.isfinite(seq))
    info = planner.last_info
    assert info.valid_fraction[0] == 1.0 and not info.fallback[0]
    assert 1.0 <= info.effective_sample_size[0] <= 512


def test_greedy_ignores_the_prior_weight_and_residual_with_zero_weight_is_greedy():
    a = make(objective="greedy", prior_weight=5.0).plan_sequence(X0)
    b = make(objective="greedy", prior_weight=0.01).plan_sequence(X0)
    c = make(objective="residual", prior_weight=0.0).plan_sequence(X0)
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(a, c)
    assert not np.allclose(a, make(objective="residual", prior_weight=1.0).plan_sequence(X0))


def test_full_uses_a_zero_nominal_and_needs_no_prior():
    task = LinearGaussianTask()
    planner = ResidualMPPI(
        None,
        task.dynamics,
        task.addon_reward,
        task.action_space,
        MPPIConfig(objective="full", samples=256),
        basic_reward=lambda x, u, x1: torch.zeros(len(x)),
    )
    planner.plan(X0)
    np.testing.assert_array_equal(planner.last_info.prior_action, np.zeros((1, 1)))


@pytest.mark.parametrize("objective", ["guided", "full", "valued"])
def test_objectives_that_need_the_basic_reward_say_so(objective):
    task = LinearGaussianTask()
    with pytest.raises(MissingComponentError, match="basic_reward"):
        ResidualMPPI(
            task.prior(value=task.terminal_value),
            task.dynamics,
            task.addon_reward,
            task.action_space,
            MPPIConfig(objective=objective),
        )


def test_valued_needs_a_prior_with_a_value_function():
    task = LinearGaussianTask()
    with pytest.raises(MissingComponentError, match="value function"):
        ResidualMPPI(
            task.prior(),
            task.dynamics,
            task.addon_reward,
            task.action_space,
            MPPIConfig(objective="valued"),
            basic_reward=lambda x, u, x1: torch.zeros(len(x)),
        )


def test_prior_based_objectives_need_a_prior():
    task = LinearGaussianTask()
    with pytest.raises(MissingComponentError, match="prior"):
        ResidualMPPI(None, task.dynamics, task.addon_reward, task.action_space, MPPIConfig(objective="residual"))


# -- bounds, top_ratio, determinism -----------------------------------------------------------
def test_samples_and_plan_respect_tight_bounds():
    task = LinearGaussianTask(bound=0.15)  # the nominal (0.21, ...) starts outside: clipped
    planner = make(task, noise_std=1.0)
    seq = planner.plan_sequence(X0)
    assert np.all(seq <= 0.15 + 1e-7) and np.all(seq >= -0.15 - 1e-7)
    assert planner.last_info.prior_action[0, 0] == pytest.approx(0.15)


def test_top_ratio_one_sample_is_the_argmax_sample():
    # Without the control cost the scores do not depend on λ, so a near-zero temperature
    # (the softmax collapses onto the best sample) must pick the same sample as top-1.
    top1 = make(samples=400, top_ratio=1 / 400, control_cost="none")
    argmax = make(samples=400, temperature=1e-12, control_cost="none")
    a, b = top1.plan_sequence(X0), argmax.plan_sequence(X0)
    assert top1.last_info.effective_sample_size[0] == pytest.approx(1.0)
    np.testing.assert_allclose(a, b, rtol=1e-6)
    assert not np.allclose(a, make(samples=400, control_cost="none").plan_sequence(X0))


def test_top_ratio_restricts_the_effective_sample_size():
    full = make(samples=1000, temperature=50.0)
    top = make(samples=1000, temperature=50.0, top_ratio=0.05)
    full.plan(X0), top.plan(X0)
    assert full.last_info.effective_sample_size[0] > 500
    assert top.last_info.effective_sample_size[0] <= 50 + 1e-6


def test_seeded_plans_repeat_and_reset_reseeds():
    p1, p2 = make(seed=7), make(seed=7)
    np.testing.assert_array_equal(p1.plan_sequence(X0), p2.plan_sequence(X0))
    assert not np.array_equal(make(seed=7).plan_sequence(X0), make(seed=8).plan_sequence(X0))
    p1.reset(7)
    np.testing.assert_array_equal(p1.plan_sequence(X0), make(seed=7).plan_sequence(X0))


def test_batched_planning_matches_shapes_and_rows_are_independent():
    planner = make(samples=20_000)
    obs = np.stack([X0, -X0, X0])
    seqs = planner.plan_batch(obs).numpy()
    assert seqs.shape == (3, 4, 1)
    np.testing.assert_allclose(seqs[0], seqs[2], atol=0.02)  # same observation, independent noise
    assert not np.allclose(seqs[0], seqs[1], atol=0.02)
    assert planner.last_info.prior_action.shape == (3, 1)


def test_first_action_replaces_the_nominal_first_action():
    planner = make()
    planner.plan(X0, first_action=[0.9])
    assert planner.last_info.prior_action[0, 0] == pytest.approx(0.9)


# -- non-finite models ---------------------------------------------------------------------------
def test_nan_samples_get_no_weight():
    task = LinearGaussianTask()

    def dynamics(x, u):  # any positive action breaks the model
        nxt = task.dynamics(x, u)
        return torch.where(u > 0.3, torch.nan, nxt)

    planner = ResidualMPPI(
        task.prior(),
        dynamics,
        task.addon_reward,
        task.action_space,
        MPPIConfig(horizon=1, samples=2000, noise_std=0.5, temperature=0.5, seed=0),
    )
    seq = planner.plan_sequence(X0)
    info = planner.last_info
    assert 0.2 < info.valid_fraction[0] < 0.9 and not info.fallback[0]
    assert seq[0, 0] <= 0.3 + 1e-6  # a convex combination of valid samples only


def test_all_nan_falls_back_to_the_prior_action():
    task = LinearGaussianTask()
    planner = ResidualMPPI(
        task.prior(),
        lambda x, u: torch.full_like(x, torch.inf),
        task.addon_reward,
        task.action_space,
        MPPIConfig(horizon=3, samples=64),
    )
    seq = planner.plan_sequence(X0)
    info = planner.last_info
    assert info.fallback[0] and info.valid_fraction[0] == 0.0 and info.effective_sample_size[0] == 0.0
    np.testing.assert_allclose(seq[0], info.prior_action[0])
    np.testing.assert_allclose(seq[0, 0], task.nominal(X0, 1)[0, 0], rtol=1e-6)  # the prior's action at x0


def test_nan_reward_gets_no_weight():
    task = LinearGaussianTask()
    planner = ResidualMPPI(
        task.prior(),
        task.dynamics,
        lambda x, u, x1: torch.where(u[:, 0] > 0.3, torch.nan, 0.0),
        task.action_space,
        MPPIConfig(horizon=1, samples=2000, noise_std=0.5, seed=0),
    )
    seq = planner.plan_sequence(X0)
    assert seq[0, 0] <= 0.3 + 1e-6 and planner.last_info.valid_fraction[0] < 0.9


# -- bad input -----------------------------------------------------------------------------------
def test_discrete_action_space_is_refused():
    task = LinearGaussianTask()
    with pytest.raises(UnsupportedSpaceError, match="Box"):
        ResidualMPPI(task.prior(), task.dynamics, task.addon_reward, gym.spaces.Discrete(3))


def test_prior_with_other_action_shape_is_refused():
    task = LinearGaussianTask()
    prior = TorchPrior(
        lambda x: torch.distributions.Normal(torch.zeros(len(x), 2), 1.0), action_space=gym.spaces.Box(-1, 1, (2,))
    )
    with pytest.raises(SpaceMismatchError, match=r"the env's: shape \(1,\), the prior's: \(2,\)"):
        ResidualMPPI(prior, task.dynamics, task.addon_reward, task.action_space)


def test_model_with_wrong_output_size_is_reported():
    task = LinearGaussianTask()
    planner = ResidualMPPI(task.prior(), lambda x, u: torch.cat([x, u], -1), task.addon_reward, task.action_space)
    with pytest.raises(ShapeError, match="dynamics model returned observations of shape"):
        planner.plan(X0)


@pytest.mark.parametrize("bad", [lambda x, u, x1: x1, lambda x, u, x1: x1[:, :1], lambda x, u, x1: 1.0])
def test_reward_of_wrong_shape_is_reported(bad):
    task = LinearGaussianTask()
    planner = ResidualMPPI(task.prior(), task.dynamics, bad, task.action_space)
    with pytest.raises(ShapeError, match=r"addon_reward must return a torch tensor of shape \(N,\)"):
        planner.plan(X0)


def test_non_finite_observation_is_refused():
    with pytest.raises(ValueError, match="NaN or inf"):
        make().plan([np.nan, 0.0])
