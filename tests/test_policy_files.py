"""ResidualMPPIPolicy.save / load: data round-trips bit for bit, and a bad file, env or call is refused clearly."""

import base64
import hashlib
import io
import json
import pathlib
import pickle
import re
import zipfile

import cloudpickle
import gymnasium as gym
import numpy as np
import pytest
import torch
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

from residual_mppi_gym import MPPIConfig, ResidualMPPIPolicy
from residual_mppi_gym.dynamics import MLPDynamics, PendulumDynamics
from residual_mppi_gym.errors import CorruptFileError, MissingComponentError, SpaceMismatchError, UntrustedFileError
from residual_mppi_gym.priors import SB3Prior, TorchPrior
from residual_mppi_gym.rewards.pendulum import pendulum_reward, torque_penalty
from residual_mppi_gym.utils.integrity import seal_json

CFG = MPPIConfig(horizon=5, samples=64, noise_std=0.5, temperature=1.0, prior_weight=0.5, seed=3)
SPACE = gym.make("Pendulum-v1").observation_space


class StillPendulum:
    """A parameter-free model outside the package: saved by import path, loaded only when trusted."""

    def __call__(self, obs, action):
        return obs


def observations(count=6, seed=0):
    env = gym.make("Pendulum-v1")
    return np.stack([env.reset(seed=seed + i)[0] for i in range(count)])


def same_plans(a, b, obs, calls=3):
    """Both policies, reseeded alike, return bit-identical actions on ``calls`` predicts in a row."""
    a.reset(0)
    b.reset(0)
    return all(np.array_equal(a.predict(obs)[0], b.predict(obs)[0]) for _ in range(calls))


def mlp_model():
    torch.manual_seed(0)
    return MLPDynamics(SPACE, gym.spaces.Box(-2.0, 2.0, (1,)), hidden=(16, 16))


@pytest.fixture
def saved(pendulum_sac, tmp_path):
    """A Pendulum policy with the exact model, saved."""
    policy = ResidualMPPIPolicy(pendulum_sac, torque_penalty(2.0), PendulumDynamics(), config=CFG)
    return policy, policy.save(tmp_path / "policy")


def rewrite(path, change):
    """Rewrite the zip at ``path`` with ``change(members)`` applied to its ``{name: bytes}``."""
    with zipfile.ZipFile(path) as archive:
        members = {name: archive.read(name) for name in archive.namelist()}
    change(members)
    path.unlink()
    with zipfile.ZipFile(path, "w") as archive:
        for name, blob in members.items():
            archive.writestr(name, blob)


def rehash(members, name):
    """Record ``members[name]``'s SHA-256 in the manifest, as a forger (or a careless edit) would."""
    manifest = json.loads(members["manifest.json"])
    manifest["files"][name]["sha256"] = hashlib.sha256(members[name]).hexdigest()
    manifest.pop("sha256", None)  # and reseals the manifest: a checksum catches damage, not an edit
    members["manifest.json"] = json.dumps(seal_json(manifest)).encode()


# -- round trips -----------------------------------------------------------------------------------
@pytest.mark.parametrize("model", ["analytic", "mlp"])
def test_a_saved_then_loaded_policy_plans_bit_identically(pendulum_sac, tmp_path, model):
    dynamics = PendulumDynamics() if model == "analytic" else mlp_model()
    policy = ResidualMPPIPolicy(pendulum_sac, torque_penalty(2.0), dynamics, config=CFG)
    path = policy.save(tmp_path / "policy")
    assert path == tmp_path / "policy.zip"  # SB3's convention: .zip appended
    loaded = ResidualMPPIPolicy.load(tmp_path / "policy", torque_penalty(2.0), env=gym.make("Pendulum-v1"))
    assert loaded.planner.config == CFG
    assert type(loaded.dynamics) is type(dynamics)
    assert loaded.action_space == policy.action_space and loaded.observation_space == policy.observation_space
    assert same_plans(policy, loaded, observations())
    again = ResidualMPPIPolicy.load(loaded.save(tmp_path / "again"), torque_penalty(2.0))  # a loaded policy saves too
    assert same_plans(policy, again, observations(), calls=1)
    # a control: another seed plans otherwise, so the equality above is not vacuous
    loaded.reset(1)
    policy.reset(0)
    obs = observations()
    assert not np.array_equal(policy.predict(obs)[0], loaded.predict(obs)[0])
    # and SB3's evaluate_policy, on identically seeded envs, sees the same episodes
    results = []
    for agent in (policy, loaded):
        agent.reset(0)
        venv = DummyVecEnv([lambda: Monitor(gym.make("Pendulum-v1", max_episode_steps=15))])
        venv.seed(0)
        results.append(evaluate_policy(agent, venv, n_eval_episodes=1, return_episode_rewards=True))
    assert results[0] == results[1]


