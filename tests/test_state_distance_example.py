"""examples/hopper_state_distance.py: a state of the data is at distance 0 from it, a far one is past every percentile."""

from __future__ import annotations

import runpy
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def test_states_of_the_data_are_inside_it_and_a_far_state_is_not(tmp_path, monkeypatch, capsys):
    from residual_mppi_gym.pipelines.build_dynamics import collect_dataset
    from residual_mppi_gym.tasks import get_task

    task = get_task("hopper")
    data_path = tmp_path / "data.npz"
    obs = collect_dataset(task, task.load_prior(), data_path, 2000, 1, progress=False).arrays()["obs"]
    inside, outside = tmp_path / "inside.npz", tmp_path / "outside.npz"
    np.savez(inside, obs=obs[:30])
    np.savez(outside, obs=obs[:5] + 50.0 * obs.std(0))
    argv = ["hopper_state_distance.py", str(inside), str(outside), "--data", str(data_path), "--data-steps", "2000"]
    monkeypatch.setattr(sys, "argv", [*argv, "--window", "10", "--steps", "0", "2"])
    runpy.run_path(str(ROOT / "examples" / "hopper_state_distance.py"), run_name="__main__")
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].startswith("the data's own states (leave one episode out, ") and " p50 " in lines[0]
    assert lines[1].endswith("(30 steps): share of steps over the data's p90 0.00, over p99 0.00")
    windows = [float(line.rsplit("max ", 1)[1]) for line in lines[2:5]]
    assert lines[2].startswith("  steps    0-   9: median 0.00") and max(windows) < 0.005  # float32 distances
    assert lines[5] == "  0:0.00 1:0.00 2:0.00"
    assert lines[6].endswith("(5 steps): share of steps over the data's p90 1.00, over p99 1.00")


def test_a_probe_past_the_episode_probes_nothing_and_says_so(capsys):
    """``hopper_fewshot_falls.py --first`` past the replay (a replay kept with ``--save`` alone) ends with a line a model."""
    from residual_mppi_gym.tasks import get_task

    script = runpy.run_path(str(ROOT / "examples" / "hopper_fewshot_falls.py"))
    states, actions = np.zeros((10, 11)), np.zeros((10, 3))
    states[:, 0] = 1.25
    script["probe"](states, actions, {"zero-shot": get_task("hopper").dynamics()}, samples=4, first=100, every=1)
    lines = capsys.readouterr().out.splitlines()
    assert lines == [f"{name:>10s}: no state probed (--first 100 is past step 2)" for name in ("zero-shot", "simulator")]
