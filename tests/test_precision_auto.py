"""``MPPIConfig(precision="auto")``: bf16 where the device has bfloat16 matrix units, fp32 elsewhere."""

from __future__ import annotations

import gymnasium as gym
import pytest
import torch

from residual_mppi_gym import MPPIConfig
from residual_mppi_gym.nn import scope
from residual_mppi_gym.planner import ResidualMPPICore
from residual_mppi_gym.priors import TorchPrior

BOX1 = gym.spaces.Box(-1.0, 1.0, (1,))


def _planner(precision: str) -> ResidualMPPICore:
    prior = TorchPrior(lambda x: torch.distributions.Normal(-0.5 * x, 0.3), action_space=BOX1)
    cfg = MPPIConfig(horizon=2, samples=16, precision=precision)
    low, high = torch.tensor([-1.0]), torch.tensor([1.0])
    return ResidualMPPICore(prior, lambda x, u: x + 0.1 * u, lambda x, u, x1: -x1[:, 0], low, high, cfg)


@pytest.mark.parametrize(("units", "expected"), [(True, "bf16"), (False, "fp32"), (None, "fp32")])
def test_auto_follows_the_cpus_bf16_units(monkeypatch, units, expected):
    monkeypatch.setattr(scope, "cpu_has_bf16_units", lambda: units)
    assert scope.resolve_precision("auto", torch.device("cpu")) == expected
    planner = _planner("auto")
    planner.plan_batch(torch.zeros(1, 1))
    assert planner.precision == expected and planner.last_info.precision == expected
    assert planner.last_info.row(0).precision == expected and planner.config.precision == "auto"


@pytest.mark.parametrize(("available", "bf16", "expected"), [(True, True, "bf16"), (True, False, "fp32"), (False, False, "fp32")])
def test_auto_on_cuda_asks_torch_for_bf16(monkeypatch, available, bf16, expected):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: available)
    monkeypatch.setattr(torch.cuda, "is_bf16_supported", lambda *a, **k: bf16)
    assert scope.resolve_precision("auto", torch.device("cuda")) == expected


def test_an_explicit_precision_is_kept_whatever_the_machine(monkeypatch):
    monkeypatch.setattr(scope, "cpu_has_bf16_units", lambda: True)
    assert _planner("fp32").precision == "fp32"
    assert scope.resolve_precision("bf16", torch.device("cpu")) == "bf16"
    with pytest.raises(ValueError, match="precision"):
        MPPIConfig(precision="fp16")


@pytest.mark.parametrize(("units", "expected"), [(True, "bf16"), (False, "fp32"), (None, "fp32")])
def test_a_run_records_what_auto_resolved_to(monkeypatch, units, expected):
    """run.json's planner precision is the resolved one, so runs on machines that resolve "auto" apart never mix."""
    from residual_mppi_gym.eval.harness import EvalConfig
    from residual_mppi_gym.eval.identity import run_identity
    from residual_mppi_gym.eval.jobs import EvalSpec
    from residual_mppi_gym.tasks import get_task

    monkeypatch.setattr(scope, "cpu_has_bf16_units", lambda: units)
    task = get_task("pendulum")
    auto = run_identity(EvalConfig(EvalSpec("pendulum", precision="auto"), ("prior",), episodes=1), task, None)
    assert auto["planner"]["precision"] == expected
    fixed = run_identity(EvalConfig(EvalSpec("pendulum", precision="fp32"), ("prior",), episodes=1), task, None)
    assert fixed["planner"]["precision"] == "fp32"


@pytest.mark.parametrize(("units", "expected"), [(True, "bf16"), (False, "fp32")])
def test_evaluate_takes_precision_auto_and_run_json_says_what_it_became(monkeypatch, tmp_path, capsys, units, expected):
    """``residual-mppi evaluate --precision auto`` (issue 40): the run is made and run.json names the resolved precision."""
    import json

    from residual_mppi_gym.cli import main

    monkeypatch.setattr(scope, "cpu_has_bf16_units", lambda: units)
    out = tmp_path / "run"
    argv = ["evaluate", "--task", "pendulum", "--methods", "prior", "--episodes", "1", "--max-steps", "5",
            "--precision", "auto", "--no-progress", "--out", str(out)]  # fmt: skip
    assert main(argv) == 0, capsys.readouterr().err
    assert json.loads((out / "run.json").read_text())["identity"]["planner"]["precision"] == expected
    assert f"K=256, T=10, {expected}," in capsys.readouterr().out  # results.md's planning line names it


def test_evaluate_refuses_another_precision_naming_the_choices(capsys):
    from residual_mppi_gym.cli import main

    with pytest.raises(SystemExit) as exc:
        main(["evaluate", "--task", "pendulum", "--precision", "fp16"])
    assert exc.value.code == 2
    assert "choose from 'fp32', 'bf16', 'auto'" in capsys.readouterr().err


@pytest.mark.parametrize("command", ["demo", "evaluate", "bench-row"])
def test_every_command_with_a_precision_takes_auto(command, capsys):
    """``--precision auto`` parses wherever ``--precision`` is (the parse stops at ``--help``); ``fp16`` is refused."""
    from residual_mppi_gym.cli import main

    required = {"demo": [], "evaluate": [], "bench-row": ["--task", "pendulum", "--hz", "20"]}[command]
    with pytest.raises(SystemExit) as done:
        main([command, *required, "--precision", "auto", "--help"])
    assert done.value.code == 0
    with pytest.raises(SystemExit) as refused:
        main([command, *required, "--precision", "fp16"])
    assert refused.value.code == 2 and "invalid choice: 'fp16'" in capsys.readouterr().err


@pytest.mark.parametrize(("units", "expected"), [(True, "bf16"), (False, "fp32")])
def test_demo_names_what_auto_resolved_to(monkeypatch, capsys, units, expected):
    from residual_mppi_gym.cli import main

    monkeypatch.setattr(scope, "cpu_has_bf16_units", lambda: units)
    args = ["demo", "--task", "pendulum", "--episodes", "1", "--samples", "16", "--max-steps", "3", "--precision", "auto"]
    assert main(args) == 0
    planning = [line for line in capsys.readouterr().out.splitlines() if line.startswith("planner: ")]
    assert len(planning) == 1 and planning[0].endswith(f", precision {expected}; prior: pendulum_sac")
