"""Dict (goal-conditioned) observations: the codec, models, datasets, SB3 priors and the wrapper."""

import json
from collections import OrderedDict

import gymnasium as gym
import gymnasium_robotics
import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env

from residual_mppi_gym import MPPIConfig, ResidualMPPIWrapper
from residual_mppi_gym.dynamics import DynamicsTrainingConfig, MLPDynamics, TransitionDataset, train_dynamics
from residual_mppi_gym.errors import SpaceMismatchError, UnsupportedSpaceError
from residual_mppi_gym.priors import SB3Prior, TorchPrior
from residual_mppi_gym.spaces import ObservationCodec
from residual_mppi_gym.wrappers import ExplorationNoiseCollector, OnlineDynamicsFinetuner, collect

gym.register_envs(gymnasium_robotics)
MAZE = "PointMaze_UMaze-v3"
Box = gym.spaces.Box


def maze(**kw):
    return gym.make(MAZE, max_episode_steps=50, **kw)


def goal_space(obs_shape=(4,)):
    parts = {
        "observation": Box(-5.0, 5.0, obs_shape),
        "achieved_goal": Box(-1.0, 1.0, (2,)),
        "desired_goal": Box(-1.0, 1.0, (2,)),
    }
    return gym.spaces.Dict(parts)  # a plain dict's keys are sorted (keyword arguments would keep their order)


def goal_reward(obs, action, next_obs):
    """The add-on reward a goal-conditioned user writes: dicts of (N, n_k) tensors."""
    return -torch.linalg.vector_norm(next_obs["achieved_goal"] - next_obs["desired_goal"], dim=-1)


@pytest.fixture(scope="module")
def maze_data():
    """~300 PointMaze transitions with random actions, and the env that made them."""
    env = ExplorationNoiseCollector(maze(), noise_std=0.6, seed=0)
    data = collect(env, lambda obs: np.zeros(2, np.float32), steps=300, seed=0, progress=False)
    return env.observation_space, data


@pytest.fixture(scope="module")
def her_sac():
    """A tiny, untrained SAC ``MultiInputPolicy`` with a HER replay buffer on PointMaze."""
    from stable_baselines3 import SAC, HerReplayBuffer

    return SAC(
        "MultiInputPolicy",
        maze(),
        replay_buffer_class=HerReplayBuffer,
        buffer_size=1000,
        learning_starts=100,
        policy_kwargs={"net_arch": [32, 32]},
        seed=0,
    )


# -- the codec ------------------------------------------------------------------------------
def test_flatten_matches_gymnasium_and_round_trips():
    space = maze().observation_space
    codec = ObservationCodec(space)
    space.seed(0)
    for _ in range(5):
        obs = space.sample()
        flat = codec.flatten(obs)
        np.testing.assert_array_equal(flat, gym.spaces.flatten(space, obs))
        back = codec.unflatten(flat)
        assert list(back) == list(space.spaces)
        for key in space.spaces:
            np.testing.assert_array_equal(back[key], obs[key])
            assert back[key].dtype == space[key].dtype
    assert codec.flat_space == gym.spaces.flatten_space(space)
    assert (codec.size, codec.static_keys, codec.dynamic_keys) == (8, ("desired_goal",), ("achieved_goal", "observation"))
    np.testing.assert_array_equal(codec.static_index, [2, 3])
    np.testing.assert_array_equal(codec.dynamic_index, [0, 1, 4, 5, 6, 7])


def test_batched_torch_round_trip_keeps_order_and_part_shapes():
    space = gym.spaces.Dict(OrderedDict(z=Box(-1.0, 1.0, (2, 3)), a=Box(-1.0, 1.0, (1,))))  # unsorted order is kept
    codec = ObservationCodec(space, static_keys=["a"])
    assert codec.keys == ("z", "a") and codec.size == 7
    flat = torch.randn(5, 7, dtype=torch.float64)
    parts = codec.unflatten_batch(flat)
    assert parts["z"].shape == (5, 2, 3) and parts["a"].shape == (5, 1)
    torch.testing.assert_close(parts["z"].reshape(5, 6), flat[:, :6], rtol=0, atol=0)
    assert torch.equal(codec.flatten_batch(parts), flat)
    lead = codec.unflatten_batch(flat.view(5, 1, 7))  # extra leading dims pass through
    assert lead["z"].shape == (5, 1, 2, 3)
    with pytest.raises(SpaceMismatchError, match=r"no key\(s\) \['a'\]"):
        codec.flatten_batch({"z": parts["z"]})
    with pytest.raises(SpaceMismatchError, match=r"obs\['a'\] has shape \(4, 1\), expected \(5, 1\)"):
        codec.flatten_batch({"z": parts["z"], "a": parts["a"][:4]})


