"""Integrity of the files the package writes: checksums, kills mid-save, missing entries, run identity.

Each bit-flip test flips one random bit of a saved file at a time (seeded) and loads it: every
load must either raise ``CorruptFileError`` or give back exactly what was saved. The kill tests
SIGKILL a process that saves in a loop at random moments: the target always loads intact (an
old or a new version) and the next save removes the temporary file the killed writer left.
"""

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch

from residual_mppi_gym.cli import main as cli_main
from residual_mppi_gym.dynamics.dataset import TransitionDataset
from residual_mppi_gym.dynamics.mlp import MLPDynamics
from residual_mppi_gym.errors import CorruptFileError
from residual_mppi_gym.eval.harness import (
    EvalConfig,
    RunDirMismatchError,
    episode_path,
    evaluate,
    merge_identity,
    read_episode,
)
from residual_mppi_gym.eval.jobs import EvalSpec
from residual_mppi_gym.utils.integrity import CHECKSUM_KEY, allow_unverified, read_sealed_json, seal, seal_json
from residual_mppi_gym.utils.io import (
    NAME_MAX,
    STALE_SECONDS,
    atomic_path,
    atomic_write_bytes,
    orphaned_temporaries,
    temporary_stem,
)
from residual_mppi_gym.utils.torch_files import load_payload

BOX2, BOX1 = gym.spaces.Box(-1.0, 1.0, (2,)), gym.spaces.Box(-1.0, 1.0, (1,))
FLIPS = 1000  # per file: about 1.6 s for the model, 0.7 s for the dataset


