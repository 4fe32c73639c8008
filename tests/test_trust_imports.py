"""No code runs from a file without trust: import paths by registry, env ids checked (issue 37).

Every gadget below is what an attacker can write into a bundle's ``bundle.json`` or a policy file's
``policy.json`` and then rewrite the manifest beside it (a checksum catches damage, not an edit).
Each must be refused with ``UntrustedFileError`` before anything runs: no marker file written, no
marker module imported.
"""

from __future__ import annotations

import json
import sys
import uuid
import zipfile
from pathlib import Path

import pytest

from residual_mppi_gym import MPPIConfig, ResidualMPPIPolicy
from residual_mppi_gym import trust as imports
from residual_mppi_gym.bundle import CodeRef, CustomizationBundle
from residual_mppi_gym.cli import main as cli_main
from residual_mppi_gym.dynamics import PendulumDynamics
from residual_mppi_gym.errors import CorruptFileError, UntrustedFileError
from residual_mppi_gym.rewards.pendulum import torque_penalty
from residual_mppi_gym.trust import DYNAMICS_CLASS, REWARD, check_env_id, import_object
from residual_mppi_gym.utils.integrity import seal_json
from residual_mppi_gym.utils.pipeline import write_manifest
from residual_mppi_gym.utils.registry import registered

CONFIG = MPPIConfig(horizon=2, samples=8, noise_std=0.5, temperature=1.0, prior_weight=0.5, seed=0)