def test_normalized_prior_and_safe_action_round_trip_with_nothing_unpickled(pendulum_sac, tmp_path, monkeypatch):
    vec = VecNormalize(DummyVecEnv([lambda: gym.make("Pendulum-v1")]), norm_reward=False)
    vec.obs_rms.mean, vec.obs_rms.var = np.array([0.2, -0.1, 0.5]), np.array([0.5, 0.8, 4.0])
    vec.training = False
    prior = SB3Prior(pendulum_sac, vec_normalize=vec, boundary_eps=2e-3)
    policy = ResidualMPPIPolicy(prior, torque_penalty(2.0), mlp_model(), config=CFG, safe_action=np.array([0.5]))
    path = policy.save(tmp_path / "normalized.zip")

    def forbidden(*args, **kwargs):
        raise AssertionError("a pickle was loaded")

    real_torch_load = torch.load

    def weights_only(*args, **kwargs):
        assert kwargs.get("weights_only") is True, "torch.load without weights_only=True"
        return real_torch_load(*args, **kwargs)

    for module, name in ((pickle, "load"), (pickle, "loads"), (cloudpickle, "load"), (cloudpickle, "loads")):
        monkeypatch.setattr(module, name, forbidden)
    monkeypatch.setattr(torch, "load", weights_only)
    loaded = ResidualMPPIPolicy.load(path, torque_penalty(2.0))
    monkeypatch.undo()
    stats = loaded.planner.prior._vec_normalize
    assert np.array_equal(stats.obs_rms.mean, vec.obs_rms.mean) and np.array_equal(stats.obs_rms.var, vec.obs_rms.var)
    assert loaded.planner.prior.boundary_eps == 2e-3
    assert np.array_equal(loaded.safe_action, np.array([0.5], np.float32))
    assert same_plans(policy, loaded, observations())


def test_a_dict_observation_policy_round_trips(tmp_path):
    from residual_mppi_gym.assets import load_dynamics, load_prior

    def goal_reward(obs, action, next_obs):
        return -(next_obs["achieved_goal"] - next_obs["desired_goal"]).norm(dim=-1)

    config = MPPIConfig(horizon=3, samples=32, noise_std=0.3)
    policy = ResidualMPPIPolicy(load_prior("pointmaze_sac"), goal_reward, load_dynamics("pointmaze_mlp"), config=config)
    loaded = ResidualMPPIPolicy.load(policy.save(tmp_path / "maze"), goal_reward)
    space = policy.observation_codec.space
    assert loaded.observation_codec.space == space
    space.seed(0)
    rows = [space.sample() for _ in range(3)]
    obs = {key: np.stack([row[key] for row in rows]) for key in space.spaces}
    assert same_plans(policy, loaded, obs, calls=2)


def test_a_policy_without_a_prior_round_trips(tmp_path):
    full = MPPIConfig(horizon=3, samples=16, noise_std=0.5, objective="full")
    space = gym.spaces.Box(-2.0, 2.0, (1,), np.float32)
    policy = ResidualMPPIPolicy(
        None, torque_penalty(), PendulumDynamics(), action_space=space, config=full, basic_reward=pendulum_reward,
        observation_space=SPACE,
    )  # fmt: skip
    loaded = ResidualMPPIPolicy.load(policy.save(tmp_path / "full"), torque_penalty(), basic_reward=pendulum_reward)
    assert loaded.planner.prior is None and loaded.planner.config == full
    assert same_plans(policy, loaded, observations(3), calls=2)


