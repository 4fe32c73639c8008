"""CustomizationBundle: a folder that reproduces a customization; rewards by import path; refusals."""

import json

import gymnasium as gym
import numpy as np
import pytest

from residual_mppi_gym import MPPIConfig, ResidualMPPIPolicy
from residual_mppi_gym.bundle import CodeRef, CustomizationBundle
from residual_mppi_gym.cli import main as cli_main
from residual_mppi_gym.dynamics import PendulumDynamics
from residual_mppi_gym.errors import ComponentError, CorruptFileError, UntrustedFileError
from residual_mppi_gym.rewards.pendulum import torque_penalty

CONFIG = MPPIConfig(horizon=4, samples=32, noise_std=0.5, temperature=1.0, prior_weight=0.5, seed=3)


@pytest.fixture
def bundle(pendulum_sac):
    policy = ResidualMPPIPolicy(pendulum_sac, torque_penalty(2.0), PendulumDynamics(), config=CONFIG)
    return CustomizationBundle(policy, "Pendulum-v1", torque_penalty(2.0), env_kwargs={"max_episode_steps": 8})


def actions(env, steps=8):
    env.reset(seed=0)
    out = []
    for _ in range(steps):
        *_, info = env.step(None)
        out.append(info["executed_action"])
    env.close()
    return np.array(out)


def test_saved_bundle_replays_the_same_customization(bundle, tmp_path):
    folder = bundle.save(tmp_path / "pendulum_bundle")
    assert sorted(p.name for p in folder.iterdir()) == ["bundle.json", "manifest.json", "policy.zip"]
    stored = json.loads((folder / "bundle.json").read_text())
    assert stored["addon_reward"] == {"target": "residual_mppi_gym.rewards.pendulum:TorquePenalty", "kwargs": {"weight": 2.0}}
    again = CustomizationBundle.load(folder)
    assert again.env_id == "Pendulum-v1" and again.env_kwargs == {"max_episode_steps": 8}
    assert again.policy.planner.config == bundle.policy.planner.config
    np.testing.assert_array_equal(actions(again.make_customized_env()), actions(bundle.make_customized_env()))
    bundle.save(folder)  # replaced whole: no temporaries left beside it
    assert sorted(p.name for p in tmp_path.iterdir()) == ["pendulum_bundle"]


def test_cli_run_replays_a_bundle(bundle, tmp_path, capsys):
    folder = bundle.save(tmp_path / "b")
    assert cli_main(["run", str(folder), "--episodes", "2"]) == 0
    out = capsys.readouterr().out
    assert "Pendulum-v1" in out and "2 episodes" in out and "add-on" in out


def test_refusals(bundle, tmp_path):
    folder = bundle.save(tmp_path / "b")
    (folder / "bundle.json").write_text((folder / "bundle.json").read_text().replace("2.0", "3.0"))
    with pytest.raises(CorruptFileError, match=r"bundle\.json"):
        CustomizationBundle.load(folder)
    other = tmp_path / "c"
    bundle.addon = CodeRef("json:loads")  # a callable outside the package: its import runs code
    bundle.save(other)
    with pytest.raises(UntrustedFileError, match="refusing to import 'json:loads'"):
        CustomizationBundle.load(other)
    # trusted, it is imported, and then refused as the policy refuses any add-on that is not a reward
    with pytest.raises(ComponentError, match=r"addon_reward= failed when called .*loads\(\) takes 1 positional argument"):
        CustomizationBundle.load(other, trusted=True)
    with pytest.raises(FileNotFoundError, match="not a bundle"):
        CustomizationBundle.load(tmp_path)
    with pytest.raises(TypeError, match="cannot be imported by name"):
        CustomizationBundle(bundle.policy, "Pendulum-v1", lambda o, a, n: -(a**2).sum(-1))
    with pytest.raises(ValueError, match="module:qualname"):
        CodeRef("no_colon")


def test_code_ref_names_functions_and_reward_objects():
    from residual_mppi_gym.rewards.mujoco import JointAnglePenalty

    assert CodeRef.of(gym.make).target == "gymnasium.envs.registration:make"
    ref = CodeRef.of(JointAnglePenalty(2, 10.0))
    rebuilt = ref.resolve()
    assert isinstance(rebuilt, JointAnglePenalty) and vars(rebuilt) == vars(JointAnglePenalty(2, 10.0))
    assert CodeRef.from_json(ref.to_json(), "test") == ref
