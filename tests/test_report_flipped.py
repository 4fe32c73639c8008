"""The report counts the episodes whose body turned onto its back (Ant's flips, which no termination marks)."""

from residual_mppi_gym.eval.report import read_results, write_report
from residual_mppi_gym.eval.rundir import RESULT_FIELDS, episode_path, open_run_dir
from residual_mppi_gym.eval.tables import flipped
from residual_mppi_gym.utils.io import atomic_write_json


def _run_dir(out, traces: dict[str, list[dict | None]]):
    open_run_dir(out, {"task": "ant", "env_id": "Ant-v5", "samples": 32, "horizon": 5})
    for method, per_seed in traces.items():
        for seed, trace in enumerate(per_seed):
            result = {k: 1.0 for k in RESULT_FIELDS} | {"seed": seed, "steps": 1000}
            record = {"task": "ant", "method": method, "seed": seed, "result": result}
            if trace is not None:
                record["trace"] = trace
            atomic_write_json(episode_path(out, method, seed), record, sealed=True)


def test_a_flip_is_the_first_step_the_up_axis_points_down_and_only_traced_episodes_count():
    upright, flips_at_4 = {"up_z": [1.0, 0.9, 0.1, 0.0, 0.5]}, {"up_z": [1.0, 0.2, 0.0, -0.01, -1.0]}
    episodes = {
        "prior": [{"seed": 1, "trace": flips_at_4}, {"seed": 0, "trace": upright}, {"seed": 2, "trace": {"x": [0.0]}}],
        "residual": [{"seed": 0, "trace": {"x": [0.0, 1.0]}}],  # written before the up axis was recorded
    }
    assert flipped(episodes) == {"prior": {"recorded": 2, "flips": [[1, 4]]}}  # up_z 0.0 is on its side, not its back
    on_back_at_once = {"prior": [{"seed": 0, "trace": {"up_z": [-0.2, 1.0]}}]}
    assert flipped(on_back_at_once)["prior"]["flips"] == [[0, 1]]  # on its back after its first step


def test_the_report_shows_flips_per_method_and_which_methods_did_not_record_the_up_axis(tmp_path):
    up, down = {"up_z": [1.0, 1.0, 1.0]}, {"up_z": [1.0, -0.3, -0.9]}
    _run_dir(tmp_path, {"prior": [up, down, up], "residual": [None, None, None], "residual-safe": [down, up, down]})
    write_report(tmp_path, figures=False)
    assert read_results(tmp_path)["flipped"] == {
        "prior": {"recorded": 3, "flips": [[1, 2]]},
        "residual-safe": {"recorded": 3, "flips": [[0, 2], [2, 2]]},
    }
    section = (tmp_path / "results.md").read_text().split("## Episodes that flipped")[1].split("## ")[0]
    assert "| Prior Policy | 3 | 3 | 1 | 1 (2) |" in section
    assert "| Residual-MPPI | 3 | 0 | — | not recorded |" in section
    assert "| Residual-MPPI (do no harm) | 3 | 3 | 2 | 0 (2), 2 (2) |" in section


def test_no_section_when_no_episode_records_the_up_axis(tmp_path):
    _run_dir(tmp_path, {"prior": [{"x": [0.0]}, None]})
    write_report(tmp_path, figures=False)
    assert "flipped" not in read_results(tmp_path)
    assert "flipped" not in (tmp_path / "results.md").read_text()
