"""One flipped bit never switches verification off (issue 37).

Before, a payload without its ``"sha256"`` key counted as a file of an older version and loaded
unverified, so one flip in the key's *name* (38 of 3,432 single flips of an episode file) turned
the check off, and a second flip in a value then loaded altered content (200 of 200 ``model.pt``
copies). Here every bit of every occurrence of the checksum key and of the format/version field
is flipped, in each format the package writes, alone and together with a flip in a value: every
load either raises ``CorruptFileError`` (or, for an episode file cut off mid-write, reads as
missing) or returns exactly the original content.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch

from residual_mppi_gym.dynamics.dataset import TransitionDataset
from residual_mppi_gym.dynamics.mlp import MLPDynamics
from residual_mppi_gym.errors import CorruptFileError
from residual_mppi_gym.eval.report import read_results, write_report
from residual_mppi_gym.eval.rundir import RESULT_FIELDS, RunDirMismatchError, episode_path, open_run_dir, read_episode, read_run
from residual_mppi_gym.utils.io import atomic_write_json
from residual_mppi_gym.utils.pipeline import read_manifest, write_manifest

BOX2, BOX1 = gym.spaces.Box(-1.0, 1.0, (2,)), gym.spaces.Box(-1.0, 1.0, (1,))


def bit_positions(blob: bytes, needles: list[bytes]) -> list[int]:
    """Every bit of every occurrence of each needle in ``blob``."""
    positions = []
    for needle in needles:
        start = blob.find(needle)
        while start >= 0:
            positions += [8 * (start + i) + b for i in range(len(needle)) for b in range(8)]
            start = blob.find(needle, start + 1)
    return positions


def flipped(blob: bytes, *bits: int) -> bytes:
    out = bytearray(blob)
    for bit in bits:
        out[bit // 8] ^= 1 << (bit % 8)
    return bytes(out)


def same(a: Any, b: Any) -> bool:
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(same(a[k], b[k]) for k in a)
    if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)):
        return len(a) == len(b) and all(same(x, y) for x, y in zip(a, b))
    if isinstance(a, torch.Tensor) or isinstance(b, torch.Tensor):
        return isinstance(a, torch.Tensor) and isinstance(b, torch.Tensor) and torch.equal(a, b)
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return np.array_equal(a, b, equal_nan=True)
    return a == b


def count_altered(path: Path, load: Callable[[Path], Any], needles: list[bytes], value_bits: list[int]) -> tuple[int, int]:
    """``(altered loads, tries)``: each needle bit alone, and with each of ``value_bits`` too."""
    original_blob = path.read_bytes()
    original = load(path)
    positions = bit_positions(original_blob, needles)
    assert positions, f"none of {needles} occurs in {path.name}"
    altered = tries = 0
    for bit in positions:
        for extra in (None, *value_bits):
            path.write_bytes(flipped(original_blob, bit, *(() if extra is None else (extra,))))
            tries += 1
            try:
                loaded = load(path)
            except (CorruptFileError, RunDirMismatchError):
                continue
            if loaded is not None and not same(loaded, original):
                altered += 1
    path.write_bytes(original_blob)
    return altered, tries


def value_bits_of(blob: bytes, needle: bytes) -> list[int]:
    """A bit inside the first occurrence of ``needle`` (a value the second flip alters)."""
    at = blob.find(needle)
    assert at >= 0, needle
    return [8 * (at + len(needle) - 1) + 1]


def model_state(path: Path) -> dict[str, Any]:
    model = MLPDynamics.load(path)
    return {k: v.clone() for k, v in model.state_dict().items()}


def test_flips_in_a_model_files_checksum_key_and_format_never_load_altered_weights(tmp_path):
    model = MLPDynamics(BOX2, BOX1, hidden=(8,))
    path = tmp_path / "model.pt"
    model.save(path)
    blob = path.read_bytes()
    # a value: the float32 bytes of one weight, as torch stores them in the zip
    weight = model.state_dict()["net.0.weight"][0, 0].numpy().tobytes()
    altered, tries = count_altered(
        path, model_state, [b"sha256", b"residual_mppi_gym.MLPDynamics/1"], value_bits_of(blob, weight)
    )
    assert tries > 500 and altered == 0


def test_flips_in_a_datasets_checksum_key_and_format_never_load_altered_data(tmp_path):
    data = TransitionDataset(BOX2, BOX1, capacity=8)
    for t in range(6):
        data.add(np.full(2, 0.1 * t), np.zeros(1), np.full(2, 0.1 * t + 0.05), float(t), terminated=False, truncated=t == 5)
    path = tmp_path / "data.npz"
    data.save(path)
    original = TransitionDataset.load(path).arrays()
    with np.load(path) as f:
        meta_text, arrays = str(f["meta"]), {k: f[k] for k in f.files if k != "meta"}
    # The zip's CRC catches a raw flip in the .npz bytes, so flip inside the decoded meta and rewrite the
    # archive whole (valid CRCs), as a damaged copy re-zipped or an edit would: alone, and with a reward altered.
    blob = meta_text.encode()
    positions = bit_positions(blob, [b'"sha256"', b'"format"', b"residual_mppi_gym.TransitionDataset/1"])
    edited = {**arrays, "reward": arrays["reward"] + np.eye(1, len(arrays["reward"]), 3, dtype=arrays["reward"].dtype)[0]}
    altered = tries = 0
    for bit in positions:
        try:
            text = flipped(blob, bit).decode()
        except UnicodeDecodeError:
            continue
        for content in (arrays, edited):
            np.savez(path, meta=np.array(text), **content)
            tries += 1
            try:
                loaded = TransitionDataset.load(path).arrays()
            except CorruptFileError:
                continue
            altered += not same(loaded, original)
    assert tries > 500 and altered == 0


def make_run_dir(out: Path) -> None:
    open_run_dir(out, {"task": "halfcheetah", "samples": 32, "horizon": 5})
    result = {k: -163.5 if k == "total" else 1.0 for k in RESULT_FIELDS}
    record = {"task": "halfcheetah", "method": "prior", "seed": 0, "result": result}
    atomic_write_json(episode_path(out, "prior", 0), record, sealed=True)


@pytest.mark.parametrize("kind", ["episode", "run.json", "results.json", "manifest"])
def test_flips_in_a_json_files_checksum_key_and_format_never_load_altered_content(tmp_path, kind):
    make_run_dir(tmp_path)
    if kind == "episode":
        path, load, value = episode_path(tmp_path, "prior", 0), read_episode, b"-163.5"
        needles = [b'"sha256"', b'"method"']  # episodes carry no format of their own: the run's is in run.json
    elif kind == "run.json":
        path, load, value = tmp_path / "run.json", read_run, b'"samples": 32'
        needles = [b'"sha256"', b'"format"', json.loads((tmp_path / "run.json").read_text())["format"].encode()]
    elif kind == "results.json":
        write_report(tmp_path, figures=False)
        path, load, value = tmp_path / "results.json", read_results, b'"samples": 32'
        needles = [b'"sha256"', b'"format"']
    else:
        (tmp_path / "model.bin").write_bytes(b"weights")
        write_manifest(tmp_path, {"format": "residual_mppi_gym.demo/1", "train_steps": 4000}, files=["model.bin"])
        path, load, value = tmp_path / "manifest.json", read_manifest, b'"train_steps": 4000'
        needles = [b'"sha256"', b'"format"', b"residual_mppi_gym.demo/1"]
    altered, tries = count_altered(path, load, needles, value_bits_of(path.read_bytes(), value))
    assert tries > 100 and altered == 0


def test_the_upgrade_command_seals_old_files_and_reports_corrupt_ones(tmp_path, capsys):
    from residual_mppi_gym.cli import main as cli_main
    from residual_mppi_gym.utils.integrity import CHECKSUM_KEY

    make_run_dir(tmp_path)
    run_json = tmp_path / "run.json"
    old = {k: v for k, v in json.loads(run_json.read_text()).items() if k != CHECKSUM_KEY}
    run_json.write_text(json.dumps(old))  # as a version before checksums wrote it
    with pytest.raises(CorruptFileError, match="carries no SHA-256 checksum"):
        read_run(run_json)
    assert cli_main(["upgrade", str(tmp_path)]) == 0
    assert "1 sealed, 1 already sealed and verified" in capsys.readouterr().out
    assert read_run(run_json)["identity"]["samples"] == 32
    episode = episode_path(tmp_path, "prior", 0)
    episode.write_text(episode.read_text().replace("-163.5", "-103.5"))  # edited after it was sealed
    assert cli_main(["upgrade", str(tmp_path)]) == 1
    captured = capsys.readouterr()
    assert "0 sealed" in captured.out and "1 corrupt" in captured.out and "does not match" in captured.err
    assert "-103.5" in episode.read_text()  # left as it is, never "repaired"
    assert cli_main(["upgrade", str(tmp_path / "nowhere")]) == 2
