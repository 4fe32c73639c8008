"""The code blocks of the README and docs run, each file's blocks in order in one namespace."""

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]


def python_blocks(path: Path) -> list[str]:
    return re.findall(r"```python\n(.*?)```", path.read_text(), flags=re.S)


@pytest.mark.parametrize("page", [p for p in PAGES if python_blocks(p)], ids=lambda p: p.name)
def test_code_blocks_run(page, capsys):
    namespace: dict = {"__name__": f"docs_{page.stem}"}
    for i, block in enumerate(python_blocks(page)):
        try:
            exec(compile(block, f"{page.name}[block {i}]", "exec"), namespace)
        except Exception as exc:  # pragma: no cover - the message is the point
            raise AssertionError(f"{page.name} block {i} failed: {exc!r}\n{block}") from exc


def test_examples_run():
    import runpy

    runpy.run_path(str(ROOT / "examples" / "pendulum_customize.py"), run_name="__main__")


def test_the_paper_k_script_runs_each_task_at_the_papers_k(monkeypatch):
    """examples/table1_paper_k.sh: each `evaluate` line parses, runs the task preset's K and T, into <task>-K<K>."""
    import shlex

    import residual_mppi_gym.eval.harness as harness
    from residual_mppi_gym.cli import main as cli
    from residual_mppi_gym.tasks import get_task

    paper_k = {"halfcheetah": (10_000, 2), "swimmer": (5_000, 5), "ant": (5_000, 5), "hopper": (10_000, 8)}
    asked = []

    def record(config, out, **_):
        asked.append((config, Path(out)))
        raise KeyboardInterrupt  # stop before any episode runs (the CLI answers 130)

    monkeypatch.setattr(harness, "evaluate", record)
    script = (ROOT / "examples" / "table1_paper_k.sh").read_text()
    methods = re.search(r"^methods=(\S+)$", script, flags=re.M).group(1)
    common = re.search(r'^common="(.*)"$', script, flags=re.M).group(1).replace("$methods", methods)
    lines = [line.split("#")[0] for line in script.splitlines() if line.startswith("residual-mppi evaluate")]
    assert len(lines) == 4
    for line in lines:
        argv = shlex.split(line.replace("$common", common))[1:]
        assert cli(argv) == 130
    for config, out in asked:
        task = get_task(config.spec.task)
        assert config.spec.samples is None and config.spec.horizon is None  # the preset's K and T
        assert (task.config.samples, task.config.horizon) == paper_k[task.name]
        assert out == Path("results/table1") / f"{task.name}-K{task.config.samples}"
        assert config.episodes == 20 and set(config.methods) == set(methods.split(","))
    assert sorted(c.spec.task for c, _ in asked) == sorted(paper_k)


def test_the_hopper_falls_figure_reads_the_committed_falls(tmp_path, monkeypatch):
    """examples/hopper_falls_figure.py on the committed Hopper run: the falls it plots end where the report says."""
    import argparse
    import runpy
    import sys

    run = ROOT / "results" / "table1" / "hopper-K10000"
    script = runpy.run_path(str(ROOT / "examples" / "hopper_falls_figure.py"))
    assert len(script["trace"](run, "residual", 6)["z"]) == 388  # "Episodes that ended early": 6 (388)
    assert len(script["trace"](run, "prior", 6)["z"]) == 1000
    with pytest.raises(FileNotFoundError, match=r"no residual episode for seed 99"):
        script["trace"](run, "residual", 99)
    assert script["fallen_episode"]("residual-fewshot:14") == ("residual-fewshot", 14)
    with pytest.raises(argparse.ArgumentTypeError, match=r"expected METHOD:SEED \(e.g. residual:6\), got 'residual'"):
        script["fallen_episode"]("residual")
    out = tmp_path / "falls.png"
    argv = ["hopper_falls_figure.py", str(run), "--falls", "residual:6", "greedy:6", "--out", str(out)]
    monkeypatch.setattr(sys, "argv", argv)
    runpy.run_path(str(ROOT / "examples" / "hopper_falls_figure.py"), run_name="__main__")
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_replanning_from_a_state_reports_the_fall_that_must_come_and_none_where_it_need_not(capsys):
    """examples/hopper_fewshot_falls.py's ``replan``: from a reset state no planner falls in 3 steps; from one leaning
    at pitch 0.199 and tipping at 5 rad/s (past 0.2 within one 0.008 s step, whatever the action) every one falls at once."""
    import runpy

    script = runpy.run_path(str(ROOT / "examples" / "hopper_fewshot_falls.py"))
    states = _upright_and_tipping()
    run = ROOT / "results" / "table1" / "hopper-K10000"
    kwargs = {"methods": ["residual", "residual-sim"], "planner_seeds": [0], "steps": 3, "samples": 16}
    script["replan"](run, states, starts=[0, 1], **kwargs)
    lines = capsys.readouterr().out.splitlines()
    assert [line.split(" (")[0] for line in lines] == [
        "from step 0, residual, planner seed 0: no fall in 3 steps",
        "from step 0, residual-sim, planner seed 0: no fall in 3 steps",
        "from step 1, residual, planner seed 0: falls at step 2",
        "from step 1, residual-sim, planner seed 0: falls at step 2",
    ]
    with pytest.raises(ValueError, match=r"--replan 2: the replayed episode has states 0..1"):
        script["replan"](run, states, starts=[2], **kwargs)