# -- refusals on load --------------------------------------------------------------------------------
def test_a_missing_reward_is_a_clear_error(saved, pendulum_sac, tmp_path):
    _, path = saved
    with pytest.raises(MissingComponentError, match=r"addon_reward=.*TorquePenalty\(weight=2.0\)"):
        ResidualMPPIPolicy.load(path)
    guided = MPPIConfig(horizon=3, samples=16, objective="guided")
    policy = ResidualMPPIPolicy(pendulum_sac, torque_penalty(), PendulumDynamics(), config=guided, basic_reward=pendulum_reward)
    path = policy.save(tmp_path / "guided")
    with pytest.raises(MissingComponentError, match=r"basic_reward=.*pendulum_reward"):
        ResidualMPPIPolicy.load(path, torque_penalty())
    assert ResidualMPPIPolicy.load(path, torque_penalty(), basic_reward=pendulum_reward).planner.config == guided


@pytest.mark.parametrize(
    ("env_id", "words"), [("MountainCarContinuous-v0", "observations of shape"), ("Pendulum-bounds", "actions with other bounds")]
)
def test_an_env_of_other_spaces_is_refused(saved, env_id, words):
    _, path = saved
    env = gym.make("MountainCarContinuous-v0") if env_id != "Pendulum-bounds" else gym.make("Pendulum-v1")
    if env_id == "Pendulum-bounds":
        env.action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
    with pytest.raises(SpaceMismatchError, match=words) as caught:
        ResidualMPPIPolicy.load(path, torque_penalty(2.0), env=env)
    assert str(path) in str(caught.value)


@pytest.mark.parametrize("member", ["config.json", "policy.json", "prior/model.zip", "manifest-hash"])
def test_an_edited_member_is_refused_naming_the_file_and_member(saved, member):
    _, path = saved

    def edit(members):
        if member == "config.json":
            members[member] = members[member].replace(b'"samples": 64', b'"samples": 65')
        elif member == "policy.json":
            members[member] = members[member].replace(b"TorquePenalty", b"TorquePenaltx")
        elif member == "prior/model.zip":
            members[member] = members[member][:-10] + b"0123456789"
        else:
            manifest = json.loads(members["manifest.json"])
            manifest["files"]["config.json"]["sha256"] = "0" * 64
            members["manifest.json"] = json.dumps(manifest).encode()

    rewrite(path, edit)
    name = "config.json" if member == "manifest-hash" else member
    with pytest.raises(CorruptFileError, match=rf"{re.escape(str(path))}.*{re.escape(name)}.*altered or damaged"):
        ResidualMPPIPolicy.load(path, torque_penalty(2.0))


@pytest.mark.parametrize("damage", ["truncated", "not a zip", "no manifest", "other format", "member missing"])
def test_a_damaged_or_foreign_file_is_refused(saved, damage):
    _, path = saved
    if damage == "truncated":
        path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    elif damage == "not a zip":
        path.write_text("hello")
    elif damage == "no manifest":
        rewrite(path, lambda m: m.pop("manifest.json"))
    elif damage == "other format":
        rewrite(path, lambda m: m.update({"manifest.json": json.dumps({"format": "something/1"}).encode()}))
    else:
        rewrite(path, lambda m: m.pop("config.json"))
    with pytest.raises(CorruptFileError, match=re.escape(str(path))):
        ResidualMPPIPolicy.load(path, torque_penalty(2.0))