def test_codec_survives_json():
    codec = ObservationCodec(goal_space((3,)), static_keys=["desired_goal", "achieved_goal"])
    again = ObservationCodec.from_dict(json.loads(json.dumps(codec.to_dict())))
    assert again.keys == codec.keys and again.static_keys == codec.static_keys and again.slices == codec.slices
    np.testing.assert_array_equal(again.flat_space.low, codec.flat_space.low)


def test_static_key_errors():
    with pytest.raises(ValueError, match=r"static key\(s\) \['goal'\] are not in"):
        ObservationCodec(goal_space(), static_keys=["goal"])
    with pytest.raises(ValueError, match="would predict nothing"):
        ObservationCodec(gym.spaces.Dict(desired_goal=Box(-1.0, 1.0, (2,))))
    assert ObservationCodec(gym.spaces.Dict(x=Box(-1.0, 1.0, (2,)))).static_keys == ()


@pytest.mark.parametrize(
    ("part", "why"),
    [
        (gym.spaces.Dict(inner=Box(-1.0, 1.0, (2,))), "nested Dict"),
        (gym.spaces.Discrete(3), "discrete parts"),
        (gym.spaces.MultiDiscrete([2, 3]), "discrete parts"),
        (gym.spaces.MultiBinary(2), "binary parts"),
        (gym.spaces.Tuple((Box(-1.0, 1.0, (1,)),)), "Tuple parts"),
    ],
)
def test_unsupported_parts_are_refused_naming_the_key(part, why):
    space = gym.spaces.Dict(observation=Box(-1.0, 1.0, (3,)), sensor=part)
    for build in (
        ObservationCodec,
        lambda s: TransitionDataset(s, Box(-1.0, 1.0, (1,))),
        lambda s: MLPDynamics(s, Box(-1.0, 1.0, (1,))),
    ):
        with pytest.raises(UnsupportedSpaceError, match=rf"key 'sensor' is a {type(part).__name__}.*{why}"):
            build(space)


# -- dynamics models ------------------------------------------------------------------------
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_desired_goal_passes_through_the_model_bit_exactly(maze_data, dtype, one_thread):
    space, data = maze_data
    model = MLPDynamics(space, gym.spaces.Box(-1.0, 1.0, (2,)), hidden=(16,))
    train_dynamics(model, data, DynamicsTrainingConfig(horizon=2, max_steps=20, eval_every=10, progress=False))
    codec = model.observation_codec
    assert model.net[0].in_features == 6 + 2 and model.net[-1].out_features == 6  # only the changing keys
    obs = torch.as_tensor(data.arrays()["obs"][:64], dtype=dtype)
    obs[:, codec.static_index] = torch.randn(64, 2, dtype=dtype) * 1e3  # goals far from anything seen
    act = torch.rand(64, 2, dtype=dtype) * 2 - 1
    next_obs = model(obs, act)
    assert next_obs.dtype == dtype
    assert torch.equal(next_obs[:, codec.static_index], obs[:, codec.static_index])
    assert not torch.equal(next_obs[:, codec.dynamic_index], obs[:, codec.dynamic_index])
    goal_free = obs.clone()
    goal_free[:, codec.static_index] = 0
    assert torch.equal(model(goal_free, act)[:, codec.dynamic_index], next_obs[:, codec.dynamic_index])