def _upright_and_tipping():
    """Two Hopper observations: the reset's, and one leaning at pitch 0.199 and tipping at 5 rad/s (falls at once)."""
    import numpy as np

    from residual_mppi_gym.tasks import get_task

    env = get_task("hopper").make_env()
    upright, _ = env.reset(seed=0)
    env.close()
    tipping = np.array(upright, dtype=np.float64)
    tipping[1], tipping[7] = 0.199, 5.0  # obs[1] = torso pitch qpos[2], obs[7] = its velocity qvel[2]
    return np.stack([upright, tipping])


def test_do_no_harm_replan_goes_on_from_each_state_with_the_planner_and_with_the_prior_alone():
    """examples/do_no_harm_replan.py's ``replan`` and ``prior_alone`` (K=16, a few steps): from the reset state nothing
    falls; from the tipping one the planner falls at once, whatever its variant, and so does the prior alone."""
    import runpy

    script = runpy.run_path(str(ROOT / "examples" / "do_no_harm_replan.py"))
    states = _upright_and_tipping()
    assert script["parse_variant"]("valued:value_weight=0.1,termination=stop,samples=16") == (
        "valued",
        {"value_weight": 0.1, "termination": "stop", "samples": 16},
    )
    stop = {"samples": 16, "value_weight": 0.1, "termination": "stop"}
    assert script["replan"]("hopper", states, 0, 3, "residual", {"samples": 16}, 0).startswith(
        "from step 0, residual, planner seed 0: no fall in 3 steps, mean z "
    )
    assert script["replan"]("hopper", states, 1, 3, "valued", stop, 0).startswith(
        "from step 1, valued, planner seed 0: falls at step 2, mean z "
    )
    assert script["prior_alone"]("hopper", states, 0, 5).startswith("from step 0, the prior alone: no fall in 5 steps (")
    assert script["prior_alone"]("hopper", states, 1, 5).startswith("from step 1, the prior alone: falls at step 2 (")


def test_probing_the_plans_near_a_fall_rolls_them_through_the_simulator(capsys):
    """examples/hopper_fewshot_falls.py's ``probe`` (8 sequences, two states): every state gets a line per model and
    the simulator ranks by its own add-on (correlation 1); from the tipping state every sequence falls."""
    import runpy

    import numpy as np

    from residual_mppi_gym.tasks import get_task

    script = runpy.run_path(str(ROOT / "examples" / "hopper_fewshot_falls.py"))
    upright, tipping = _upright_and_tipping()
    states = np.stack([tipping, *[upright] * 9])  # a probe needs a horizon (8) of states after the first
    actions = np.zeros((len(states), 3))
    script["probe"](states, actions, {"zero-shot": get_task("hopper").dynamics()}, samples=8, first=0, every=2)
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].startswith("step 0 (100.0% of the samples fall): simulator: best-10 min pitch")
    assert lines[1].startswith("step 2 (0.0% of the samples fall)")
    assert "zero-shot over 2 states" in lines[2] and lines[3].endswith("add-on corr 1.000")


def rendered_objects(page: Path) -> list[object]:
    """The objects a docs/api page renders: each `::: path` target, or the members its `options:` block lists,
    or (a module with neither) the module's `__all__`."""
    import importlib

    import yaml

    rendered: list[object] = []
    for path, block in re.findall(r"^::: ([\w.]+)\n((?:    .*\n|\n)*)", page.read_text(), flags=re.M):
        options = (yaml.safe_load(block) or {}).get("options", {}) if block.strip() else {}
        try:
            target = importlib.import_module(path)
        except ModuleNotFoundError:
            module, _, name = path.rpartition(".")
            rendered.append(getattr(importlib.import_module(module), name))
            continue
        members = options.get("members", getattr(target, "__all__", []))
        rendered.extend(getattr(target, name) for name in (members or []))
    return rendered


def test_every_public_name_of_the_package_is_in_the_api_reference():
    """Each name of ``residual_mppi_gym.__all__`` is rendered by a docs/api page (a `:::` block or its members),
    so the reference cannot silently miss one."""
    import residual_mppi_gym

    rendered = [obj for page in sorted((ROOT / "docs" / "api").glob("*.md")) for obj in rendered_objects(page)]
    missing = [name for name in residual_mppi_gym.__all__ if not any(getattr(residual_mppi_gym, name) is obj for obj in rendered)]
    assert not missing, f"docs/api renders no page for {missing}: add a `::: residual_mppi_gym.<module>.<name>` block"
