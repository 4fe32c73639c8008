"""The report counts the episodes the env ended before the time limit (Hopper's falls), with known answers."""

from residual_mppi_gym.eval.report import ended_early, episode_length, read_results, write_report
from residual_mppi_gym.eval.rundir import RESULT_FIELDS, episode_path, open_run_dir
from residual_mppi_gym.utils.io import atomic_write_json


def _run_dir(out, steps: dict[str, list[int]], **identity):
    open_run_dir(out, {"task": "hopper", "env_id": "Hopper-v5", "samples": 32, "horizon": 8, **identity})
    for method, lengths in steps.items():
        for seed, n in enumerate(lengths):
            result = {k: 1.0 for k in RESULT_FIELDS} | {"seed": seed, "steps": n}
            record = {"task": "hopper", "method": method, "seed": seed, "result": result}
            atomic_write_json(episode_path(out, method, seed), record, sealed=True)


def test_episode_length_is_max_steps_else_the_registered_time_limit_else_unknown():
    assert episode_length({"env_id": "Hopper-v5", "max_steps": None}) == 1000
    assert episode_length({"env_id": "Hopper-v5", "max_steps": 300}) == 300
    assert episode_length({"env_id": "Pendulum-v1"}) == 200
    assert episode_length({"env_id": "NoSuchEnv-v0"}) is None


def test_ended_early_lists_seed_and_steps_per_method_and_the_report_shows_them(tmp_path):
    _run_dir(tmp_path, {"prior": [1000, 400, 1000], "greedy": [1000, 1000, 999]})
    episodes = {"prior": [{"seed": 0, "result": {"steps": 5}}, {"seed": 1, "result": {}}]}
    assert ended_early(episodes, 10) == {"prior": [[0, 5]]}  # a record without steps is left out
    write_report(tmp_path, figures=False)
    assert read_results(tmp_path)["ended_early"] == {"prior": [[1, 400]], "greedy": [[2, 999]]}
    assert read_results(tmp_path)["episode_length"] == 1000
    section = (tmp_path / "results.md").read_text().split("## Episodes that ended early")[1]
    assert "before the 1000 steps of a full one" in section
    assert "| Prior Policy | 3 | 1 | 1 (400) |" in section
    assert "| Greedy-MPPI | 3 | 1 | 2 (999) |" in section


def test_no_section_when_every_episode_ran_its_full_length(tmp_path):
    _run_dir(tmp_path, {"prior": [300, 300]}, max_steps=300)  # --max-steps 300: 300 steps is a full episode
    write_report(tmp_path, figures=False)
    assert read_results(tmp_path)["ended_early"] == {"prior": []}
    assert "ended early" not in (tmp_path / "results.md").read_text()
