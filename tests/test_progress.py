"""Progress by default (issue 41): every call that can take more than a few seconds shows a tqdm bar on stderr,
and ``progress=False`` (``--no-progress``) turns it off."""

from __future__ import annotations

import dataclasses
import importlib
import inspect

import pytest

#: ``module:function`` of each call that runs episodes, collects or trains: its ``progress`` defaults to True.
LONG_CALLS = [
    "residual_mppi_gym.tuning.search:tune_config",
    "residual_mppi_gym.tuning.compare:compare_configs",
    "residual_mppi_gym.eval.harness:evaluate",
    "residual_mppi_gym.eval.ablation:run_ablation",
    "residual_mppi_gym.eval.rate:measure_rate",
    "residual_mppi_gym.wrappers.collect:collect",
    "residual_mppi_gym.dynamics.ranking:simulator_ranking",
    "residual_mppi_gym.pipelines.fidelity:measure_fidelity",
    "residual_mppi_gym.pipelines.build_dynamics:collect_dataset",
    "residual_mppi_gym.pipelines.collection:collect_transitions",
]

#: ``module:Config`` of each pipeline whose config carries the bar (``learn_dynamics(config=LearnConfig(...))``, ...).
LONG_CONFIGS = [
    "residual_mppi_gym.pipelines.learn_dynamics:LearnConfig",
    "residual_mppi_gym.pipelines.build_dynamics:DynamicsBuildConfig",
    "residual_mppi_gym.dynamics.training:DynamicsTrainingConfig",
]


def _resolve(path):
    module, _, name = path.partition(":")
    return getattr(importlib.import_module(module), name)


@pytest.mark.parametrize("path", LONG_CALLS)
def test_long_calls_show_progress_by_default(path):
    try:
        function = _resolve(path)
    except AttributeError:  # pragma: no cover - a renamed function must be renamed here too
        pytest.fail(f"{path} is gone: update LONG_CALLS")
    assert inspect.signature(function).parameters["progress"].default is True


@pytest.mark.parametrize("path", LONG_CONFIGS)
def test_long_pipelines_show_progress_by_default(path):
    fields = {f.name: f for f in dataclasses.fields(_resolve(path))}
    assert fields["progress"].default is True


def test_the_bar_is_on_stderr_and_off_with_progress_false(capsys):
    from residual_mppi_gym import MPPIConfig
    from residual_mppi_gym.tasks import get_task
    from residual_mppi_gym.tuning import compare_configs

    row = MPPIConfig(horizon=2, samples=8, noise_std=0.5, seed=0)
    compare_configs(get_task("pendulum"), {"row": row}, seeds=[0], episode_steps=3)
    shown = capsys.readouterr()
    assert "compare" in shown.err and "2/2" in shown.err  # the prior's episode and the row's, on stderr
    assert "compare" not in shown.out
    compare_configs(get_task("pendulum"), {"row": row}, seeds=[0], episode_steps=3, progress=False)
    assert "compare" not in capsys.readouterr().err