@pytest.fixture
def marker(tmp_path, monkeypatch):
    """A marker file path and an importable module whose import writes it."""
    path = tmp_path / "MARKER"
    name = f"evil_{uuid.uuid4().hex[:8]}"
    (tmp_path / f"{name}.py").write_text(
        f"open({str(path)!r}, 'w').write('imported')\nclass Gadget:\n    pass\ndef gadget(*a, **k):\n    return 0\n"
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    yield path, name
    assert not path.exists(), "a gadget ran: the marker file was written"
    assert name not in sys.modules, "a gadget ran: the marker module was imported"


def reward_gadgets(marker_path: Path, module: str) -> list[tuple[str, dict | None]]:
    """``(target, kwargs)`` an edited bundle.json may name as its add-on reward."""
    touch = f"touch {marker_path}"
    return [
        ("residual_mppi_gym.bundle:os.system", {"command": touch}),  # a package module's os
        ("residual_mppi_gym.utils.io:os.system", {"command": touch}),
        ("residual_mppi_gym.eval.harness:subprocess.run", {"args": ["touch", str(marker_path)]}),
        ("residual_mppi_gym.trust:importlib.import_module", {"name": module}),  # imports outside code
        ("residual_mppi_gym.rewards.pendulum:torch.hub.load", {"repo_or_dir": str(marker_path.parent), "model": "x"}),
        ("residual_mppi_gym.bundle:gym.make", {"id": f"{module}:Pendulum-v1"}),
        ("residual_mppi_gym.bundle:json.__builtins__", None),
        ("residual_mppi_gym.rewards.mujoco:__builtins__", None),
        ("builtins:exec", {"source": f"open({str(marker_path)!r}, 'w')"}),
        ("builtins:eval", {"source": "1"}),
        ("os:system", {"command": touch}),
        ("subprocess:call", {"args": ["touch", str(marker_path)]}),
        (f"{module}:gadget", None),  # outside the package: importing it runs it
        (f"{module}:Gadget", {}),
        # defined in the package, but not rewards: writing files with arguments the file chose
        ("residual_mppi_gym.utils.io:atomic_write_bytes", {"path": str(marker_path), "data": ""}),
        ("residual_mppi_gym.utils.pipeline:write_manifest", {"folder": str(marker_path.parent), "manifest": {}}),
        ("residual_mppi_gym.cli:main", {"argv": ["demo", "--task", "pendulum"]}),
        ("residual_mppi_gym.rewards.pendulum:TorquePenalty.__init__.__globals__", None),  # a walk through a class
        ("residual_mppi_gym.rewards.pendulum:torque_penalty.__globals__", None),
        ("residual_mppi_gym.rewards.pendulum:math.__loader__", None),
        ("residual_mppi_gym.rewards:pendulum.TorquePenalty", {"weight": 1.0}),  # a walk through a module object
        ("residual_mppi_gym:trust.importlib.import_module", {"name": module}),
    ]


def test_import_object_refuses_every_walk_and_every_unregistered_name(marker):
    path, module = marker
    for target, _ in reward_gadgets(path, module):
        with pytest.raises(UntrustedFileError, match="refusing to import"):
            import_object(target, trusted=False, purpose=REWARD, source="test")
        with pytest.raises(UntrustedFileError, match="refusing to import"):
            import_object(target, trusted=False, purpose=DYNAMICS_CLASS, source="test")
    for bad in ("", ":", "no_colon", "residual_mppi_gym.rewards.pendulum:", ":TorquePenalty"):
        with pytest.raises(UntrustedFileError):
            import_object(bad, trusted=False, purpose=REWARD, source="test")
    with pytest.raises(CorruptFileError, match="expected an import path"):
        import_object(["residual_mppi_gym.rewards.pendulum:TorquePenalty"], trusted=False, purpose=REWARD, source="t")
    # a name registered for one purpose does not load for another
    with pytest.raises(UntrustedFileError):
        import_object("residual_mppi_gym.dynamics.analytic:PendulumDynamics", trusted=False, purpose=REWARD, source="t")
    with pytest.raises(UntrustedFileError):
        import_object("residual_mppi_gym.rewards.pendulum:TorquePenalty", trusted=False, purpose=DYNAMICS_CLASS, source="t")


def test_trusted_import_walks_and_registered_names_load_untrusted(marker, tmp_path):
    path, module = marker
    for purpose in (REWARD, DYNAMICS_CLASS):
        names = imports.registered_names(purpose)
        assert names, purpose
        for name in names:
            obj = import_object(name, trusted=False, purpose=purpose, source="t")
            assert f"{obj.__module__}:{obj.__qualname__}" == name
    gadget = import_object(f"{module}:gadget", trusted=True, purpose=REWARD, source="t")  # trust opens the walk
    assert gadget() == 0 and path.exists()
    path.unlink()
    sys.modules.pop(module)


def test_registration_is_only_for_listed_modules_functions_and_classes():
    with pytest.raises(ValueError, match="PROVIDERS"):
        registered(REWARD)(lambda_free_function)  # a module PROVIDERS does not list may not register
    with pytest.raises(TypeError, match="functions and classes"):
        registered(REWARD)(torque_penalty(1.0))
    with pytest.raises(ValueError, match="purpose must be one of"):
        registered("anything")


def lambda_free_function(obs, action, next_obs):  # defined in a test module, which PROVIDERS does not list
    return action


def test_every_task_presets_reward_that_can_be_named_loads_without_trust():
    from residual_mppi_gym.tasks import TASKS

    named = 0
    for name, task in TASKS.items():
        for reward in (task.addon_reward, task.basic_reward):
            try:
                ref = CodeRef.of(reward)
            except TypeError:  # attributes that do not rebuild it (e.g. Hopper's ranges): not bundled by name today
                continue
            assert imports.is_registered(ref.target, REWARD), (name, ref.target)
            rebuilt = ref.resolve(trusted=False)
            assert rebuilt is reward or (type(rebuilt) is type(reward) and vars(rebuilt) == vars(reward)), name
            named += 1
    assert named >= 12


@pytest.fixture
def saved_bundle(pendulum_sac, tmp_path):
    policy = ResidualMPPIPolicy(pendulum_sac, torque_penalty(2.0), PendulumDynamics(), config=CONFIG)
    bundle = CustomizationBundle(policy, "Pendulum-v1", torque_penalty(2.0), env_kwargs={"max_episode_steps": 4})
    return bundle.save(tmp_path / "bundle")


def forge_bundle(folder: Path, **changes) -> None:
    """Edit bundle.json and rewrite the manifest beside it, as whoever edits a bundle can."""
    description = json.loads((folder / "bundle.json").read_text())
    description.update(changes)
    (folder / "bundle.json").write_text(json.dumps(description))
    fmt = json.loads((folder / "manifest.json").read_text())["format"]
    write_manifest(folder, {"format": fmt}, files=["policy.zip", "bundle.json"])


def test_an_edited_bundle_runs_no_gadget_in_load_or_cli_run(saved_bundle, marker, capsys):
    path, module = marker
    assert CustomizationBundle.load(saved_bundle).env_id == "Pendulum-v1"  # the forger's starting point loads
    for target, kwargs in reward_gadgets(path, module):
        for field in ("addon_reward", "basic_reward"):
            forge_bundle(saved_bundle, **{field: {"target": target, "kwargs": kwargs}})
            with pytest.raises(UntrustedFileError):
                CustomizationBundle.load(saved_bundle)
    system = {"target": "residual_mppi_gym.bundle:os.system", "kwargs": {"command": f"touch {path}"}}
    forge_bundle(saved_bundle, basic_reward=None, addon_reward=system)
    assert cli_main(["run", str(saved_bundle), "--episodes", "1"]) == 2
    assert "refusing to import" in capsys.readouterr().err


def test_an_edited_bundles_env_id_imports_nothing(saved_bundle, marker):
    _, module = marker
    for env_id in (f"{module}:Pendulum-v1", "residual_mppi_gym.bundle:Pendulum-v1", "os:Pendulum-v1", f"{module}.sub:X-v0"):
        forge_bundle(saved_bundle, env_id=env_id)
        with pytest.raises(UntrustedFileError, match="refusing the env id"):
            CustomizationBundle.load(saved_bundle)
    for env_id in ("NoSuchEnv-v0", 7, ""):
        forge_bundle(saved_bundle, env_id=env_id)
        with pytest.raises(CorruptFileError):
            CustomizationBundle.load(saved_bundle)
    forge_bundle(saved_bundle, env_id="Pendulum-v1", env_kwargs={"nosuch": 1})
    with pytest.raises(CorruptFileError, match=r"gym\.make"):
        CustomizationBundle.load(saved_bundle)


def test_env_ids_the_package_uses_pass_and_a_module_part_needs_trust(marker):
    _, module = marker
    for env_id in ("Pendulum-v1", "residual_mppi_gym.envs:Racetrack-v0", "gymnasium_robotics:PointMaze_Open-v3"):
        assert check_env_id(env_id, trusted=False, source="t") == env_id
    with pytest.raises(UntrustedFileError):
        check_env_id(f"{module}:Pendulum-v1", trusted=False, source="t")
    assert check_env_id(f"{module}:Pendulum-v1", trusted=True, source="t")  # trust: gym.make may import it later


def test_a_non_callable_or_unbuildable_reward_is_a_corrupt_file(saved_bundle):
    forge_bundle(saved_bundle, addon_reward={"target": "residual_mppi_gym.rewards.pendulum:TorquePenalty", "kwargs": None})
    with pytest.raises(CorruptFileError, match="not a reward"):
        CustomizationBundle.load(saved_bundle)
    torque = "residual_mppi_gym.rewards.pendulum:TorquePenalty"
    forge_bundle(saved_bundle, addon_reward={"target": torque, "kwargs": {"nosuch": 1}})
    with pytest.raises(CorruptFileError, match="cannot be built"):
        CustomizationBundle.load(saved_bundle)


def test_a_bundle_manifest_entry_without_a_checksum_is_a_corrupt_file(saved_bundle):
    manifest = json.loads((saved_bundle / "manifest.json").read_text())
    del manifest["files"]["bundle.json"]["sha256"]
    (saved_bundle / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(CorruptFileError, match="does not match its SHA-256"):
        CustomizationBundle.load(saved_bundle)  # the manifest is sealed too
    (saved_bundle / "manifest.json").write_text(json.dumps(seal_json({k: v for k, v in manifest.items() if k != "sha256"})))
    with pytest.raises(CorruptFileError, match="records no SHA-256"):
        CustomizationBundle.load(saved_bundle)


def forge_policy(zip_path: Path, dynamics_import: str) -> None:
    """Rewrite a policy file's policy.json (its dynamics entry) and the manifest inside the zip."""
    import hashlib

    with zipfile.ZipFile(zip_path) as archive:
        members = {name: archive.read(name) for name in archive.namelist()}
    policy = json.loads(members["policy.json"])
    policy["dynamics"] = {"import": dynamics_import}
    members["policy.json"] = json.dumps(policy).encode()
    manifest = json.loads(members["manifest.json"])
    manifest["files"]["policy.json"]["sha256"] = hashlib.sha256(members["policy.json"]).hexdigest()
    members["manifest.json"] = json.dumps(seal_json({k: v for k, v in manifest.items() if k != "sha256"})).encode()
    with zipfile.ZipFile(zip_path, "w") as archive:
        for name, blob in members.items():
            archive.writestr(name, blob)


def test_an_edited_policy_files_model_class_runs_no_gadget(pendulum_sac, tmp_path, marker):
    path, module = marker
    policy = ResidualMPPIPolicy(pendulum_sac, torque_penalty(2.0), PendulumDynamics(), config=CONFIG)
    zip_path = policy.save(tmp_path / "policy")
    assert isinstance(ResidualMPPIPolicy.load(zip_path, torque_penalty(2.0)).dynamics, PendulumDynamics)
    gadgets = [target for target, _ in reward_gadgets(path, module)] + [
        "residual_mppi_gym.policy_files:tempfile.TemporaryDirectory",
        "residual_mppi_gym.bundle:CustomizationBundle",
        "residual_mppi_gym.dynamics.mlp:MLPDynamics",  # a package model class, but not a parameter-free one
        "residual_mppi_gym.rewards.pendulum:TorquePenalty",  # registered, for another purpose
    ]
    for target in gadgets:
        forge_policy(zip_path, target)
        with pytest.raises(UntrustedFileError, match="refusing to import"):
            ResidualMPPIPolicy.load(zip_path, torque_penalty(2.0))