def test_dict_model_file_round_trip_and_checks(maze_data, tmp_path):
    space, data = maze_data
    model = MLPDynamics(space, Box(-1.0, 1.0, (2,)), hidden=(8,))
    model.fit_normalization(data)
    model.save(tmp_path / "m.pt")
    env = maze()
    loaded = MLPDynamics.load(tmp_path / "m.pt", env=env)
    assert loaded.observation_codec.keys == model.observation_codec.keys
    assert torch.load(tmp_path / "m.pt", weights_only=True)["format"] == "residual_mppi_gym.MLPDynamics/2"
    x, u = torch.randn(7, 8), torch.rand(7, 2)
    assert torch.equal(loaded(x, u), model(x, u))
    with pytest.raises(SpaceMismatchError, match="made for Dict observations"):
        MLPDynamics.load(tmp_path / "m.pt", observation_space=Box(-np.inf, np.inf, (8,)))
    with pytest.raises(SpaceMismatchError, match=r"keys \['achieved_goal', 'desired_goal', 'observation'\]"):
        MLPDynamics.load(tmp_path / "m.pt", observation_space=gym.spaces.Dict(observation=Box(-1.0, 1.0, (8,))))
    box = MLPDynamics(Box(-1.0, 1.0, (3,)), Box(-1.0, 1.0, (1,)), hidden=(8,))
    box.save(tmp_path / "b.pt")  # Box models keep the format every existing file has
    assert torch.load(tmp_path / "b.pt", weights_only=True)["format"] == "residual_mppi_gym.MLPDynamics/1"
    with pytest.raises(SpaceMismatchError, match="made for Box observations"):
        MLPDynamics.load(tmp_path / "b.pt", observation_space=goal_space((3,)))


def test_box_model_on_dict_data_is_refused(maze_data):
    _, data = maze_data
    with pytest.raises(SpaceMismatchError, match="holds Dict observations"):
        train_dynamics(MLPDynamics(Box(-np.inf, np.inf, (8,)), Box(-1.0, 1.0, (2,)), hidden=(8,)), data)


# -- datasets --------------------------------------------------------------------------------
def test_dict_dataset_stores_flat_rows_and_round_trips(maze_data, tmp_path):
    space, data = maze_data
    codec = data.observation_codec
    assert data.observation_space.shape == (8,) and codec.keys == tuple(space.spaces)
    arrays = data.arrays()
    assert len(data) == 300 and arrays["obs"].shape == (300, 8)
    goals = arrays["obs"][:, codec.static_index]
    same_episode = arrays["episode"][1:] == arrays["episode"][:-1]
    np.testing.assert_array_equal(goals[1:][same_episode], goals[:-1][same_episode])  # desired_goal is constant
    data.save(tmp_path / "d.npz")
    loaded = TransitionDataset.load(tmp_path / "d.npz", space, data.action_space)
    assert loaded.observation_codec.keys == codec.keys and loaded.observation_codec.static_keys == codec.static_keys
    for key, value in arrays.items():
        np.testing.assert_array_equal(loaded.arrays()[key], value)
    assert loaded.num_windows(4) == data.num_windows(4)
    with pytest.raises(SpaceMismatchError, match="made for Dict observations"):
        TransitionDataset.load(tmp_path / "d.npz", Box(-np.inf, np.inf, (8,)))
    loaded.extend(data)
    assert len(loaded) == 600
    with pytest.raises(SpaceMismatchError, match="stores Box observations"):
        ExplorationNoiseCollector(maze(), dataset=TransitionDataset(Box(-np.inf, np.inf, (8,)), data.action_space))


# -- SB3 priors --------------------------------------------------------------------------------
def test_sb3_multi_input_prior_matches_sb3(her_sac):
    prior = SB3Prior(her_sac, boundary_eps=1e-7)
    codec = prior.observation_codec
    assert codec is not None and prior.observation_space.shape == (8,)
    space = her_sac.observation_space
    space.seed(1)
    samples = [space.sample() for _ in range(64)]
    batch = {k: np.stack([s[k] for s in samples]) for k in space.spaces}
    obs_t, _ = her_sac.policy.obs_to_tensor(batch)
    torch.manual_seed(0)
    with torch.no_grad():
        actions, sb3_lp = her_sac.actor.action_log_prob(obs_t)
    flat = codec.flatten_batch(obs_t).double()
    for obs in (obs_t, flat):  # a dict of tensors or the planner's flat rows
        torch.testing.assert_close(prior.log_prob(obs, actions).float(), sb3_lp, atol=1e-4, rtol=1e-5)
    mode = prior.mode(flat)
    np.testing.assert_allclose(mode.numpy(), her_sac.predict(batch, deterministic=True)[0], atol=1e-5)
    shared = prior.log_prob_shared(flat[:4], actions[:12].reshape(4, 3, 2).double())
    torch.testing.assert_close(shared, prior.log_prob(flat[:4].repeat_interleave(3, 0), actions[:12].double()).view(4, 3))
    assert prior.value(flat).shape == (64,)
    with pytest.raises(SpaceMismatchError, match=r"lack key\(s\) \['desired_goal'\]"):
        prior.mode({k: v for k, v in obs_t.items() if k != "desired_goal"})