def test_no_flipped_byte_loads_another_policy(saved):
    policy, path = saved
    blob = path.read_bytes()
    rng = np.random.default_rng(0)
    obs = observations(3)
    outcomes = {"refused": 0, "identical": 0}
    # the small members (manifest, config, policy) lie at the start, the central directory at the end
    head, tail = min(len(blob), 4000), max(0, len(blob) - 1000)
    positions = [*rng.integers(0, head, 25), *rng.integers(tail, len(blob), 15), *rng.integers(0, len(blob), 10)]
    for position in positions:
        damaged = bytearray(blob)
        damaged[position] ^= 1 << int(rng.integers(8))
        path.write_bytes(bytes(damaged))
        try:
            loaded = ResidualMPPIPolicy.load(path, torque_penalty(2.0))
        except CorruptFileError:
            outcomes["refused"] += 1
            continue
        assert loaded.planner.config == policy.planner.config and same_plans(policy, loaded, obs, calls=1), position
        outcomes["identical"] += 1
    print(outcomes)
    assert outcomes["refused"] >= 40, outcomes


def test_nothing_is_unpickled_or_imported_from_a_file_unless_trusted(saved, tmp_path):
    policy, path = saved
    marker = tmp_path / "ran"

    class Payload:
        def __reduce__(self):
            return (pathlib.Path.touch, (pathlib.Path(marker),))

    def poison(members):  # a pickled policy_class that would touch the marker, hashes updated to match
        with zipfile.ZipFile(io.BytesIO(members["prior/model.zip"])) as inner:
            entries = {name: inner.read(name) for name in inner.namelist()}
        data = json.loads(entries["data"])
        data["policy_class"][":serialized:"] = base64.b64encode(pickle.dumps(Payload(), protocol=4)).decode()
        entries["data"] = json.dumps(data).encode()
        buffer = io.BytesIO()
        with zipfile.ZipFile(buffer, "w") as inner:
            for name, entry in entries.items():
                inner.writestr(name, entry)
        members["prior/model.zip"] = buffer.getvalue()
        rehash(members, "prior/model.zip")

    rewrite(path, poison)
    loaded = ResidualMPPIPolicy.load(path, torque_penalty(2.0))  # every pickled entry is rebuilt from plain data
    assert not marker.exists() and same_plans(policy, loaded, observations(2), calls=1)

    def needs_pickle(members):
        entries = json.loads(members["policy.json"])
        entries["prior"]["sb3"], entries["prior"]["needs_trust"] = None, "a custom policy class"
        members["policy.json"] = json.dumps(entries).encode()
        rehash(members, "policy.json")

    rewrite(path, needs_pickle)
    with pytest.raises(UntrustedFileError, match="trusted=True"):
        ResidualMPPIPolicy.load(path, torque_penalty(2.0))
    assert not marker.exists()

    outside = ResidualMPPIPolicy(policy.planner.prior, torque_penalty(2.0), StillPendulum(), config=CFG)
    path = outside.save(tmp_path / "outside")
    with pytest.raises(UntrustedFileError, match=r"StillPendulum.*trusted=True"):
        ResidualMPPIPolicy.load(path, torque_penalty(2.0))
    assert isinstance(ResidualMPPIPolicy.load(path, torque_penalty(2.0), trusted=True).dynamics, StillPendulum)


# -- refusals on save --------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("what", "words"),
    [
        ("torch prior", "stores SB3 priors.*TorchPrior"),
        ("model function", "cannot be imported again by name"),
        ("model with parameters", r"differ from PendulumDynamics\(\)"),
    ],
)
def test_what_is_code_is_refused_on_save_and_nothing_is_written(pendulum_sac, tmp_path, what, words):
    space = gym.spaces.Box(-2.0, 2.0, (1,), np.float32)
    prior = pendulum_sac
    dynamics = PendulumDynamics()
    if what == "torch prior":
        prior = TorchPrior(lambda x: torch.distributions.Normal(torch.zeros(len(x), 1), 0.3), action_space=space)
    elif what == "model function":
        dynamics = lambda x, u: x  # noqa: E731
    else:
        dynamics = PendulumDynamics(g=9.81)
    policy = ResidualMPPIPolicy(prior, torque_penalty(), dynamics, action_space=space, config=CFG, observation_space=SPACE)
    with pytest.raises(TypeError, match=words):
        policy.save(tmp_path / "refused")
    assert list(tmp_path.iterdir()) == []
