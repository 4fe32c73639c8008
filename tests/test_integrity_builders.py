"""Checksums of what the model builders and the evaluation write (issue 13).

A rebuilt model's manifest records its ``model.pt``'s SHA-256 (the shipped manifests' format,
checked by ``load_dynamics``); the builders' ``data.json``, the few-shot rounds' ``done.json``,
``results.json`` and an ablation's ``<axis>.json`` carry the checksum of their content, and an
edited one is a ``CorruptFileError`` naming the file.
"""

import json
import shutil
from dataclasses import replace

import pytest

import residual_mppi_gym.assets as assets
from residual_mppi_gym.errors import CorruptFileError
from residual_mppi_gym.eval import harness
from residual_mppi_gym.eval.ablation import run_ablation
from residual_mppi_gym.eval.fewshot import FewShotPreparation
from residual_mppi_gym.eval.harness import RESULT_FIELDS, episode_path, open_run_dir
from residual_mppi_gym.eval.jobs import EvalSpec, FewShotConfig
from residual_mppi_gym.eval.report import read_results, write_report
from residual_mppi_gym.pipelines.build_dynamics import BUILD_TRAINING, DynamicsBuildConfig, build_dynamics, main, read_data_plan
from residual_mppi_gym.pipelines.build_split import SPLIT_TRAINING, SplitBuildConfig, build
from residual_mppi_gym.tasks import get_task
from residual_mppi_gym.utils.integrity import CHECKSUM_KEY, allow_unverified, sha256_file, verify
from residual_mppi_gym.utils.io import atomic_write_json

TINY = ["--task", "swimmer", "--steps", "100", "--heldout-steps", "50", "--episode-steps", "50", "--train-steps", "20",
        "--eval-every", "10", "--no-progress"]  # fmt: skip

pytestmark = pytest.mark.usefixtures("one_thread")


def edit_json(path, change):
    """Rewrite the JSON file at ``path`` with ``change`` applied to its content (its checksum kept)."""
    content = json.loads(path.read_text())
    change(content)
    path.write_text(json.dumps(content))


@pytest.fixture(scope="module")
def tiny_build(tmp_path_factory):
    out, data = tmp_path_factory.mktemp("model"), tmp_path_factory.mktemp("data")
    main([*TINY, "--out", str(out), "--data", str(data)])
    return out, data


