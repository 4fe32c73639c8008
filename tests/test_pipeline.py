"""The builders' shared parts (utils/pipeline.py, utils/early_stopping.py): config <-> CLI, manifests, the training loop.

Every shipped asset's manifest records the command that rebuilt it; each must still parse into
the config it made (the builders' flags and defaults did not change when their hand-written
argparse gave way to the dataclass-driven one).
"""

from __future__ import annotations

import argparse
import json
import shlex
from dataclasses import fields

import pytest
import torch

from residual_mppi_gym.assets import ASSETS
from residual_mppi_gym.utils.early_stopping import train_with_early_stopping
from residual_mppi_gym.utils.integrity import sha256_file, verify
from residual_mppi_gym.utils.pipeline import (
    add_config_arguments,
    config_from_args,
    field_docs,
    manifest_versions,
    read_manifest,
    reproduce_command,
    write_manifest,
)


class _Stop(Exception):
    """Raised by a stand-in for a builder's work: the command line parsed into a config."""


def _capture(monkeypatch: pytest.MonkeyPatch, module: object, name: str) -> list:
    seen: list = []

    def stand_in(config, *args, **kwargs):
        seen.append(config)
        raise _Stop

    monkeypatch.setattr(module, name, stand_in)
    return seen


def _shipped_commands() -> list[tuple[str, list[str]]]:
    found = []
    for manifest in sorted(ASSETS.glob("*/*/manifest.json")):
        data = json.loads(manifest.read_text())
        for command in (data.get("reproduce"), (data.get("training", {}).get("continued_from") or {}).get("reproduce")):
            if command:
                argv = shlex.split(command.split("  (")[0])
                found.append((manifest.parent.name, argv))
    return found


@pytest.mark.parametrize("name,argv", _shipped_commands(), ids=lambda v: v if isinstance(v, str) else "")
def test_every_shipped_reproduce_command_still_parses(name, argv, monkeypatch, tmp_path):
    import residual_mppi_gym.pipelines.build_dynamics as build
    import residual_mppi_gym.pipelines.build_split as split
    import residual_mppi_gym.pipelines.dynamics_study as study
    import residual_mppi_gym.pipelines.imitation as imitation
    import residual_mppi_gym.pipelines.train_prior as training

    assert argv[:2] == ["python", "-m"], argv
    module, rest = argv[2], argv[3:]
    monkeypatch.chdir(tmp_path)
    runners = {
        "residual_mppi_gym.pipelines.build_dynamics": (build, "build_dynamics"),
        "residual_mppi_gym.pipelines.build_split": (split, "build"),
        "residual_mppi_gym.pipelines.train_prior": (training, "train_prior"),
        "residual_mppi_gym.pipelines.imitation": (imitation, "clone_expert"),
        "residual_mppi_gym.pipelines.dynamics_study": (study, "load_study_prior"),
    }
    target, function = runners[module]
    seen = _capture(monkeypatch, target, function)
    threads = torch.get_num_threads()  # the study sets its own
    try:
        with pytest.raises(_Stop):
            target.main(rest)
    finally:
        torch.set_num_threads(threads)
    if module == "residual_mppi_gym.pipelines.build_dynamics":
        assert seen[0].task in name and seen[0].steps >= 20_000
    if module == "residual_mppi_gym.pipelines.train_prior":
        assert seen[0].total_steps == int(rest[rest.index("--steps") + 1])


def test_the_dynamics_builders_flags_and_defaults_are_what_they_were():
    from residual_mppi_gym.pipelines.build_dynamics import DynamicsBuildConfig

    parser = argparse.ArgumentParser()
    skip = ("val_fraction", "hidden", "activation")
    add_config_arguments(parser, DynamicsBuildConfig, flags={"learning_rate": "--lr"}, skip=skip)
    flags = {a for action in parser._actions for a in action.option_strings}
    assert flags == {"-h", "--help", "--task", "--steps", "--heldout-steps", "--train-steps", "--episode-steps", "--collect-seed",
                     "--heldout-seed", "--horizon", "--discount", "--batch-size", "--lr", "--eval-every", "--patience", "--seed",
                     "--torch-threads", "--no-progress", "--prior", "--members"}  # fmt: skip  # --members: issue 39's ensembles
    assert config_from_args(DynamicsBuildConfig, parser.parse_args(["--task", "swimmer"])) == DynamicsBuildConfig("swimmer")
    assert DynamicsBuildConfig("swimmer").prior is None
    with pytest.raises(SystemExit):
        parser.parse_args([])  # --task is required: the field has no default
    args = parser.parse_args(["--task", "ant", "--lr", "3e-4", "--episode-steps", "50", "--no-progress"])
    config = config_from_args(DynamicsBuildConfig, args)
    assert (config.training.learning_rate, config.episode_steps, config.progress) == (3e-4, 50, False)


