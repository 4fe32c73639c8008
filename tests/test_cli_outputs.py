"""``evaluate --tensorboard/--video/--precision`` and ``demo --video``: the files they promise, read back."""

import json

import numpy as np
import pytest

from residual_mppi_gym.cli import main as cli_main

TINY = ["--task", "halfcheetah", "--max-steps", "4", "--samples", "32", "--episodes", "2", "--no-progress"]


def test_evaluate_writes_tensorboard_runs_per_method_and_videos(tmp_path, capsys):
    pytest.importorskip("tensorboard")
    pytest.importorskip("moviepy")
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    out, tb, videos = tmp_path / "run", tmp_path / "tb", tmp_path / "videos"
    argv = ["evaluate", *TINY, "--methods", "prior,residual", "--out", str(out), "--tensorboard", str(tb), "--video", str(videos)]
    assert cli_main(argv) == 0
    printed = capsys.readouterr().out
    assert "TensorBoard: 4 episodes of 2 methods" in printed and "videos of seed 0 for prior, residual" in printed
    for method in ("prior", "residual"):
        acc = EventAccumulator(str(tb / method))
        acc.Reload()
        totals = [(e.step, e.value) for e in acc.Scalars("episode/total")]
        stored = {int(p.stem): json.loads(p.read_text())["result"]["total"] for p in (out / "episodes" / method).glob("*.json")}
        assert [s for s, _ in totals] == [0, 1]
        np.testing.assert_allclose([v for _, v in totals], [stored[s] for s, _ in totals], rtol=1e-6)
    assert sorted(p.name for p in videos.glob("*.mp4")) == ["prior-seed0-episode-0.mp4", "residual-seed0-episode-0.mp4"]


def test_precision_flag_is_recorded_and_a_run_dir_refuses_another(tmp_path, capsys):
    out = tmp_path / "run"
    assert cli_main(["evaluate", *TINY, "--methods", "prior", "--out", str(out), "--precision", "fp32"]) == 0
    identity = json.loads((out / "run.json").read_text())["identity"]
    assert identity["planner"]["precision"] == "fp32" and identity["planner"]["compile"] is False
    assert cli_main(["evaluate", *TINY, "--methods", "prior", "--out", str(out), "--precision", "bf16"]) == 2
    assert "planner.precision: run dir has 'fp32', this run asks for 'bf16'" in capsys.readouterr().err


def test_demo_video_records_the_first_episode_of_each_policy(tmp_path, capsys):
    pytest.importorskip("moviepy")
    argv = ["demo", "--task", "pendulum", "--episodes", "2", "--max-steps", "5", "--samples", "16", "--video", str(tmp_path)]
    assert cli_main(argv) == 0
    assert sorted(p.name for p in tmp_path.glob("*.mp4")) == ["prior-seed0-episode-0.mp4", "residual-seed0-episode-0.mp4"]
    assert "videos of seed 0" in capsys.readouterr().out
