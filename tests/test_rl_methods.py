"""``residual-sac`` and ``fulltask-sac`` as harness methods: read from run folders like any prior, recorded, refused."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from residual_mppi_gym.cli import main as cli
from residual_mppi_gym.errors import UntrustedFileError
from residual_mppi_gym.eval.harness import EvalConfig, evaluate
from residual_mppi_gym.eval.jobs import EvalSpec
from residual_mppi_gym.eval.report import load_episodes
from residual_mppi_gym.eval.rl_baselines import load_rl_baseline, parse_reference, portable_path, run_policy
from residual_mppi_gym.eval.rundir import RunDirMismatchError
from residual_mppi_gym.pipelines.train_rl_baseline import RLBaselineConfig, train_rl_baseline
from residual_mppi_gym.tasks import get_task

TINY = {"policy_kwargs": {"net_arch": [16, 16]}, "batch_size": 16, "learning_starts": 10, "buffer_size": 2_000}
STEPS = 30  # episode length of every evaluation here


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """A tiny Residual-SAC and Fulltask-SAC run on HalfCheetah, each with a checkpoint at 20 steps."""
    root = tmp_path_factory.mktemp("rl")
    out = {}
    for method in ("residual", "fulltask"):
        config = RLBaselineConfig(
            task="halfcheetah", method=method, total_steps=40, checkpoint_every=20, warmup_steps=10, eval_episodes=1,
            env_kwargs={"max_episode_steps": 20}, algo_kwargs=TINY,
            **({} if method == "residual" else {"ent_coef": "auto"}),
        )  # fmt: skip
        train_rl_baseline(config, root / method)
        out[method] = root / method
    return out


def _by_hand(folder, seeds, steps=None):
    policy, _ = load_rl_baseline(folder, steps=steps, trusted=True)
    task = get_task("halfcheetah")
    limited = dataclasses.replace(task, env_kwargs={**task.env_kwargs, "max_episode_steps": STEPS})  # the harness's max_steps
    return run_policy(limited, policy, seeds)


def test_harness_rows_match_the_policies_run_by_hand(runs, tmp_path):
    folders = {"residual-sac": str(runs["residual"]), "fulltask-sac": str(runs["fulltask"])}
    spec = EvalSpec("halfcheetah", max_steps=STEPS, rl_baselines=folders, trusted=True)
    outcome = evaluate(EvalConfig(spec, "prior,residual-sac,fulltask-sac", episodes=2, seed0=3), tmp_path / "run")
    assert not outcome.failed and len(outcome.ran) == 6
    episodes = load_episodes(tmp_path / "run")
    for method, folder in (("residual-sac", runs["residual"]), ("fulltask-sac", runs["fulltask"])):
        got = sorted((e["seed"], e["result"]["total"]) for e in episodes[method])
        want = [(seed, r.total) for seed, r in zip((3, 4), _by_hand(folder, [3, 4]), strict=True)]
        assert [seed for seed, _ in got] == [3, 4]
        assert [t for _, t in got] == pytest.approx([t for _, t in want])
    prior = sorted(e["result"]["total"] for e in episodes["prior"])
    assert not np.allclose(prior, sorted(t for _, t in want))  # a trained baseline is not the prior acting
    identity = json.loads((tmp_path / "run" / "run.json").read_text())["identity"]["rl_baselines"]
    assert set(identity) == {"residual-sac", "fulltask-sac"} and identity["fulltask-sac"]["steps"] is None
    assert identity["residual-sac"]["prior_sha256"] is not None and identity["fulltask-sac"]["prior_sha256"] is None
    assert "Residual-SAC" in (tmp_path / "run" / "results.md").read_text()


def test_a_checkpoint_is_another_run(runs, tmp_path):
    def spec(ref):
        return EvalSpec("halfcheetah", max_steps=STEPS, rl_baselines={"fulltask-sac": ref}, trusted=True)

    evaluate(EvalConfig(spec(f"{runs['fulltask']}@20"), "fulltask-sac", episodes=1), tmp_path / "run")
    (episode,) = load_episodes(tmp_path / "run")["fulltask-sac"]
    assert episode["result"]["total"] == pytest.approx(_by_hand(runs["fulltask"], [0], steps=20)[0].total)
    with pytest.raises(RunDirMismatchError, match="rl_baselines"):
        evaluate(EvalConfig(spec(str(runs["fulltask"])), "fulltask-sac", episodes=1), tmp_path / "run")


def test_baselines_join_a_run_one_at_a_time(runs, tmp_path):
    """Residual-SAC into a run, then Fulltask-SAC into it: the second adds itself, the first stays."""
    folders = {"residual-sac": str(runs["residual"]), "fulltask-sac": str(runs["fulltask"])}
    for method in ("residual-sac", "fulltask-sac"):
        spec = EvalSpec("halfcheetah", max_steps=STEPS, rl_baselines={method: folders[method]}, trusted=True)
        evaluate(EvalConfig(spec, method, episodes=1), tmp_path / "run", report=False)
    episodes = load_episodes(tmp_path / "run")
    assert sorted(episodes) == ["fulltask-sac", "residual-sac"]
    identity = json.loads((tmp_path / "run" / "run.json").read_text())["identity"]["rl_baselines"]
    assert set(identity) == {"residual-sac", "fulltask-sac"}
    assert identity["residual-sac"]["prior_sha256"] is not None and identity["fulltask-sac"]["prior_sha256"] is None


def test_refusals_say_what_was_expected(runs, tmp_path):
    with pytest.raises(ValueError, match=r"give its run folder \(--rl-baseline residual-sac=DIR\[@STEPS\]"):
        evaluate(EvalConfig(EvalSpec("halfcheetah", max_steps=STEPS), "residual-sac", episodes=1), tmp_path / "a")
    wrong = EvalSpec("halfcheetah", max_steps=STEPS, rl_baselines={"residual-sac": str(runs["fulltask"])}, trusted=True)
    with pytest.raises(ValueError, match=r"which trained 'fulltask-sac'.*expected a residual baseline"):
        evaluate(EvalConfig(wrong, "residual-sac", episodes=1), tmp_path / "b")
    untrusted = EvalSpec("halfcheetah", max_steps=STEPS, rl_baselines={"residual-sac": str(runs["residual"])})
    with pytest.raises(UntrustedFileError, match="trusted=True"):
        evaluate(EvalConfig(untrusted, "residual-sac", episodes=1), tmp_path / "c")
    with pytest.raises(ValueError, match="'greedy' is not a trained baseline"):
        EvalSpec("halfcheetah", rl_baselines={"greedy": "x"})
    with pytest.raises(ValueError, match="STEPS a positive integer"):
        parse_reference("runs/x@latest")
    assert parse_reference("runs/x@200000") == ("runs/x", 200_000) and parse_reference("runs/x") == ("runs/x", None)


def test_cli_reads_rl_baseline_folders(runs, tmp_path, capsys):
    out = tmp_path / "cli"
    args = ["evaluate", "--task", "halfcheetah", "--methods", "fulltask-sac", "--episodes", "1", "--max-steps", str(STEPS)]
    args += ["--out", str(out), "--no-progress", "--rl-baseline", f"fulltask-sac={runs['fulltask']}@20"]
    assert cli(args) == 2 and "trusted" in capsys.readouterr().err
    assert cli([*args, "--trusted"]) == 0
    assert "Fulltask-SAC" in capsys.readouterr().out
    assert cli([*args[:-2], "--rl-baseline", "fulltask-sac", "--trusted"]) == 2
    assert "expects METHOD=DIR[@STEPS]" in capsys.readouterr().err


def test_a_baseline_folder_inside_the_working_directory_is_recorded_relative(tmp_path, monkeypatch):
    """A committed run directory names results/rl_baselines/... so that a clone elsewhere asks for the same folder."""
    inside, outside = tmp_path / "repo" / "results" / "rl", tmp_path / "elsewhere"
    inside.mkdir(parents=True)
    outside.mkdir()
    monkeypatch.chdir(tmp_path / "repo")
    assert portable_path(inside) == "results/rl" and portable_path("results/rl/") == "results/rl"
    assert portable_path(outside) == str(outside.resolve()) and portable_path("../elsewhere") == str(outside.resolve())


def test_a_longer_run_is_its_own_row_beside_the_paper_4m_row(runs, tmp_path):
    """``residual-sac-long``: a second Residual-SAC row (another run or checkpoint) in the same run directory."""
    folders = {"residual-sac": f"{runs['residual']}@20", "residual-sac-long": str(runs["residual"])}
    spec = EvalSpec("halfcheetah", max_steps=STEPS, rl_baselines=folders, trusted=True)
    assert not evaluate(EvalConfig(spec, "residual-sac,residual-sac-long", episodes=1), tmp_path / "run").failed
    episodes = load_episodes(tmp_path / "run")
    assert episodes["residual-sac"][0]["result"]["total"] == pytest.approx(_by_hand(runs["residual"], [0], steps=20)[0].total)
    assert episodes["residual-sac-long"][0]["result"]["total"] == pytest.approx(_by_hand(runs["residual"], [0])[0].total)
    table = (tmp_path / "run" / "results.md").read_text()
    assert "| Residual-SAC (long) | 2184.5 ± 29.7 |" in table  # the paper's Residual-SAC (4M), HalfCheetah
    wrong = EvalSpec("halfcheetah", max_steps=STEPS, rl_baselines={"residual-sac-long": str(runs["fulltask"])}, trusted=True)
    with pytest.raises(ValueError, match="expected a residual baseline"):
        evaluate(EvalConfig(wrong, "residual-sac-long", episodes=1), tmp_path / "b")