def test_a_rebuilt_model_ships_with_the_sha256_its_loader_checks(tiny_build, tmp_path, monkeypatch):
    out, _ = tiny_build
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["files"] == {"model.pt": {"sha256": sha256_file(out / "model.pt")}}
    shipped = tmp_path / "assets" / "dynamics" / "swimmer_tiny"
    shutil.copytree(out, shipped)
    monkeypatch.setattr(assets, "ASSETS", tmp_path / "assets")
    assert assets.load_dynamics("swimmer_tiny", env=get_task("swimmer").make_env()).hidden == (256, 256, 256, 256)
    raw = bytearray((shipped / "model.pt").read_bytes())
    raw[len(raw) // 2] ^= 1
    (shipped / "model.pt").write_bytes(bytes(raw))
    with pytest.raises(CorruptFileError, match=r"swimmer_tiny/model\.pt: SHA-256 .* does not match"):
        assets.load_dynamics("swimmer_tiny")


def test_an_edited_data_plan_is_reported_and_an_older_one_reads_only_on_opt_in(tiny_build, tmp_path):
    _, data = tiny_build
    plan = json.loads((data / "data.json").read_text())
    assert verify(plan, data / "data.json", "data plan")  # sealed, and it matches
    folder = tmp_path / "data"
    shutil.copytree(data, folder)
    edit_json(folder / "data.json", lambda p: p.update(collect_seconds=p["collect_seconds"] + 1))
    config = DynamicsBuildConfig(
        task="swimmer", steps=100, heldout_steps=50, episode_steps=50, training=replace(BUILD_TRAINING, max_steps=20)
    )
    with pytest.raises(CorruptFileError, match=r"data/data\.json: its content does not match its SHA-256"):
        build_dynamics(config, tmp_path / "out", data_dir=folder)
    assert not (tmp_path / "out" / "model.pt").exists()
    edit_json(folder / "data.json", lambda p: p.pop(CHECKSUM_KEY))  # as an older version wrote it
    with pytest.raises(CorruptFileError, match="carries no SHA-256 checksum"):
        read_data_plan(folder / "data.json")
    with allow_unverified():
        unverified = read_data_plan(folder / "data.json")
    assert unverified == {k: v for k, v in plan.items() if k != CHECKSUM_KEY} | {"collect_seconds": plan["collect_seconds"] + 1}
    (folder / "data.json").write_text('{"steps": 10')
    with pytest.raises(CorruptFileError, match=r"data\.json: not a readable data plan"):
        read_data_plan(folder / "data.json")


def test_a_rebuilt_split_model_ships_with_its_sha256_and_a_sealed_data_plan(tmp_path):
    training = replace(SPLIT_TRAINING, max_steps=5, batch_size=8)
    config = SplitBuildConfig(policy="scripted", steps=60, heldout_steps=30, episode_steps=30, training=training, hidden=(16, 16))
    manifest = build(config, str(tmp_path / "out"), str(tmp_path / "data"))
    assert manifest["files"] == {"model.pt": {"sha256": sha256_file(tmp_path / "out" / "model.pt")}}
    assert json.loads((tmp_path / "out" / "manifest.json").read_text())["files"] == manifest["files"]
    plan_path = tmp_path / "data" / "data.json"
    assert verify(json.loads(plan_path.read_text()), plan_path, "data plan")
    edit_json(plan_path, lambda p: p.update(steps=61))
    with pytest.raises(CorruptFileError, match=r"data/data\.json: its content does not match"):
        build(config, str(tmp_path / "out"), str(tmp_path / "data"))


def test_an_edited_fewshot_round_record_is_reported(tmp_path):
    spec = EvalSpec("halfcheetah", fewshot=FewShotConfig(collect_steps=10, episodes=3, train_steps=1))
    prep = FewShotPreparation(tmp_path, spec, get_task("halfcheetah"))
    (tmp_path / "fewshot").mkdir()
    (tmp_path / "fewshot" / "data.npz").write_bytes(b"collected")
    record = {"model": b"model", "data": b"data", "result": {"total": 1.5}, "history": {"steps": 1}, "wall_s": 2.0}
    prep.store("few-shot: round 0", {**record, "planner_episodes": [4]})
    done = tmp_path / "fewshot" / "round_0" / "done.json"
    assert verify(json.loads(done.read_text()), done, "round")
    label, _, args = prep.next_stage()
    assert label == "few-shot: round 1" and args[1:] == (1, b"model", b"data", [4])

    edit_json(done, lambda r: r.update(planner_episodes=[5]))
    with pytest.raises(CorruptFileError, match=r"round_0/done\.json: this few-shot round record does not match") as err:
        prep.next_stage()
    assert "delete" in str(err.value) and "round_0 to run that round again" in str(err.value)
    edit_json(done, lambda r: r.pop(CHECKSUM_KEY))  # a run directory begun before checksums: read on opt-in only
    with pytest.raises(CorruptFileError, match="carries no SHA-256 checksum"):
        prep.next_stage()
    with allow_unverified():
        assert prep.next_stage()[2][4] == [5]
    done.write_text("{")
    with pytest.raises(CorruptFileError, match=r"done\.json: not a readable few-shot round record"):
        prep.next_stage()


def make_run_dir(out):
    """A run directory with one sealed episode, as ``evaluate`` leaves it."""
    open_run_dir(out, {"task": "halfcheetah", "samples": 32, "horizon": 5})
    result = {k: 1.0 for k in RESULT_FIELDS}
    atomic_write_json(
        episode_path(out, "prior", 0), {"task": "halfcheetah", "method": "prior", "seed": 0, "result": result}, sealed=True
    )


def test_results_json_is_sealed_and_an_edited_run_json_or_results_json_is_reported(tmp_path):
    make_run_dir(tmp_path)
    summary = write_report(tmp_path, figures=False)
    results = read_results(tmp_path)
    assert results["methods"] == summary and results["identity"]["samples"] == 32
    assert results["run_time"]["methods"]["prior"] == {"n": 1, "timed": 0, "wall_s": 0.0, "per_episode_s": None}
    raw = json.loads((tmp_path / "results.json").read_text())
    assert verify(raw, tmp_path / "results.json", "results")

    edit_json(tmp_path / "results.json", lambda r: r["methods"]["prior"]["total"].update(mean=99.0))
    with pytest.raises(CorruptFileError, match=r"results\.json: its content does not match .*residual-mppi report"):
        read_results(tmp_path / "results.json")
    edit_json(tmp_path / "results.json", lambda r: r.pop(CHECKSUM_KEY))  # an older version's: read on opt-in only
    with pytest.raises(CorruptFileError, match="carries no SHA-256 checksum"):
        read_results(tmp_path)
    with allow_unverified():
        assert read_results(tmp_path)["methods"]["prior"]["total"]["mean"] == 99.0

    edit_json(tmp_path / "run.json", lambda r: r["identity"].update(samples=64))
    with pytest.raises(CorruptFileError, match=r"run\.json: its content does not match its SHA-256"):
        write_report(tmp_path, figures=False)


def test_an_ablation_summary_is_sealed(tmp_path, monkeypatch):
    stat = {"mean": 1.0, "std": 0.5}

    def evaluate(config, out, **_):
        summary = {m: {name: stat for name in ("total", "basic", "addon", "metric")} for m in config.methods}
        return harness.RunOutcome(out, summary=summary)

    monkeypatch.setattr(harness, "evaluate", evaluate)
    monkeypatch.setattr("residual_mppi_gym.eval.ablation.plot_ablation", lambda summary, path: path)
    summary = run_ablation(EvalSpec("halfcheetah"), "horizon", "1,3", tmp_path, progress=False)
    path = tmp_path / "horizon.json"
    stored = json.loads(path.read_text())
    assert verify(stored, path, "ablation summary") and {k: v for k, v in stored.items() if k != CHECKSUM_KEY} == summary
    edit_json(path, lambda s: s["results"]["guided"]["total"][0].update(mean=2.0))
    with pytest.raises(CorruptFileError, match=r"horizon\.json: its content does not match"):
        verify(json.loads(path.read_text()), path, "ablation summary")
