"""Bad command lines, every command: exit status 2, one error line naming the argument, never a traceback.

One subprocess runs the whole table (each Python start imports torch): a driver calls
``residual_mppi_gym.cli.main(argv)`` for each line in turn and records its exit status and
stderr; an exception escaping ``main`` is recorded with its traceback, a failure.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from residual_mppi_gym.utils.cli_args import MAX_SEED

DRIVER = r"""
import contextlib, io, json, sys, traceback
import warnings
warnings.simplefilter("ignore")
from residual_mppi_gym.cli import main

results = []
for argv in json.loads(sys.stdin.read()):
    err, out = io.StringIO(), io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(out):
        try:
            code = main(argv)
        except SystemExit as exc:
            code = exc.code
        except BaseException:
            code = "escaped"
            traceback.print_exc(file=err)
    results.append({"code": code, "stderr": err.getvalue()})
sys.__stdout__.write("RESULTS " + json.dumps(results) + "\n")
"""

HUGE = str(2**70)
EVAL = ["evaluate", "--task", "halfcheetah", "--methods", "prior", "--max-steps", "5", "--samples", "32", "--no-progress"]
LEARN = ["learn-dynamics", "--env-id", "Pendulum-v1", "--prior", "pendulum_sac", "--steps", "10"]
TUNE = ["tune", "--task", "pendulum", "--no-progress"]


def table(tmp: Path) -> list[tuple[list[str], str]]:
    """``(argv, what the error must name)`` of each bad command line."""
    afile = tmp / "afile"
    afile.write_text("not a folder")
    folder = tmp / "folder"
    folder.mkdir(exist_ok=True)
    out = str(tmp / "out")
    f, d = str(afile), str(folder)
    return [
        # demo
        (["demo", "--episodes", "0"], "--episodes"),
        (["demo", "--samples", "-5"], "--samples"),
        (["demo", "--samples", str(10**12)], "--samples"),
        (["demo", "--seed0", HUGE], "--seed0"),
        (["demo", "--threads", "0"], "--threads"),
        (["demo", "--task", "nosuch"], "--task"),
        (["demo", "--horizon", "1.5"], "--horizon"),
        (["demo", "--max-steps", "nan"], "--max-steps"),
        (["demo", "--samples", "16777216", "--horizon", "10000"], "--samples/--horizon"),
        (["demo", "--video", f], "--video"),
        # evaluate
        ([*EVAL, "--env-kwargs", '{"nosuch": 1}', "--out", out], "--env-kwargs"),
        ([*EVAL, "--env-kwargs", "{bad", "--out", out], "--env-kwargs"),
        ([*EVAL, "--env-kwargs", "[1, 2]", "--out", out], "--env-kwargs"),
        ([*EVAL, "--out", f], "--out"),
        ([*EVAL, "--out", f + "/sub"], "--out"),
        ([*EVAL, "--seed0", HUGE, "--out", out], "--seed0"),
        ([*EVAL, "--seed0", str(MAX_SEED), "--episodes", "2", "--out", out], "--seed0"),
        ([*EVAL, "--samples", str(10**12), "--out", out], "--samples"),
        ([*EVAL, "--samples", "16777216", "--horizon", "10000", "--out", out], "--samples/--horizon"),
        ([*EVAL, "--episodes", str(10**9), "--out", out], "--episodes"),
        ([*EVAL, "--episodes", "-1", "--out", out], "--episodes"),
        ([*EVAL, "--threads", "0", "--out", out], "--threads"),
        ([*EVAL, "--temperature", "nan", "--out", out], "--temperature"),
        ([*EVAL, "--noise-std", "inf", "--out", out], "--noise-std"),
        ([*EVAL, "--prior-weight", "-1", "--out", out], "--prior-weight"),
        ([*EVAL, "--workers", "-1", "--out", out], "--workers"),
        ([*EVAL, "--max-steps", "0", "--out", out], "--max-steps"),
        ([*EVAL, "--fewshot-episodes", "0", "--out", out], "--fewshot-episodes"),
        ([*EVAL[:-1], "--methods", "prior,nosuch", "--out", out], "--methods"),
        (["evaluate", "--task", "nosuch", "--out", out], "--task"),
        ([*EVAL, "--tensorboard", f, "--out", out], "--tensorboard"),
        ([*EVAL, "--env-kwargs", '{"forward_reward_weight": "x"}', "--out", out], "--env-kwargs"),
        ([*EVAL, "--env-kwargs", '{"max_episode_steps": 3}', "--out", out], "--env-kwargs"),
        ([*EVAL, "--rl-baseline", "residual-sac=" + str(tmp / "missing"), "--out", out], "--rl-baseline"),
        ([*EVAL, "--rl-baseline", "nosuch=" + d, "--out", out], "--rl-baseline"),
        # report, pattern
        (["report", str(tmp / "missing")], "DIR"),
        (["report", f], "DIR"),
        (["pattern", str(tmp / "missing")], "DIR"),
        (["pattern", d, f], "DIR"),
        # ablate
        (["ablate", "--task", "halfcheetah", "--axis", "samples", "--values", "0", "--out", out], "--values"),
        (["ablate", "--task", "halfcheetah", "--axis", "temperature", "--values", "nan", "--out", out], "--values"),
        (["ablate", "--task", "halfcheetah", "--axis", "horizon", "--values", "1e9", "--out", out], "--values"),
        (["ablate", "--task", "halfcheetah", "--axis", "horizon", "--values", "2", "--episodes", "0"], "--episodes"),
        (["ablate", "--task", "nosuch", "--axis", "horizon", "--values", "2", "--out", out], "--task"),
        (["ablate", "--task", "halfcheetah", "--axis", "horizon", "--values", "2", "--methods", "x"], "--methods"),
        (["ablate", "--task", "halfcheetah", "--axis", "horizon", "--values", "2", "--out", f], "--out"),
        # train-prior
        (["train-prior", "--env-id", "NoSuchEnv-v0", "--out", out], "--env-id"),
        (["train-prior", "--env-id", "no_such_module:Pendulum-v1", "--out", out], "--env-id"),
        (["train-prior", "--env-id", "Pendulum-v1", "--steps", "0", "--out", out], "--steps"),
        (["train-prior", "--env-id", "Pendulum-v1", "--env-kwargs", '{"nosuch": 1}', "--out", out], "--env-kwargs"),
        (["train-prior", "--env-id", "Pendulum-v1", "--algo-kwargs", '{"nosuch": 1}', "--out", out], "--algo-kwargs"),
        (["train-prior", "--env-id", "Pendulum-v1", "--out", f], "--out"),
        (["train-prior", "--env-id", "Pendulum-v1", "--seed", HUGE, "--out", out], "--seed"),
        (["train-prior", "--env-id", "Pendulum-v1", "--tilt-penalty", "nan", "--out", out], "--tilt-penalty"),
        (["train-prior", "--task", "nosuch", "--out", out], "--task"),
        (["train-prior", "--env-id", "Pendulum-v1", "--n-envs", "0", "--out", out], "--n-envs"),
        (["train-prior", "--env-id", "Pendulum-v1", "--flip-up-z", "1", "--out", out], "--flip-up-z"),
        (["train-prior", "--env-id", "Pendulum-v1", "--refill-steps", "-1", "--out", out], "--refill-steps"),
        (
            [
                "train-prior",
                "--env-id",
                "Pendulum-v1",
                "--steps",
                "10",
                "--init-from",
                str(tmp / "missing"),
                "--trusted",
                "--out",
                out,
            ],
            "--init-from",
        ),
        # learn-dynamics
        (["learn-dynamics", "--env-id", "NoSuchEnv-v0", "--prior", "pendulum_sac", "--steps", "10", "--out", out], "--env-id"),
        (["learn-dynamics", "--env-id", "no_mod:X-v0", "--prior", "pendulum_sac", "--steps", "40", "--out", out], "--env-id"),
        (["run", out], "bundle"),
        ([*LEARN, "--env-kwargs", '{"nosuch": 1}', "--out", out], "--env-kwargs"),
        ([*LEARN[:-1], "0", "--out", out], "--steps"),
        ([*LEARN[:-1], str(10**12), "--out", out], "--steps"),
        ([*LEARN, "--held-out", "1.5", "--out", out], "--held-out"),
        ([*LEARN, "--noise", "nan", "--out", out], "--noise"),
        ([*LEARN, "--lr", "nan", "--out", out], "--lr"),
        ([*LEARN, "--hidden", "0", "--out", out], "--hidden"),
        ([*LEARN, "--torch-threads", "0", "--out", out], "--torch-threads"),
        ([*LEARN, "--out", f], "--out"),
        ([*LEARN, "--episode-steps", "0", "--out", out], "--episode-steps"),
        ([*LEARN, "--addon", "nosuch", "--out", out], "--addon"),
        ([*LEARN, "--addon", "json:loads", "--out", out], "--trusted"),  # an unregistered MODULE:NAME runs its module
        ([*LEARN, "--addon", "json:nosuch", "--trusted", "--out", out], "--addon"),
        # tune
        ([*TUNE, "--trials", "0"], "--trials"),
        ([*TUNE, "--seeds", "0-10000000000"], "--seeds"),
        ([*TUNE, "--seeds", "x"], "--seeds"),
        ([*TUNE, "--budget-ms", "0"], "--budget-ms"),
        ([*TUNE, "--noise-std-range", "1,0"], "--noise-std-range"),
        ([*TUNE, "--samples", "0,5"], "--samples"),
        ([*TUNE, "--episode-steps", "inf"], "--episode-steps"),
        ([*TUNE, "--threads", "0"], "--threads"),
        ([*TUNE, "--holdout-seeds", "x"], "--holdout-seeds"),
        ([*TUNE, "--loglik-weight", "-1"], "--loglik-weight"),
        ([*TUNE, "--base", "MPPIConfig(samples=0)"], "--base"),
        ([*TUNE, "--base-samples", "16777216", "--storage", "sqlite:///" + str(tmp / "t.db")], "--base/--base-samples"),
        ([*TUNE, "--storage", "notaurl"], "--storage"),
        ([*TUNE, "--auto-ranges", "--temperature-range", "1,2"], "--auto-ranges"),
        ([*TUNE, "--storage", "sqlite:///" + f + "/t.db"], "--storage"),
        (["tune", "--task", "nosuch"], "--task"),
        # run
        (["run", str(tmp / "missing")], "BUNDLE"),
        (["run", f], "BUNDLE"),
        (["run", d, "--episodes", "0"], "--episodes"),
        (["run", d, "--seed0", "-1"], "--seed0"),
        # no such command
        (["nosuch"], "nosuch"),
    ]


def run_table(lines: list[list[str]], cwd: Path) -> list[dict]:
    env = {**os.environ, "RESIDUAL_MPPI_DEBUG": "0", "COLUMNS": "200"}
    done = subprocess.run(
        [sys.executable, "-c", DRIVER], input=json.dumps(lines), capture_output=True, text=True, cwd=cwd, env=env, timeout=300
    )
    found = [line for line in done.stdout.splitlines() if line.startswith("RESULTS ")]
    assert found, f"the driver failed:\n{done.stdout[-3000:]}\n{done.stderr[-3000:]}"
    return json.loads(found[-1].removeprefix("RESULTS "))


def error_lines(stderr: str) -> list[str]:
    """The lines of ``stderr`` that are not argparse's usage (its first line and indented continuations)."""
    lines = stderr.splitlines()
    usage = bool(lines) and lines[0].startswith("usage:")
    kept = []
    for line in lines:
        if usage and (line.startswith("usage:") or line.startswith(" ")):
            continue
        usage = False
        kept.append(line)
    return kept


