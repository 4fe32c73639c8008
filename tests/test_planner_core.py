"""The tensor planner core, its Box adapter, the deprecated env= path and the state-is-observation flag."""

import ast
import pathlib
import warnings

import gymnasium as gym
import numpy as np
import pytest
import torch

import residual_mppi_gym
from residual_mppi_gym import MPPIConfig, ResidualMPPI
from residual_mppi_gym.dynamics import ObservationDynamics, PendulumDynamics, PendulumStateDynamics
from residual_mppi_gym.dynamics.base import state_is_observation
from residual_mppi_gym.errors import SpaceMismatchError
from residual_mppi_gym.planner import PlanDiagnostics, PlanInfo, ResidualMPPICore
from residual_mppi_gym.priors import TorchPrior

PLANNER = pathlib.Path(residual_mppi_gym.__file__).parent / "planner"
SPACE = gym.spaces.Box(-2.0, 2.0, (1,), dtype=np.float32)
CONFIG = MPPIConfig(horizon=4, samples=64, noise_std=0.5, temperature=0.5, prior_weight=0.1, seed=3)


def prior():
    return TorchPrior(lambda x: torch.distributions.Normal(-0.5 * x[:, 2:3], 0.7), action_space=SPACE)


def reward(x, u, x1):
    return -(x1[:, 2] ** 2) - 0.1 * (u**2).sum(-1)


def pendulum_obs(env_seed=0):
    env = gym.make("Pendulum-v1")
    obs, _ = env.reset(seed=env_seed)
    return env, obs


@pytest.mark.parametrize("module", ["core.py", "objectives.py", "config.py"])
def test_core_modules_do_not_import_gymnasium(module):
    tree = ast.parse((PLANNER / module).read_text())
    names = [a.name for node in ast.walk(tree) if isinstance(node, ast.Import) for a in node.names]
    names += [node.module or "" for node in ast.walk(tree) if isinstance(node, ast.ImportFrom)]
    assert not [n for n in names if n.split(".")[0] == "gymnasium"]


def test_public_names_stay_importable():
    import residual_mppi_gym.planner.core as core
    from residual_mppi_gym.planner.box import ResidualMPPI as box_planner
    from residual_mppi_gym.planner.diagnostics import PlanDiagnostics as core_diagnostics

    assert box_planner is ResidualMPPI and core_diagnostics is PlanDiagnostics
    assert not hasattr(core, "ResidualMPPI")  # the core does not re-export its adapter (CHANGELOG.md)
    assert issubclass(ResidualMPPI, ResidualMPPICore)
    assert residual_mppi_gym.PlanInfo is PlanInfo


def test_core_plans_exactly_like_the_box_adapter():
    _, obs = pendulum_obs()
    box = ResidualMPPI(prior(), PendulumDynamics(), reward, SPACE, CONFIG)
    core = ResidualMPPICore(prior(), PendulumDynamics(), reward, torch.tensor([-2.0]), torch.tensor([2.0]), config=CONFIG)
    batch = torch.as_tensor(np.stack([obs, obs * 0.5]), dtype=torch.float32)
    np.testing.assert_array_equal(box.plan_batch(batch).numpy(), core.plan_batch(batch).numpy())
    np.testing.assert_array_equal(box.last_info.action, core.last_info.action)
    assert torch.equal(core.low, torch.tensor([-2.0])) and torch.equal(core.high, torch.tensor([2.0]))


def test_core_accepts_infinite_bounds_and_refuses_bad_ones():
    make = lambda low, high: ResidualMPPICore(prior(), PendulumDynamics(), reward, low, high, config=CONFIG)  # noqa: E731
    planner = make([-np.inf], [np.inf])
    assert planner.plan_batch(torch.zeros(1, 3)).shape == (1, 4, 1)
    with pytest.raises(SpaceMismatchError, match="1-D"):
        make([[-1.0]], [[1.0]])
    with pytest.raises(SpaceMismatchError, match="1-D"):
        make([-1.0], [1.0, 1.0])
    with pytest.raises(ValueError, match="low <= high"):
        make([1.0], [-1.0])
    with pytest.raises(SpaceMismatchError, match=r"observation space \(4,\)"):
        ResidualMPPICore(prior(), PendulumDynamics(), reward, [-2.0], [2.0], config=CONFIG, observation_size=4).plan_batch(
            torch.zeros(1, 3)
        )


def test_box_adapter_refuses_a_non_flat_observation_space():
    with pytest.raises(SpaceMismatchError, match="1-D Box"):
        ResidualMPPI(prior(), PendulumDynamics(), reward, SPACE, CONFIG, observation_space=gym.spaces.Box(-1, 1, (2, 3)))


def test_the_env_keyword_is_gone_and_state_plans():
    env, obs = pendulum_obs()
    planner = ResidualMPPI(prior(), PendulumStateDynamics(), reward, SPACE, CONFIG)
    for plan, given in ((planner.plan, obs), (planner.plan_sequence, obs), (planner.plan_batch, obs[None])):
        with pytest.raises(TypeError, match="env"):
            plan(given, env=env)  # removed (CHANGELOG.md): state=planner.initial_state(obs, env)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        action = planner.plan(obs, state=planner.initial_state(obs, env))
    assert action.shape == SPACE.shape and np.isfinite(action).all()


def test_initial_state_reads_the_env_and_is_none_for_a_plain_model():
    env, obs = pendulum_obs()
    stateful = ResidualMPPI(prior(), PendulumStateDynamics(), reward, SPACE, CONFIG)
    state = stateful.initial_state(obs, env)
    np.testing.assert_allclose(state.numpy()[0], env.unwrapped.state, rtol=1e-6)
    assert stateful.initial_state(np.stack([obs, obs]), env).shape == (2, 2)
    assert ResidualMPPI(prior(), PendulumDynamics(), reward, SPACE, CONFIG).initial_state(obs, env) is None


class IdentityObserved:
    """A stateful model whose state is its observation, without saying so (no flag)."""

    def __init__(self, flag=None):
        self.fn = PendulumDynamics()
        if flag is not None:
            self.state_is_observation = flag

    def initial_state(self, obs, env=None):
        return obs

    def step(self, state, action):
        return self.fn(state, action)

    def observe(self, state):
        return state


@pytest.mark.parametrize("flag", [None, False, True])
def test_state_is_observation_is_a_flag_not_an_identity_check(flag):
    _, obs = pendulum_obs()
    model = IdentityObserved(flag)
    assert state_is_observation(model) is bool(flag)
    assert state_is_observation(ObservationDynamics(PendulumDynamics()))
    plain = ResidualMPPI(prior(), PendulumDynamics(), reward, SPACE, CONFIG)
    other = ResidualMPPI(prior(), model, reward, SPACE, CONFIG)
    assert plain._state_is_observation and other._state_is_observation is bool(flag)
    np.testing.assert_array_equal(plain.plan_sequence(obs), other.plan_sequence(obs))