def test_sb3_dict_prior_with_vec_normalize(her_sac):
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    vec = VecNormalize(DummyVecEnv([maze]), norm_reward=False, norm_obs_keys=["observation", "achieved_goal"])
    vec.seed(0)
    vec.reset()
    for _ in range(20):
        vec.step(np.random.default_rng(0).uniform(-1, 1, (1, 2)))
    space = her_sac.observation_space
    space.seed(2)
    raw = {k: np.stack([space.sample()[k] for _ in range(8)]) for k in space.spaces}
    normalized = vec.normalize_obs(raw)
    plain, with_norm = SB3Prior(her_sac), SB3Prior(her_sac, vec_normalize=vec)
    as_t = {k: torch.as_tensor(v) for k, v in raw.items()}
    torch.testing.assert_close(
        with_norm.mode(as_t), plain.mode({k: torch.as_tensor(v, dtype=torch.float64) for k, v in normalized.items()})
    )


# -- the wrapper, end to end -------------------------------------------------------------------
def planning_env(her_sac, model, **kw):
    config = MPPIConfig(horizon=3, samples=32, noise_std=0.3, temperature=0.5, prior_weight=0.1, seed=0)
    return ResidualMPPIWrapper(maze(), her_sac, goal_reward, model, config=config, **kw)


def test_wrapper_plans_on_pointmaze_with_a_learned_model(maze_data, her_sac, one_thread):
    space, data = maze_data
    model = MLPDynamics(space, Box(-1.0, 1.0, (2,)), hidden=(32, 32))
    train_dynamics(model, data, DynamicsTrainingConfig(horizon=2, max_steps=60, eval_every=30, progress=False))
    env = planning_env(her_sac, model)
    assert env.observation_space == space and env.observation_codec.keys == tuple(space.spaces)

    def episode(seed):
        obs, _ = env.reset(seed=seed)
        trace = []
        for _ in range(4):
            before = obs
            obs, _, _, _, info = env.step(env.action_space.sample())
            assert set(obs) == set(space.spaces) and not info["plan"].fallback
            expected = -np.linalg.norm(obs["achieved_goal"] - obs["desired_goal"])
            assert info["addon_reward"] == pytest.approx(expected, rel=1e-5)
            np.testing.assert_array_equal(before["desired_goal"], obs["desired_goal"])
            trace.append((info["executed_action"].copy(), obs["observation"].copy()))
        return trace

    first, again = episode(5), episode(5)
    for (a1, o1), (a2, o2) in zip(first, again):
        np.testing.assert_array_equal(a1, a2)
        np.testing.assert_array_equal(o1, o2)
    check_env(env, skip_render_check=True)