def test_every_bad_command_line_exits_2_with_one_line_naming_the_argument(tmp_path):
    rows = table(tmp_path)
    assert len(rows) >= 30
    results = run_table([argv for argv, _ in rows], tmp_path)
    problems = []
    for (argv, name), result in zip(rows, results):
        code, stderr = result["code"], result["stderr"]
        lines = error_lines(stderr)
        if argv == ["nosuch"]:  # the top-level usage follows the one error line
            lines = lines[:1]
        if code != 2 or "Traceback" in stderr or len(lines) != 1 or name not in lines[0]:
            problems.append(f"{argv}: exit {code!r}, stderr:\n{stderr}")
    assert not problems, "\n\n".join(problems)


def test_the_memory_refusal_states_the_estimate_and_what_is_available(tmp_path):
    (result,) = run_table([["demo", "--samples", "16777216", "--horizon", "10000"]], tmp_path)
    assert result["code"] == 2
    assert "planning needs about" in result["stderr"] and "available" in result["stderr"]


@pytest.mark.skipif(os.name != "posix" or os.geteuid() == 0, reason="root writes anywhere")
def test_an_unwritable_out_folder_is_refused_before_the_work(tmp_path):
    locked = tmp_path / "locked"
    locked.mkdir()
    locked.chmod(0o500)
    try:
        rows = [[*EVAL, "--out", str(locked / "run")], ["train-prior", "--env-id", "Pendulum-v1", "--out", str(locked / "p")]]
        for result in run_table(rows, tmp_path):
            assert result["code"] == 2 and "--out" in result["stderr"] and "Traceback" not in result["stderr"]
    finally:
        locked.chmod(0o700)


