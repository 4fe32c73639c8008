"""MuJoCoSimulatorDynamics: the env's own simulator as a batched model reproduces env.step."""

import gymnasium as gym
import numpy as np
import pytest
import torch

mujoco = pytest.importorskip("mujoco")
pytest.importorskip("gymnasium.envs.mujoco")

from residual_mppi_gym import MPPIConfig, ResidualMPPI  # noqa: E402
from residual_mppi_gym.dynamics.simulator import MuJoCoSimulatorDynamics  # noqa: E402
from residual_mppi_gym.errors import ShapeError  # noqa: E402
from residual_mppi_gym.priors import TorchPrior  # noqa: E402

INTEGRATION = mujoco.mjtState.mjSTATE_INTEGRATION
FULLPHYSICS = mujoco.mjtState.mjSTATE_FULLPHYSICS
ATOL = 1e-8

ENVS = [
    pytest.param("HalfCheetah-v5", {}, id="HalfCheetah"),
    pytest.param("Hopper-v5", {}, id="Hopper"),
    pytest.param("Swimmer-v5", {}, id="Swimmer"),
    pytest.param("Walker2d-v5", {}, id="Walker2d"),
    pytest.param("Ant-v5", {"include_cfrc_ext_in_observation": False}, id="Ant-no-cfrc"),
    pytest.param("Ant-v5", {}, id="Ant-cfrc"),
    pytest.param("Ant-v4", {"use_contact_forces": True}, id="Ant-v4-cfrc"),
    pytest.param("InvertedPendulum-v5", {}, id="InvertedPendulum"),
]
NO_CONTACTS = ("Swimmer-v5", "InvertedPendulum-v5")


def get_state(env, spec=INTEGRATION):
    u = env.unwrapped
    out = np.empty(mujoco.mj_stateSize(u.model, spec))
    mujoco.mj_getState(u.model, u.data, out, spec)
    return out


def set_state(env, state):
    u = env.unwrapped
    mujoco.mj_setState(u.model, u.data, state, INTEGRATION)


def warmed_up(name, kwargs, steps=20, seed=0):
    """An env after reset(seed) and a few seeded random steps; returns (env, obs)."""
    env = gym.make(name, **kwargs)
    obs, _ = env.reset(seed=seed)
    env.action_space.seed(seed)
    for _ in range(steps):
        obs, *_ = env.step(env.action_space.sample())
    return env, obs


def random_actions(env, count, seed=1):
    rng = np.random.default_rng(seed)
    low, high = env.action_space.low, env.action_space.high
    # A little outside the bounds too: MuJoCo clamps ctrl in both the env and the model.
    return rng.uniform(1.2 * low, 1.2 * high, size=(count, *env.action_space.shape)).astype(np.float32)


@pytest.mark.parametrize(("name", "kwargs"), ENVS)
def test_one_step_matches_env_for_each_action(name, kwargs):
    env, obs = warmed_up(name, kwargs, steps=18)  # the seeded Ant touches the ground then
    sim = MuJoCoSimulatorDynamics(env, nthread=2)
    before = get_state(env)

    state = sim.initial_state(torch.as_tensor(obs[None]), env)
    assert state.shape == (1, sim.state_size) and state.dtype == torch.float64
    np.testing.assert_allclose(sim.observe(state)[0].numpy(), obs, rtol=0, atol=1e-12)

    actions = random_actions(env, 6)
    next_state = sim.step(state.repeat(6, 1), torch.as_tensor(actions, dtype=torch.float64))
    pred = sim.observe(next_state).numpy()
    np.testing.assert_array_equal(get_state(env), before)  # the model never touches the env

    contact = 0
    for i, action in enumerate(actions):
        set_state(env, before)
        nxt, *_ = env.step(action)
        np.testing.assert_allclose(pred[i], nxt, rtol=0, atol=ATOL, err_msg=f"action {i}")
        np.testing.assert_allclose(next_state[i, : sim.physics_size].numpy(), get_state(env, FULLPHYSICS), rtol=0, atol=ATOL)
        contact = max(contact, env.unwrapped.data.ncon)
    assert contact > 0 or name in NO_CONTACTS  # the steps include contacts
    clipped = np.clip(actions, env.action_space.low, env.action_space.high)
    assert len({tuple(row) for row in np.round(pred, 6)}) == len({tuple(row) for row in clipped}) > 1  # different outcomes
    if name == "Ant-v5" and not kwargs:  # Ant observes contact forces, here non-zero
        assert sim.state_size == sim.physics_size + 78
        assert np.abs(obs[-78:]).max() > 0 and np.abs(pred[:, -78:]).max() > 0


@pytest.mark.parametrize(("name", "kwargs"), ENVS)
def test_five_steps_match_env(name, kwargs):
    env, obs = warmed_up(name, kwargs, steps=15)
    sim = MuJoCoSimulatorDynamics(env, nthread=2)
    actions = [env.action_space.sample() for _ in range(5)]  # the seeded sequence goes on (with contacts)
    state = sim.initial_state(torch.as_tensor(obs[None]), env)
    contact = 0
    for t, action in enumerate(actions):
        state = sim.step(state, torch.as_tensor(action[None], dtype=torch.float64))
        nxt, *_ = env.step(action)
        np.testing.assert_allclose(sim.observe(state)[0].numpy(), nxt, rtol=0, atol=ATOL, err_msg=f"step {t}")
        contact = max(contact, env.unwrapped.data.ncon)
    assert contact > 0 or name in NO_CONTACTS  # the steps include contacts
    np.testing.assert_allclose(state[0, : sim.physics_size].numpy(), get_state(env, FULLPHYSICS), rtol=0, atol=ATOL)