def test_types_of_the_mapping(tmp_path):
    from residual_mppi_gym.pipelines.build_split import SplitBuildConfig
    from residual_mppi_gym.pipelines.prior_config import PriorTrainingConfig

    parser = argparse.ArgumentParser()
    add_config_arguments(parser, SplitBuildConfig, choices={"policy": ("prior", "scripted")})
    args = parser.parse_args(["--hidden", "64", "32", "--init", "a.pt", "--noise-std", "0.5"])
    config = config_from_args(SplitBuildConfig, args)
    assert config.hidden == (64, 32) and config.init == "a.pt" and config.noise_std == 0.5
    with pytest.raises(SystemExit):
        parser.parse_args(["--policy", "mine"])
    parser = argparse.ArgumentParser()
    add_config_arguments(parser, PriorTrainingConfig, skip=("env_id",))
    args = parser.parse_args(["--env-kwargs", '{"a": 1}', "--her", "--algo-kwargs", "{}"])
    config = config_from_args(PriorTrainingConfig, args, env_id="Pendulum-v1")
    assert config.env_kwargs == {"a": 1} and config.her and config.algo_kwargs == {}
    with pytest.raises(SystemExit):
        parser.parse_args(["--env-kwargs", "[1, 2]"])  # a JSON object, not a list
    assert "Environment steps to train for" in parser.format_help()  # help from the class docstring


def test_field_docs_reads_the_attributes_section():
    from residual_mppi_gym.dynamics.training import DynamicsTrainingConfig
    from residual_mppi_gym.pipelines.learn_dynamics import LearnConfig

    for cls in (LearnConfig, DynamicsTrainingConfig):  # LearnConfig composes the training config (its val_fraction)
        assert set(field_docs(cls)) == {f.name for f in fields(cls)}
    assert field_docs(DynamicsTrainingConfig)["val_fraction"].startswith("Share of the training episodes")


def test_write_manifest_records_files_versions_and_the_command(tmp_path):
    (tmp_path / "model.pt").write_bytes(b"weights")
    written = write_manifest(tmp_path, {"env_id": "X-v0"}, files=["model.pt"], command="python -m x --out y")
    raw = json.loads((tmp_path / "manifest.json").read_text())
    assert verify(raw, tmp_path / "manifest.json", "manifest")  # sealed, like every file the package writes
    stored = read_manifest(tmp_path / "manifest.json")
    assert stored == written
    assert stored["files"] == {"model.pt": {"sha256": sha256_file(tmp_path / "model.pt")}}
    assert stored["reproduce"] == "python -m x --out y" and stored["versions"] == manifest_versions()
    assert set(stored["versions"]) == {"residual_mppi_gym", "python", "torch", "gymnasium", "stable_baselines3", "numpy"}
    assert reproduce_command("prog", ["--a", "b c"]) == "prog --a 'b c'"


# -- the early-stopping loop ---------------------------------------------------------------------
def _quadratic(start: float):
    weight = torch.nn.Parameter(torch.tensor([start]))
    module = torch.nn.ParameterList([weight])
    optimizer = torch.optim.SGD(module.parameters(), lr=0.1)

    def step() -> float:
        loss = (weight - 1.0).pow(2).sum()
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        return loss.item()

    return weight, module, step


def test_the_best_weights_are_kept_and_patience_stops_the_loop():
    weight, module, step = _quadratic(4.0)
    scores = iter([3.0, 2.0, 2.5, 2.4, 9.0])  # best at the second evaluation, then 2 without improvement
    result = train_with_early_stopping(module, step, lambda: next(scores), max_steps=50, eval_every=5, patience=2,
                                       progress=False)  # fmt: skip
    assert (result.steps, result.best_step, result.stopped_early) == (20, 10, True)
    assert [s for s, _ in result.val] == [5, 10, 15, 20] and [s for s, _ in result.train] == [5, 10, 15, 20]
    reference, _, ref_step = _quadratic(4.0)
    for _ in range(10):
        ref_step()
    assert weight.item() == pytest.approx(reference.item())  # the step-10 weights were restored


def test_a_higher_score_wins_when_maximizing_and_the_initial_weights_can_stay():
    weight, module, step = _quadratic(4.0)
    result = train_with_early_stopping(module, step, lambda: -1.0, max_steps=6, eval_every=3, patience=5, maximize=True,
                                       initial=0.0, progress=False)  # fmt: skip
    assert result.best_step == 0 and result.val[0] == (0, 0.0) and weight.item() == 4.0  # never beat step 0


def test_without_validation_the_last_weights_are_kept():
    weight, module, step = _quadratic(4.0)
    result = train_with_early_stopping(module, step, None, max_steps=7, eval_every=3, patience=1, progress=False)
    assert result.best_step == 7 and result.val == [] and len(result.train) == 3 and weight.item() < 4.0


def test_an_interrupted_loop_restores_the_best_weights():
    weight, module, step = _quadratic(4.0)
    calls = iter(range(100))

    def failing_step() -> float:
        if next(calls) == 4:
            raise KeyboardInterrupt
        return step()

    with pytest.raises(KeyboardInterrupt):
        train_with_early_stopping(module, failing_step, lambda: 1.0, max_steps=10, eval_every=2, patience=5, progress=False)
    reference, _, ref_step = _quadratic(4.0)
    ref_step(), ref_step()
    assert weight.item() == pytest.approx(reference.item())  # the step-2 weights, the best seen