def test_debug_lets_the_traceback_through(tmp_path):
    env = {**os.environ, "RESIDUAL_MPPI_DEBUG": "1"}
    code = "from residual_mppi_gym.cli import main; main(['report', '/nonexistent/run'])"
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, cwd=tmp_path, timeout=120)
    assert done.returncode != 0 and "Traceback" in done.stderr


def test_every_numeric_option_of_every_command_has_a_bounded_type():
    from residual_mppi_gym.cli.learn import build_parser

    parser = build_parser()
    plain = [a.dest for a in parser._actions if a.type in (int, float)]
    assert plain == []


def test_the_command_modules_type_no_option_as_a_bare_int_or_float():
    import residual_mppi_gym.cli as cli

    source = "".join(path.read_text() for path in sorted(Path(cli.__file__).parent.glob("*.py")))  # the cli package
    assert re.search(r"type=(int|float)\b", source) is None


def test_trust_errors_on_the_command_line_name_the_flag(tmp_path, capsys):
    """A library says ``trusted=True``; the command line says ``--trusted`` (issue 41)."""
    import json

    from residual_mppi_gym import MPPIConfig, ResidualMPPIPolicy
    from residual_mppi_gym.assets import load_prior
    from residual_mppi_gym.bundle import CodeRef, CustomizationBundle
    from residual_mppi_gym.cli import main
    from residual_mppi_gym.dynamics import PendulumDynamics
    from residual_mppi_gym.rewards.pendulum import torque_penalty

    config = MPPIConfig(horizon=2, samples=8, noise_std=0.5, temperature=1.0, prior_weight=0.5, seed=0)
    policy = ResidualMPPIPolicy(load_prior("pendulum_sac"), torque_penalty(1.0), PendulumDynamics(), config=config)
    bundle = CustomizationBundle(policy, "Pendulum-v1", CodeRef("json:loads"))
    folder = bundle.save(tmp_path / "b")
    assert main(["run", str(folder), "--episodes", "1"]) == 2
    err = capsys.readouterr().err
    assert "--trusted" in err and "trusted=True" not in err and len(err.strip().splitlines()) == 1
    assert json.loads((folder / "bundle.json").read_text())["addon_reward"]["target"] == "json:loads"