def test_rows_are_independent_and_threads_agree():
    env, obs = warmed_up("Hopper-v5", {})
    one, two = MuJoCoSimulatorDynamics(env, nthread=1), MuJoCoSimulatorDynamics(env, nthread=2)
    state = one.initial_state(torch.as_tensor(obs[None]), env).repeat(40, 1)
    state[:, one._qvel_at :] += torch.linspace(-0.5, 0.5, 40, dtype=torch.float64)[:, None]  # 40 different states
    actions = torch.as_tensor(random_actions(env, 40), dtype=torch.float64)
    out = one.step(state, actions)
    assert torch.equal(two.step(state, actions), out)
    perm = torch.randperm(40, generator=torch.Generator().manual_seed(0))
    assert torch.equal(one.step(state[perm], actions[perm]), out[perm])
    assert torch.equal(one.step(state[:7], actions[:7]), out[:7])


def test_dtype_and_device_follow_the_input():
    env, obs = warmed_up("HalfCheetah-v5", {}, steps=3)
    sim = MuJoCoSimulatorDynamics(env, nthread=1)
    state = sim.initial_state(torch.as_tensor(obs[None], dtype=torch.float32).repeat(3, 1), env)
    assert state.shape == (3, 19) and state.dtype == torch.float32
    nxt = sim.step(state, torch.zeros(3, 6))
    assert nxt.dtype == torch.float32 and sim.observe(nxt).shape == (3, 17)
    assert sim.dt == pytest.approx(env.unwrapped.dt)


def test_observation_options_are_read_from_the_env():
    env, obs = warmed_up("Swimmer-v5", {"exclude_current_positions_from_observation": False}, steps=3)
    sim = MuJoCoSimulatorDynamics(env, nthread=1)
    assert sim.observation_size == obs.shape[0] == 10
    np.testing.assert_allclose(sim.observe(sim.initial_state(torch.as_tensor(obs[None]), env))[0].numpy(), obs, atol=1e-12)

    env, obs = warmed_up("Ant-v5", {"contact_force_range": (-0.5, 0.5)}, steps=18)
    sim = MuJoCoSimulatorDynamics(env, nthread=1)
    pred = sim.observe(sim.initial_state(torch.as_tensor(obs[None]), env))[0].numpy()
    np.testing.assert_allclose(pred, obs, atol=1e-12)
    assert np.abs(pred[-78:]).max() == pytest.approx(0.5)


def test_observation_fn_for_other_mujoco_envs():
    env, obs = warmed_up("HalfCheetah-v5", {}, steps=3)
    sim = MuJoCoSimulatorDynamics(env, observation_fn=lambda qpos, qvel: torch.cat([qpos[:, 1:], qvel], dim=-1), nthread=1)
    np.testing.assert_allclose(sim.observe(sim.initial_state(torch.as_tensor(obs[None]), env))[0].numpy(), obs, atol=1e-12)
    with pytest.raises(ValueError, match="observation space"):
        MuJoCoSimulatorDynamics(env, observation_fn=lambda qpos, qvel: qpos, nthread=1)


def test_errors():
    env, obs = warmed_up("HalfCheetah-v5", {}, steps=1)
    sim = MuJoCoSimulatorDynamics(env, nthread=1)
    with pytest.raises(ValueError, match="needs the live env"):
        sim.initial_state(torch.as_tensor(obs[None]))
    with pytest.raises(TypeError, match="MuJoCo env"):
        MuJoCoSimulatorDynamics(gym.make("Pendulum-v1"))
    with pytest.raises(TypeError, match="MuJoCo env"):
        sim.initial_state(torch.zeros(1, 17), gym.make("Pendulum-v1"))
    with pytest.raises(TypeError, match="observation_fn"):
        MuJoCoSimulatorDynamics(gym.make("InvertedDoublePendulum-v5"))  # observes site positions: not built in
    with pytest.raises(ValueError, match="does not match"):
        sim.initial_state(torch.zeros(1, 17), gym.make("Hopper-v5"))
    with pytest.raises(ValueError, match="nthread"):
        MuJoCoSimulatorDynamics(env, nthread=0)
    state = sim.initial_state(torch.as_tensor(obs[None]), env)
    with pytest.raises(ShapeError):
        sim.step(state, torch.zeros(1, 5))
    with pytest.raises(ShapeError):
        sim.observe(state[:, :-1])


def test_plans_inside_residual_mppi():
    env, obs = warmed_up("HalfCheetah-v5", {}, steps=5)
    m = env.action_space.shape[0]
    prior = TorchPrior(lambda x: torch.distributions.Normal(torch.zeros(x.shape[0], m), 0.3), action_space=env.action_space)
    sim = MuJoCoSimulatorDynamics(env, nthread=2)
    planner = ResidualMPPI(
        prior, sim, lambda x, u, x1: -x1[:, 2].abs(), env.action_space, MPPIConfig(horizon=2, samples=32, seed=0)
    )
    before = get_state(env)
    action = planner.plan(obs, state=planner.initial_state(obs, env))
    assert action.shape == (m,) and np.isfinite(action).all()
    assert np.all(action >= env.action_space.low) and np.all(action <= env.action_space.high)
    assert planner.last_info.valid_fraction[0] == 1.0
    np.testing.assert_array_equal(get_state(env), before)
    with pytest.raises(ValueError, match="needs the live env"):
        planner.plan(obs)