def test_wrapper_refuses_priors_and_models_of_other_spaces(maze_data, her_sac, pendulum_sac):
    space, _ = maze_data
    model = MLPDynamics(space, Box(-1.0, 1.0, (2,)), hidden=(8,))
    with pytest.raises(UnsupportedSpaceError, match=r"prior reads Box observations of shape \(3,\).*FlattenObservation"):
        ResidualMPPIWrapper(maze(), pendulum_sac, goal_reward, model)
    other = MLPDynamics(goal_space((4,)), Box(-1.0, 1.0, (2,)), hidden=(8,))  # bounded Boxes: not the maze's
    with pytest.raises(SpaceMismatchError, match=r"the dynamics model was made for observations\['achieved_goal'\]"):
        planning_env(her_sac, other)
    flat = TorchPrior(lambda x: torch.distributions.Normal(torch.zeros(len(x), 2), 0.5), action_space=Box(-1.0, 1.0, (2,)))
    stated = TorchPrior(flat._fn, action_space=flat.action_space, observation_space=space)
    with pytest.raises(UnsupportedSpaceError, match="no observation_codec"):
        ResidualMPPIWrapper(maze(), stated, goal_reward, model)
    pendulum = gym.make("Pendulum-v1")
    mixed = gym.spaces.Dict({"state": pendulum.observation_space, "mode": gym.spaces.Discrete(2)})
    with pytest.raises(UnsupportedSpaceError, match="env observation space: key 'mode' is a Discrete"):
        ResidualMPPIWrapper(gym.wrappers.TransformObservation(pendulum, lambda o: {"state": o, "mode": 0}, mixed),
                            pendulum_sac, goal_reward, model)  # fmt: skip
    env = ResidualMPPIWrapper(maze(), flat, goal_reward, model, config=MPPIConfig(horizon=2, samples=8))
    env.reset(seed=0)
    env.step(env.action_space.sample())  # a prior with no stated space reads the flat rows


def test_finetuner_records_dict_transitions(maze_data, her_sac, one_thread):
    space, data = maze_data
    model = MLPDynamics(space, Box(-1.0, 1.0, (2,)), hidden=(8,))
    model.fit_normalization(data)
    fresh = TransitionDataset(space, data.action_space)
    config = DynamicsTrainingConfig(
        horizon=1, max_steps=5, eval_every=5, val_fraction=0.0, fit_normalization=False, progress=False
    )
    env = OnlineDynamicsFinetuner(planning_env(her_sac, model), model, fresh, every=3, config=config)
    env.reset(seed=0)
    for _ in range(3):
        env.step(env.action_space.sample())
    assert len(fresh) == 3 and len(env.histories) == 1


def test_model_files_written_before_dict_support_still_load():
    from residual_mppi_gym.assets import dynamics_path

    path = dynamics_path("swimmer_mlp")
    assert torch.load(path, weights_only=True)["format"] == "residual_mppi_gym.MLPDynamics/1"
    model = MLPDynamics.load(path, env=gym.make("Swimmer-v5"))
    assert model.observation_codec is None and model(torch.zeros(2, 8), torch.zeros(2, 2)).shape == (2, 8)


def test_addon_reward_wrapper_on_a_dict_env_gives_the_reward_dicts():
    from residual_mppi_gym import AddonRewardWrapper

    env = AddonRewardWrapper(maze(), goal_reward, weight=1.0)
    env.reset(seed=0)
    obs, total, _, _, info = env.step(np.array([0.5, -0.5], np.float32))
    expected = -np.linalg.norm(obs["achieved_goal"] - obs["desired_goal"])
    assert info["addon_reward"] == pytest.approx(expected, rel=1e-5)
    assert total == pytest.approx(info["basic_reward"] + expected, rel=1e-5)


def test_policy_predict_takes_vecenv_dict_observations(maze_data, her_sac, pendulum_sac, one_thread):
    from stable_baselines3.common.env_util import make_vec_env

    from residual_mppi_gym import ResidualMPPIPolicy

    space, _ = maze_data
    model = MLPDynamics(space, Box(-1.0, 1.0, (2,)), hidden=(16,))
    policy = ResidualMPPIPolicy(her_sac, goal_reward, model, config=MPPIConfig(horizon=2, samples=16, noise_std=0.3))
    assert policy.observation_codec is not None and policy.observation_codec.keys == tuple(space.spaces)
    venv = make_vec_env(lambda: maze(), n_envs=2, seed=0)
    obs = venv.reset()
    actions, _ = policy.predict(obs)
    assert actions.shape == (2, 2) and np.all(np.abs(actions) <= 1.0)
    one, _ = policy.predict({k: v[1] for k, v in obs.items()})
    assert one.shape == (2,)
    box_policy = ResidualMPPIPolicy(pendulum_sac, lambda x, u, x1: x1[:, 0], lambda x, u: x, config=MPPIConfig(samples=8))
    with pytest.raises(TypeError, match="dict observation"):
        box_policy.predict(obs)