MODULE_LINES = [
    ("residual_mppi_gym.pipelines.build_dynamics", ["--task", "nosuch", "--out", "OUT/a"]),
    ("residual_mppi_gym.pipelines.build_dynamics", ["--task", "swimmer", "--steps", "-5", "--out", "OUT/b"]),
    ("residual_mppi_gym.pipelines.imitation", ["--expert", "nosuch", "--env-id", "Pendulum-v1", "--out", "OUT/c"]),
    ("residual_mppi_gym.pipelines.train_rl_baseline", ["--task", "nosuch", "--out", "OUT/d"]),
    ("residual_mppi_gym.pipelines.train_prior", ["--env-id", "NoSuchEnv-v0", "--out", "OUT/e"]),
    ("residual_mppi_gym.cli", ["learn-dynamics", "--env-id", "Pendulum-v1", "--prior", "x", "--steps", "40", "--out", "OUT"]),
    ("residual_mppi_gym.eval.rl_baselines", ["OUT/nowhere"]),
    ("residual_mppi_gym.eval.pattern", ["OUT/nowhere"]),
]

MODULE_DRIVER = r"""
import io, json, runpy, sys, traceback, warnings
warnings.simplefilter("ignore")
out = []
for module, argv in json.loads(sys.argv[1]):
    sys.argv = [module, *argv]
    err = io.StringIO()
    old, sys.stderr = sys.stderr, err
    try:
        runpy.run_module(module, run_name="__main__", alter_sys=True)
        code = 0
    except SystemExit as exc:
        code = exc.code if isinstance(exc.code, int) else 1
    except BaseException:
        code = "escaped"
        err.write(traceback.format_exc())
    finally:
        sys.stderr = old
    out.append([module, code, err.getvalue()])
print(json.dumps(out))
"""


def test_every_python_m_entry_point_reports_bad_input_in_one_line(tmp_path):
    """The pipelines' ``python -m`` commands (their manifests' ``reproduce``) exit 2 with one error line too."""
    import json
    import subprocess
    import sys

    lines = [(module, [a.replace("OUT", str(tmp_path)) for a in argv]) for module, argv in MODULE_LINES]
    done = subprocess.run([sys.executable, "-c", MODULE_DRIVER, json.dumps(lines)], capture_output=True, text=True, timeout=300)
    results = json.loads(done.stdout.strip().splitlines()[-1])
    for (module, code, err), (_, argv) in zip(results, lines, strict=True):
        errors = [line for line in err.strip().splitlines() if "error:" in line]
        assert code == 2 and "Traceback" not in err and len(errors) == 1, (module, argv, code, err)


def test_the_moved_learn_dynamics_module_entry_says_where_it_went():
    """``python -m residual_mppi_gym.pipelines.learn_dynamics`` (moved to the CLI) fails with the new command, not silently."""
    import subprocess
    import sys

    done = subprocess.run([sys.executable, "-m", "residual_mppi_gym.pipelines.learn_dynamics"], capture_output=True, text=True)
    assert done.returncode == 1 and "use residual-mppi learn-dynamics" in done.stderr
