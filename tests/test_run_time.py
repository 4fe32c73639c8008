"""A run directory's run time: the episode files' and few-shot rounds' ``wall_s``, summed, with known answers."""

import json

import pytest

from residual_mppi_gym.eval.report import results_markdown, summarize
from residual_mppi_gym.eval.run_time import fewshot_wall_s, run_time, run_time_table
from residual_mppi_gym.utils.integrity import seal_json


def _record(seed: int, wall_s: float | None) -> dict:
    result = {"total": 1.0, "basic": 1.0, "metric": 0.0, "addon": 0.0, "planning_ms": 1.0}
    record = {"seed": seed, "host": "box", "result": result}
    if wall_s is not None:
        record["wall_s"] = wall_s
    return record


def _fewshot_round(out, index: int, wall_s: float) -> None:
    folder = out / "fewshot" / f"round_{index}"
    folder.mkdir(parents=True)
    record = {"result": {}, "history": {}, "planner_episodes": [], "wall_s": wall_s}
    (folder / "done.json").write_text(json.dumps(seal_json(record)))  # sealed, as the harness writes it


def test_run_time_sums_episodes_and_fewshot_rounds(tmp_path):
    episodes = {
        "prior": [_record(0, 1.5), _record(1, 2.5)],
        "residual": [_record(0, 120.0), _record(1, 180.0), _record(2, None)],  # seed 2: written before wall_s existed
    }
    _fewshot_round(tmp_path, 0, 60.0)
    _fewshot_round(tmp_path, 1, 90.0)
    (tmp_path / "fewshot" / "round_2").mkdir()  # unfinished round: no done.json, not counted
    times = run_time(episodes, tmp_path)
    assert times["methods"]["prior"] == {"n": 2, "timed": 2, "wall_s": 4.0, "per_episode_s": 2.0}
    assert times["methods"]["residual"] == {"n": 3, "timed": 2, "wall_s": 300.0, "per_episode_s": 150.0}
    assert times["fewshot_preparation"] == {"rounds": 2, "wall_s": 150.0}
    assert times["wall_s"] == pytest.approx(454.0)
    assert times["hosts"] == ["box"]
    table = run_time_table(times)
    assert "| Residual-MPPI | 3 (2) | 5.0 | 2.5 |" in table
    assert "| few-shot preparation | 2 rounds | 2.5 | — |" in table
    assert f"| **all** | | **{454 / 60:.1f}** ({454 / 3600:.2f} h) | |" in table


def test_run_time_without_a_directory_or_timed_episodes():
    times = run_time({"prior": [_record(0, None)]})
    assert times["fewshot_preparation"] is None and times["wall_s"] == 0.0
    assert times["methods"]["prior"]["per_episode_s"] is None
    assert "| Prior Policy | 1 (0) | 0.0 | — |" in run_time_table(times)


def test_a_damaged_round_record_is_skipped_with_a_warning(tmp_path):
    _fewshot_round(tmp_path, 0, 30.0)
    bad = tmp_path / "fewshot" / "round_1"
    bad.mkdir()
    (bad / "done.json").write_text("{not json")
    with pytest.warns(UserWarning, match="round_1"):
        assert fewshot_wall_s(tmp_path) == {"rounds": 1, "wall_s": 30.0}
    assert fewshot_wall_s(tmp_path / "elsewhere") is None


def test_results_markdown_has_the_run_time_section():
    episodes = {"prior": [_record(0, 6.0)], "greedy": [_record(0, 600.0)]}
    identity = {"task": "halfcheetah", "env_id": "HalfCheetah-v5", "samples": 10, "horizon": 2, "dynamics": "learned"}
    text = results_markdown(summarize(episodes), identity, times=run_time(episodes))
    section = text.split("## Run time")[1]
    assert "hosts: `box`" in section and "| Greedy-MPPI | 1 (1) | 10.0 | 10.0 |" in section
    assert "## Run time" not in results_markdown(summarize(episodes), identity)
