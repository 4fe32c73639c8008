"""Planning overrides of a run and the ablation sweep on a tiny budget."""

import json

import pytest

from residual_mppi_gym.cli import main as cli_main
from residual_mppi_gym.eval.ablation import parse_values, value_dir
from residual_mppi_gym.eval.harness import episode_path, read_episode
from residual_mppi_gym.eval.jobs import EvalSpec
from residual_mppi_gym.eval.methods import METHODS, planner_config
from residual_mppi_gym.tasks import get_task


def test_overrides_replace_exactly_the_named_hyperparameters():
    task = get_task("halfcheetah")
    spec = EvalSpec("halfcheetah", samples=64, temperature=0.5, noise_std=0.2, prior_weight=3.0)
    config = planner_config(task, METHODS["residual"], **spec.planner_overrides)
    assert (config.samples, config.temperature, config.prior_weight) == (64, 0.5, 3.0)
    assert config.noise_std == (0.2,) * 6 or config.noise_std == (0.2,)
    assert config.horizon == task.config.horizon and config.discount == task.config.discount
    assert planner_config(task, METHODS["residual"], **EvalSpec("halfcheetah").planner_overrides).temperature == 5e-5
    with pytest.raises(ValueError, match="temperature must be None or a positive number"):
        EvalSpec("halfcheetah", temperature=0.0)


def test_parse_values_converts_and_refuses():
    assert parse_values("horizon", "1, 2,4") == (1, 2, 4)
    assert parse_values("omega", [1e-7, "1e-3"]) == (1e-7, 1e-3)
    with pytest.raises(ValueError, match="valid axes: horizon, samples, temperature, noise, omega"):
        parse_values("gamma", "0.9")
    with pytest.raises(ValueError, match="horizon values must be ints"):
        parse_values("horizon", "two")


def test_ablation_runs_one_directory_per_value_and_plots(tmp_path, capsys):
    out = tmp_path / "abl"
    argv = ["ablate", "--task", "halfcheetah", "--axis", "horizon", "--values", "1,3", "--methods", "guided,residual"]
    argv += ["--episodes", "1", "--samples", "16", "--max-steps", "4", "--out", str(out)]
    assert cli_main(argv) == 0
    assert "residual   total by horizon T:" in capsys.readouterr().out
    summary = json.loads((out / "horizon.json").read_text())
    assert summary["values"] == [1, 3] and set(summary["results"]) == {"guided", "residual"}
    for value in (1, 3):
        run = json.loads((value_dir(out, "horizon", value) / "run.json").read_text())["identity"]
        assert run["horizon"] == value and run["samples"] == 16
        record = read_episode(episode_path(value_dir(out, "horizon", value), "residual", 0), "residual", 0)
        assert record["result"]["steps"] == 4
        # The summary holds what the run directory's episodes say.
        assert summary["results"]["residual"]["total"][[1, 3].index(value)]["mean"] == pytest.approx(record["result"]["total"])
    assert (out / "horizon.png").read_bytes()[:4] == b"\x89PNG"
    assert cli_main(["ablate", "--task", "halfcheetah", "--axis", "horizon", "--values", "x", "--out", str(out)]) == 2
    assert "horizon values must be ints" in capsys.readouterr().err