def flipped(data: bytes, bit: int) -> bytes:
    out = bytearray(data)
    out[bit // 8] ^= 1 << (bit % 8)
    return bytes(out)


def flip_tally(original: Path, load, same, seed: int) -> dict[str, int]:
    """Load ``FLIPS`` one-bit variants of ``original``: refused, identical, or silently altered."""
    data, target = original.read_bytes(), original.with_name("flipped" + original.suffix)
    rng = np.random.default_rng(seed)
    tally = {"refused": 0, "identical": 0, "altered": 0}
    for bit in rng.integers(0, len(data) * 8, FLIPS):
        target.write_bytes(flipped(data, int(bit)))
        try:
            loaded = load(target)
        except CorruptFileError as exc:
            assert str(target) in str(exc)  # the message names the file
            tally["refused"] += 1
            continue
        tally["identical" if same(loaded) else "altered"] += 1
    return tally


def state_bytes(model: torch.nn.Module) -> dict[str, tuple]:
    return {k: (v.dtype, tuple(v.shape), v.numpy().tobytes()) for k, v in model.state_dict().items()}


def small_dataset(n: int = 40, capacity: int = 64) -> TransitionDataset:
    rng = np.random.default_rng(0)
    data = TransitionDataset(BOX2, BOX1, capacity=capacity)
    for t in range(n):
        data.add(rng.normal(size=2), rng.normal(size=1), rng.normal(size=2), float(t), terminated=t % 13 == 12, truncated=False)
    return data


def array_bytes(data: TransitionDataset) -> dict[str, tuple]:
    return {k: (v.dtype.str, v.shape, v.tobytes()) for k, v in data.arrays().items()}


# -- (a) bit flips --------------------------------------------------------------------------
def test_no_bit_flip_in_a_model_file_loads_other_weights(tmp_path):
    torch.manual_seed(0)
    model = MLPDynamics(BOX2, BOX1, hidden=(16, 16))
    path = tmp_path / "model.pt"
    model.save(path, note="flip test")
    expected = state_bytes(MLPDynamics.load(path))

    def same(loaded):
        return state_bytes(loaded) == expected and loaded.hidden == (16, 16) and loaded.extra == {"note": "flip test"}

    tally = flip_tally(path, MLPDynamics.load, same, seed=0)
    print(f"MLPDynamics file of {path.stat().st_size} bytes, {FLIPS} single-bit flips: {tally}")
    assert tally["altered"] == 0 and tally["refused"] > 0


def test_no_bit_flip_in_a_dataset_file_loads_other_data(tmp_path):
    data = small_dataset()
    path = tmp_path / "data.npz"
    data.save(path)
    expected = array_bytes(data)

    def same(loaded):
        fields = (loaded.capacity, loaded.episode, loaded._step, loaded.observation_space, loaded.action_space)
        return array_bytes(loaded) == expected and fields == (data.capacity, data.episode, data._step, BOX2, BOX1)

    tally = flip_tally(path, TransitionDataset.load, same, seed=1)
    print(f"TransitionDataset file of {path.stat().st_size} bytes, {FLIPS} single-bit flips: {tally}")
    assert tally["altered"] == 0 and tally["refused"] > 0


def test_an_altered_value_with_a_valid_layout_is_refused_and_old_files_load_only_on_opt_in(tmp_path):
    from residual_mppi_gym.eval.upgrade import upgrade_file

    model = MLPDynamics(BOX2, BOX1, hidden=(8,))
    path = tmp_path / "model.pt"
    model.save(path)
    payload = torch.load(path, weights_only=True)
    payload["state_dict"]["net.0.weight"][0, 0] += 1.0  # a well-formed file of other weights, old checksum
    torch.save(payload, tmp_path / "edited.pt")
    with pytest.raises(CorruptFileError, match=r"edited\.pt: its content does not match its SHA-256 checksum"):
        MLPDynamics.load(tmp_path / "edited.pt")
    del payload["sha256"]  # a file of a version before checksums (or whose checksum key was damaged)
    torch.save(payload, tmp_path / "old.pt")
    with pytest.raises(CorruptFileError, match=r"old\.pt: this MLPDynamics file carries no SHA-256 checksum"):
        MLPDynamics.load(tmp_path / "old.pt")
    with allow_unverified():
        assert (
            MLPDynamics.load(tmp_path / "old.pt").state_dict()["net.0.weight"][0, 0]
            == payload["state_dict"]["net.0.weight"][0, 0]
        )
    assert upgrade_file(tmp_path / "old.pt") == "sealed"  # the user vouches for it: rewritten with its checksum
    assert MLPDynamics.load(tmp_path / "old.pt").state_dict()["net.0.weight"][0, 0] == payload["state_dict"]["net.0.weight"][0, 0]
    assert upgrade_file(tmp_path / "old.pt") == "verified"

    data = small_dataset(10)
    data.save(tmp_path / "data.npz")
    with np.load(tmp_path / "data.npz") as f:
        arrays, meta = {k: f[k] for k in f.files if k != "meta"}, json.loads(str(f["meta"]))
    arrays["reward"][3] = 99.0
    np.savez(tmp_path / "edited.npz", meta=np.array(json.dumps(meta)), **arrays)
    with pytest.raises(CorruptFileError, match=r"edited\.npz: its content does not match"):
        TransitionDataset.load(tmp_path / "edited.npz")
    del meta["sha256"]
    np.savez(tmp_path / "old.npz", meta=np.array(json.dumps(meta)), **arrays)
    with pytest.raises(CorruptFileError, match="carries no SHA-256 checksum"):
        TransitionDataset.load(tmp_path / "old.npz")
    with allow_unverified():
        assert TransitionDataset.load(tmp_path / "old.npz").arrays()["reward"][3] == 99.0
    assert upgrade_file(tmp_path / "old.npz") == "sealed"
    assert TransitionDataset.load(tmp_path / "old.npz").arrays()["reward"][3] == 99.0
    with pytest.raises(CorruptFileError, match="does not match"):
        upgrade_file(tmp_path / "edited.npz")  # a file whose checksum does not match is never "repaired"


# -- (b) kills mid-save ---------------------------------------------------------------------
SAVER = r"""
import os, sys
import torch
torch.set_num_threads(1)  # no thread pool in this process: forking it is safe
import gymnasium as gym
import numpy as np
from residual_mppi_gym.dynamics.dataset import TransitionDataset
from residual_mppi_gym.dynamics.mlp import MLPDynamics

box2, box1 = gym.spaces.Box(-1.0, 1.0, (2,)), gym.spaces.Box(-1.0, 1.0, (1,))
model = MLPDynamics(box2, box1, hidden=(256, 256))
data = TransitionDataset(box2, box1, capacity=8000)
for t in range(4000):
    data.add(np.zeros(2), np.zeros(1), np.zeros(2), 0.0, terminated=t % 100 == 99, truncated=False)


def save(kind, target, i):
    if kind == "model":
        with torch.no_grad():
            for p in model.parameters():
                p.fill_(float(i))
        model.save(target, version=i)
    else:
        for key in ("obs", "action", "next_obs", "reward"):  # every transition holds i
            data._data[key][:] = i
        data.save(target)


os.write(1, b"started\n")
for line in sys.stdin:
    kind, target, first = line.split()
    pid = os.fork()
    if pid == 0:
        try:
            i = int(first)
            save(kind, target, i)
            os.write(1, f"ready {os.getpid()}\n".encode())
            while True:
                i += 1
                save(kind, target, i)
        finally:
            os._exit(1)
    os.waitpid(pid, 0)  # reaped: its pid no longer exists
    os.write(1, f"dead {pid}\n".encode())
"""


def expect(process, word):
    line = process.stdout.readline().decode().split()
    assert line and line[0] == word, f"saver process: expected {word!r}, got {line!r}"
    return line[1:]


@pytest.mark.skipif(os.name != "posix", reason="fork and SIGKILL")
def test_a_writer_killed_mid_save_leaves_an_intact_file_and_its_temporary_is_removed_next_time(tmp_path):
    rng = np.random.default_rng(0)
    saver = subprocess.Popen([sys.executable, "-c", SAVER], stdin=subprocess.PIPE, stdout=subprocess.PIPE)
    orphans = {"model": 0, "dataset": 0}
    versions = {"model": [], "dataset": []}
    try:
        expect(saver, "started")
        for trial in range(40):
            kind = ("model", "dataset")[trial % 2]
            target = tmp_path / ("model.pt" if kind == "model" else "data.npz")
            first = 1000 * trial
            saver.stdin.write(f"{kind} {target} {first}\n".encode())
            saver.stdin.flush()
            (pid,) = expect(saver, "ready")
            time.sleep(rng.uniform(0.0, 0.04))
            os.kill(int(pid), signal.SIGKILL)
            assert expect(saver, "dead") == [pid]

            left = [p.name for p in tmp_path.iterdir() if p.name.endswith(".tmp")]
            assert all(f".{pid}." in name for name in left)  # only the killed writer's
            orphans[kind] += len(left)
            if kind == "model":
                loaded = MLPDynamics.load(target)
                version = loaded.extra["version"]
                assert all(torch.all(p == float(version)) for p in loaded.parameters())
                loaded.save(target, version=version)  # the next save ...
            else:
                loaded = TransitionDataset.load(target)
                version = int(loaded.arrays()["reward"][0])
                arrays = loaded.arrays()
                assert len(loaded) == 4000 and all(np.all(arrays[k] == version) for k in ("obs", "action", "next_obs", "reward"))
                loaded.save(target)
            assert version >= first
            versions[kind].append(version - first)
            assert not [p for p in tmp_path.iterdir() if p.name.endswith(".tmp")]  # ... removed the orphan
    finally:
        saver.kill()
        saver.wait()
    print(f"20 kills each: temporary files left by the killed writer {orphans}, saves completed before the kill {versions}")


def test_only_orphaned_temporaries_of_the_same_target_are_removed(tmp_path):
    done = subprocess.Popen([sys.executable, "-c", "pass"])
    done.wait()
    dead, alive = done.pid, os.getppid()
    target = tmp_path / "model.pt"
    names = {
        f".model.pt.{dead}.abcd1234.tmp": "removed",  # its writer is gone
        f".model.pt.{alive}.abcd1234.tmp": "kept",  # another process is writing it now
        f".model.pt.{os.getpid()}.abcd1234.tmp": "kept",  # this process (another thread) is writing it
        ".model.pt.old_1234.tmp": "removed",  # an older version's, untouched for over an hour
        ".model.pt.new_1234.tmp": "kept",  # an older version's, recent: perhaps still being written
        f".model.pt.1.{dead}.abcd1234.tmp": "kept",  # model.pt.1's
        f".model.pt.{dead}.abcd1234.zip.tmp": "kept",  # written with another suffix
    }
    for name in names:
        (tmp_path / name).write_bytes(b"partial")
    old = time.time() - STALE_SECONDS - 60
    os.utime(tmp_path / ".model.pt.old_1234.tmp", (old, old))
    assert sorted(p.name for p in orphaned_temporaries(target)) == sorted(n for n, fate in names.items() if fate == "removed")
    atomic_write_bytes(target, b"new")
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(["model.pt", *(n for n, fate in names.items() if fate == "kept")])
    mask = os.umask(0)
    os.umask(mask)
    assert target.read_bytes() == b"new" and target.stat().st_mode & 0o777 == 0o666 & ~mask


def _name_of(size: int, letter: str) -> str:
    """A ``.pt`` file name of ``size`` bytes, of ``letter`` (padded with ASCII where a multibyte letter does not fit)."""
    body = letter * ((size - 3) // len(letter.encode()))
    return body + "m" * (size - 3 - len(body.encode())) + ".pt"


@pytest.mark.parametrize("letter", ["m", "é"])
def test_names_up_to_the_filename_limit_save_and_their_orphans_are_still_removed(tmp_path, letter):
    done = subprocess.Popen([sys.executable, "-c", "pass"])
    done.wait()
    dead = done.pid
    for size in range(200, NAME_MAX + 1):
        name = _name_of(size, letter)
        assert len(name.encode()) == size
        target = tmp_path / name
        stem = temporary_stem(name)
        orphan = tmp_path / f".{stem}.{dead}.abcd1234.tmp"
        live = tmp_path / f".{stem}.{os.getppid()}.abcd1234.tmp"
        other = tmp_path / f".{temporary_stem(name[:-4] + 'x.pt')}.{dead}.abcd1234.tmp"  # another target's
        for path in (orphan, live, other):
            assert len(path.name.encode()) <= NAME_MAX
            path.write_bytes(b"partial")
        atomic_write_bytes(target, f"{size}".encode())
        assert target.read_bytes() == f"{size}".encode()
        assert not orphan.exists() and live.exists() and other.exists()
        with atomic_path(target, suffix=".zip") as tmp:  # a writer's own suffix fits too
            assert len(tmp.name.encode()) <= NAME_MAX
            tmp.write_bytes(b"zip")
        assert target.read_bytes() == b"zip"
        for path in (live, other):
            path.unlink()
    assert sorted(p.name for p in tmp_path.iterdir() if p.name.endswith(".tmp")) == []


# -- (c) missing entries ---------------------------------------------------------------------
def test_a_model_file_of_the_right_format_lacking_entries_names_them(tmp_path):
    model = MLPDynamics(BOX2, BOX1, hidden=(8,))
    model.save(tmp_path / "model.pt")
    payload = torch.load(tmp_path / "model.pt", weights_only=True)
    for key in ("kwargs", "state_dict"):
        del payload[key]
    torch.save(seal(payload), tmp_path / "sealed.pt")  # written so by a faulty writer
    del payload["sha256"]
    torch.save(payload, tmp_path / "unsealed.pt")  # or by an older version
    with pytest.raises(CorruptFileError, match=r"unsealed\.pt: this MLPDynamics file carries no SHA-256 checksum"):
        MLPDynamics.load(tmp_path / "unsealed.pt")  # refused before anything else is read
    for name in ("sealed.pt", "unsealed.pt"):
        with pytest.raises(CorruptFileError, match=rf"{name}: the MLPDynamics file lacks the entries \['kwargs', 'state_dict'\]"):
            with allow_unverified():
                MLPDynamics.load(tmp_path / name)
    with pytest.raises(CorruptFileError, match=r"lacks the entries \['track_fingerprint'\]"):
        load_payload(tmp_path / "sealed.pt", "SplitStateDynamics", required=["observation_space", "track_fingerprint"])

    codec_payload = torch.load(tmp_path / "model.pt", weights_only=True)
    torch.save(seal({**codec_payload, "format": "residual_mppi_gym.MLPDynamics/2"}), tmp_path / "dict.pt")
    with pytest.raises(CorruptFileError, match=r"lacks the entries \['observation_codec'\]"):
        MLPDynamics.load(tmp_path / "dict.pt")

    small_dataset(5).save(tmp_path / "data.npz")
    with np.load(tmp_path / "data.npz") as f:
        arrays, meta = {k: f[k] for k in f.files if k != "meta"}, json.loads(str(f["meta"]))
    for key in ("sha256", "capacity", "episode"):
        del meta[key]
    np.savez(tmp_path / "lacking.npz", meta=np.array(json.dumps(meta)), **arrays)
    with pytest.raises(CorruptFileError, match=r"lacking\.npz: this TransitionDataset file carries no SHA-256 checksum"):
        TransitionDataset.load(tmp_path / "lacking.npz")
    with pytest.raises(
        CorruptFileError, match=r"lacking\.npz: the TransitionDataset file's meta lacks the entries \['capacity', 'episode'\]"
    ):
        with allow_unverified():
            TransitionDataset.load(tmp_path / "lacking.npz")
    del arrays["step"]
    np.savez(tmp_path / "nostep.npz", meta=np.array(json.dumps(meta)), **arrays)
    with pytest.raises(CorruptFileError, match=r"nostep\.npz is not a readable TransitionDataset file \(KeyError"):
        TransitionDataset.load(tmp_path / "nostep.npz")


# -- (d) run directories ---------------------------------------------------------------------
def test_merge_identity_treats_none_as_a_setting_except_for_entries_a_run_does_not_use():
    stored = {"max_steps": None, "samples": 32, "learned_model": None, "prior": {"sha256": "p"}, "fewshot": None}
    with pytest.raises(RunDirMismatchError, match="max_steps: run dir has None, this run asks for 50"):
        merge_identity(stored, {**stored, "max_steps": 50}, "run")
    with pytest.raises(RunDirMismatchError, match="max_steps: run dir has 50, this run asks for None"):
        merge_identity({**stored, "max_steps": 50}, stored, "run")
    with pytest.raises(RunDirMismatchError, match=r"env_kwargs: run dir has nothing \(no such entry\), this run asks for \{\}"):
        merge_identity(stored, {**stored, "env_kwargs": {}}, "run")  # made by a version that did not record it
    learned = {"class": "MLPDynamics", "sha256": "abc"}
    merged = merge_identity(stored, {**stored, "learned_model": learned}, "run")  # a later run uses the model
    assert merged["learned_model"] == learned
    assert merge_identity(merged, {**merged, "learned_model": None, "prior": None}, "run") == merged  # one that does not
    with pytest.raises(RunDirMismatchError, match=r"learned_model\.sha256: run dir has 'abc', this run asks for 'def'"):
        merge_identity(merged, {**merged, "learned_model": {**learned, "sha256": "def"}}, "run")


def test_merge_identity_takes_trained_baselines_one_by_one():
    """Residual-SAC evaluated into a run one session, Fulltask-SAC the next: each keeps its record."""
    residual = {"folder": "runs/r", "steps": 200000, "sha256": "r1"}
    fulltask = {"folder": "runs/f", "steps": None, "sha256": "f1"}
    stored = {"samples": 32, "rl_baselines": {"residual-sac": residual}}
    merged = merge_identity(stored, {"samples": 32, "rl_baselines": {"fulltask-sac": fulltask}}, "run")
    assert merged["rl_baselines"] == {"residual-sac": residual, "fulltask-sac": fulltask}
    both = {"samples": 32, "rl_baselines": {"residual-sac": residual, "fulltask-sac": fulltask}}
    assert merge_identity(merged, both, "run") == merged
    assert merge_identity(merged, {"samples": 32, "rl_baselines": None}, "run") == merged  # a planner-only run
    other = {"samples": 32, "rl_baselines": {"residual-sac": {**residual, "steps": 100000}}}  # another checkpoint
    want = r"rl_baselines\.residual-sac\.steps: run dir has 200000, this run asks for 100000"
    with pytest.raises(RunDirMismatchError, match=want):
        merge_identity(merged, other, "run")


def test_a_run_dir_of_the_envs_episode_length_refuses_another_and_an_edited_episode_is_reported(tmp_path, capsys):
    config = EvalConfig(EvalSpec("pendulum"), ("prior",), episodes=1)  # max_steps=None: Pendulum's own 200 steps
    evaluate(config, tmp_path, progress=False)
    episode = episode_path(tmp_path, "prior", 0)
    record = json.loads(episode.read_text())
    assert record["result"]["steps"] == 200 and "sha256" in record
    run_json = (tmp_path / "run.json").read_bytes()
    tiny = ["--task", "pendulum", "--methods", "prior", "--episodes", "1", "--no-progress", "--out", str(tmp_path)]
    assert cli_main(["evaluate", *tiny, "--max-steps", "50"]) == 2
    assert "max_steps: run dir has None, this run asks for 50" in capsys.readouterr().err
    assert (tmp_path / "run.json").read_bytes() == run_json  # not rewritten

    record["result"]["total"] += 100.0  # hand-edited, still a valid episode file
    episode.write_text(json.dumps(record, indent=2))
    with pytest.raises(CorruptFileError, match=rf"{episode}: this episode file does not match its SHA-256 checksum"):
        read_episode(episode, "prior", 0)
    assert cli_main(["evaluate", *tiny]) == 2
    assert f"{episode}: this episode file does not match its SHA-256 checksum" in capsys.readouterr().err
    assert cli_main(["report", str(tmp_path), "--no-figures"]) == 2
    assert f"{episode}: this episode file does not match" in capsys.readouterr().err
    episode.unlink()  # deleted: the episode is run again
    assert evaluate(config, tmp_path, progress=False, report=False).ran == [("prior", 0)]

    stored = json.loads((tmp_path / "run.json").read_text())
    stored["identity"]["samples"] = 1  # run.json hand-edited
    (tmp_path / "run.json").write_text(json.dumps(stored))
    with pytest.raises(CorruptFileError, match=r"run\.json: its content does not match its SHA-256 checksum"):
        evaluate(config, tmp_path, progress=False, report=False)


# -- shipped dynamics models ------------------------------------------------------------------
def test_shipped_dynamics_models_carry_checksums_their_manifests_record(tmp_path, monkeypatch):
    import residual_mppi_gym.assets as assets
    from residual_mppi_gym.utils.integrity import sha256_file

    shipped = sorted(p.parent for p in (assets.ASSETS / "dynamics").glob("*/model.pt"))
    assert len(shipped) >= 6
    for folder in shipped:
        manifest = json.loads((folder / "manifest.json").read_text())
        assert manifest["files"]["model.pt"]["sha256"] == sha256_file(folder / "model.pt"), folder.name
        assert "sha256" in torch.load(folder / "model.pt", weights_only=True), folder.name

    copy = tmp_path / "dynamics" / "pointmaze_mlp"
    shutil.copytree(assets.ASSETS / "dynamics" / "pointmaze_mlp", copy)
    monkeypatch.setattr(assets, "ASSETS", tmp_path)
    assert isinstance(assets.load_dynamics("pointmaze_mlp"), MLPDynamics)
    data = (copy / "model.pt").read_bytes()
    (copy / "model.pt").write_bytes(flipped(data, 8 * (len(data) // 2)))
    with pytest.raises(CorruptFileError, match=r"model\.pt: SHA-256 .* does not match the .* its manifest records"):
        assets.load_dynamics("pointmaze_mlp")


def test_a_run_dir_from_before_precision_reads_as_fp32_uncompiled():
    """planner.precision / planner.compile arrived later: a run dir without them planned in fp32, uncompiled."""
    asked = {"task": "x", "planner": {"temperature": 1.0, "precision": "fp32", "compile": False}}
    before = {"task": "x", "planner": {"temperature": 1.0}}
    assert merge_identity(before, asked, "run")["planner"] == asked["planner"]
    bf16 = {**asked, "planner": {**asked["planner"], "precision": "bf16"}}
    with pytest.raises(RunDirMismatchError, match=r"planner\.precision: run dir has 'fp32', this run asks for 'bf16'"):
        merge_identity(before, bf16, "run")


def test_eval_spec_precision_reaches_the_planner_and_the_identity():
    from residual_mppi_gym.eval.harness import EvalConfig
    from residual_mppi_gym.eval.identity import run_identity
    from residual_mppi_gym.eval.jobs import EvalSpec
    from residual_mppi_gym.eval.methods import METHODS, planner_config
    from residual_mppi_gym.tasks import get_task

    task = get_task("pendulum")
    spec = EvalSpec("pendulum", precision="bf16")
    assert planner_config(task, METHODS["residual"], **spec.planner_overrides).precision == "bf16"
    assert planner_config(task, METHODS["residual"], **EvalSpec("pendulum").planner_overrides).precision == "fp32"
    assert run_identity(EvalConfig(spec, "prior,residual", 1, 0), task, None)["planner"]["precision"] == "bf16"
    with pytest.raises(ValueError, match=r"precision must be None \(the task's\) or one of"):
        EvalSpec("pendulum", precision="fp16")


def test_read_sealed_json_checks_the_checksum_names_the_file_and_reads_an_unsealed_one_only_on_opt_in(tmp_path):
    path = tmp_path / "plan.json"
    path.write_text(json.dumps(seal_json({"steps": 10, "shape": (2, 3)})))
    assert read_sealed_json(path, "plan", "delete it") == {"steps": 10, "shape": [2, 3]}  # checksum removed
    sealed = json.loads(path.read_text())
    path.write_text(json.dumps({**sealed, "steps": 11}))
    with pytest.raises(CorruptFileError, match=r"plan\.json: its content does not match its SHA-256 .*; delete it$"):
        read_sealed_json(path, "plan", "delete it")
    with pytest.raises(CorruptFileError, match=r"plan\.json: this plan was edited$"):
        read_sealed_json(path, "plan", "delete it", mismatch="this plan was edited")
    path.write_text(json.dumps({k: v for k, v in sealed.items() if k != CHECKSUM_KEY} | {"steps": 12}))
    with pytest.raises(CorruptFileError, match=r"plan\.json: this plan file carries no SHA-256 checksum"):
        read_sealed_json(path, "plan", "delete it", mismatch="this plan was edited")  # an older version's, or a flip
    with allow_unverified():
        assert read_sealed_json(path, "plan", "delete it")["steps"] == 12
    path.write_text("[1, 2]")
    with pytest.raises(CorruptFileError, match=r"plan\.json: not a plan \(a JSON object\), got list; delete it"):
        read_sealed_json(path, "plan", "delete it")
    path.write_text('{"steps": 1')
    with pytest.raises(CorruptFileError, match=r"plan\.json: not a readable plan \(JSONDecodeError: .*\); delete it"):
        read_sealed_json(path, "plan", "delete it")
    with pytest.raises(FileNotFoundError):
        read_sealed_json(tmp_path / "missing.json", "plan", "delete it")


def test_episode_files_written_before_a_result_field_existed_still_read():
    """A field added to EpisodeResult later (``terminated``) is optional in a file: every committed episode still reads."""
    from pathlib import Path

    from residual_mppi_gym.eval.rundir import OPTIONAL_RESULT_FIELDS, RESULT_FIELDS, read_episode

    assert "terminated" in OPTIONAL_RESULT_FIELDS and "terminated" not in RESULT_FIELDS
    files = sorted(Path(__file__).resolve().parents[1].glob("results/table1/*/episodes/*/*.json"))
    assert len(files) > 100
    old = [f for f in files if "terminated" not in json.loads(f.read_text())["result"]]
    assert old  # the committed files predate the field
    unread = [str(f) for f in files if read_episode(f, f.parent.name, int(f.stem)) is None]
    assert not unread, unread[:3]
