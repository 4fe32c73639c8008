"""The Table 1 harness end to end on a tiny budget: episodes, resume, refusal, report, Ray, few-shot."""

import json
import os

import numpy as np
import pytest

from residual_mppi_gym.cli import main as cli_main
from residual_mppi_gym.eval import jobs
from residual_mppi_gym.eval.harness import EvalConfig, RunDirMismatchError, episode_path, evaluate, read_episode
from residual_mppi_gym.eval.jobs import EvalSpec, FewShotConfig, episode_job
from residual_mppi_gym.eval.methods import METHODS, build_env, parse_methods, planner_config
from residual_mppi_gym.tasks import TASKS, get_task

TINY = ["--task", "halfcheetah", "--max-steps", "5", "--samples", "32", "--episodes", "2", "--no-progress"]
TINY_SPEC = EvalSpec("halfcheetah", samples=32, max_steps=5)


def mtimes(out):
    return {p: p.stat().st_mtime_ns for p in sorted((out / "episodes").rglob("*.json"))}


def results(out):
    """Every episode's result but its wall-clock planning time."""
    found = {}
    for path in sorted((out / "episodes").rglob("*.json")):
        result = json.loads(path.read_text())["result"]
        found[path.relative_to(out)] = {k: v for k, v in result.items() if k != "planning_ms"}
    return found


def test_ray_run_writes_everything_and_a_rerun_resumes(tmp_path, capsys):
    ray_dir, serial_dir = tmp_path / "ray", tmp_path / "serial"
    assert cli_main(["evaluate", *TINY, "--methods", "prior,residual", "--workers", "2", "--out", str(ray_dir)]) == 0
    out = capsys.readouterr().out
    assert "episodes run now: 4, already there: 0" in out and "| Residual-MPPI | 2 |" in out
    for method in ("prior", "residual"):
        for seed in (0, 1):
            record = read_episode(episode_path(ray_dir, method, seed), method, seed)
            assert record is not None and record["result"]["steps"] == 5
            assert len(record["trace"]["hind_leg_angle"]) == 5  # the task's per-step trace
    assert read_episode(episode_path(ray_dir, "residual", 0))["result"]["planning_ms"] > 0
    summary = json.loads((ray_dir / "results.json").read_text())
    assert summary["identity"]["samples"] == 32 and summary["identity"]["dynamics"] == "learned"
    assert [summary["methods"][m]["n"] for m in ("prior", "residual")] == [2, 2]
    table = (ray_dir / "results.md").read_text()
    assert "| Policy | n | Total | Basic | \\|θ\\| | Add-on | ms/step |" in table
    assert "## The paper's Table 1" in table and "1936.2 ± 109.3" in table  # the paper's Residual-MPPI row beside
    totals = {
        m: [read_episode(episode_path(ray_dir, m, seed), m, seed)["result"]["total"] for seed in (0, 1)]
        for m in ("prior", "residual")
    }
    diffs = [r - p for r, p in zip(totals["residual"], totals["prior"])]
    paired = summary["paired_vs_prior"]["residual"]
    assert paired["n"] == 2 and paired["mean"] == pytest.approx(sum(diffs) / 2)
    assert paired["se"] == pytest.approx(abs(diffs[0] - diffs[1]) / 2)  # std(ddof=1)/√2 of two values
    assert "## Paired differences against the prior" in table and f"| Residual-MPPI | 2 | {sum(diffs) / 2:+.1f} |" in table
    for figure in ("trace.png", "rewards.png"):
        assert (ray_dir / figure).read_bytes()[:4] == b"\x89PNG"

    before = mtimes(ray_dir)
    assert cli_main(["evaluate", *TINY, "--methods", "prior,residual", "--workers", "0", "--out", str(ray_dir)]) == 0
    assert "episodes run now: 0, already there: 4" in capsys.readouterr().out
    assert mtimes(ray_dir) == before

    # An episode is a function of (method, seed) alone: in-process gives what Ray workers gave.
    assert cli_main(["evaluate", *TINY, "--methods", "prior,residual", "--out", str(serial_dir)]) == 0
    assert results(serial_dir) == results(ray_dir)


def test_an_interrupted_run_loses_only_unfinished_episodes(tmp_path):
    config = EvalConfig(TINY_SPEC, ("prior", "full", "residual-sim"), episodes=2)
    first = evaluate(config, tmp_path, progress=False)
    assert len(first.ran) == 6 and not first.failed
    episode_path(tmp_path, "full", 1).unlink()  # never finished
    episode_path(tmp_path, "prior", 0).write_text('{"method": "prior", "seed": 0, "res')  # cut off mid-write
    kept = {p: t for p, t in mtimes(tmp_path).items() if p.parent.name == "residual-sim"}
    second = evaluate(config, tmp_path, progress=False)
    assert sorted(second.ran) == [("full", 1), ("prior", 0)] and len(second.skipped) == 4
    assert {p: t for p, t in mtimes(tmp_path).items() if p.parent.name == "residual-sim"} == kept
    assert read_episode(episode_path(tmp_path, "prior", 0), "prior", 0) is not None
    more = evaluate(EvalConfig(TINY_SPEC, ("prior",), episodes=3), tmp_path, progress=False)  # more seeds: only the new one
    assert more.ran == [("prior", 2)] and more.summary["prior"]["n"] == 3


def test_a_failing_episode_is_reported_and_the_others_kept(tmp_path, capsys, monkeypatch):
    real = jobs.episode_job

    def flaky(spec, method, seed, *args, **kwargs):
        if seed == 1:
            raise RuntimeError("worker lost")
        return real(spec, method, seed, *args, **kwargs)

    monkeypatch.setattr(jobs, "episode_job", flaky)
    assert cli_main(["evaluate", *TINY, "--methods", "prior", "--out", str(tmp_path)]) == 1
    captured = capsys.readouterr()
    assert (
        "episodes run now: 1," in captured.out
        and "jobs failed: 1" in captured.err
        and "RuntimeError: worker lost" in captured.err
    )
    assert episode_path(tmp_path, "prior", 0).exists() and not episode_path(tmp_path, "prior", 1).exists()
    monkeypatch.setattr(jobs, "episode_job", real)
    assert evaluate(EvalConfig(TINY_SPEC, ("prior",), episodes=2), tmp_path, progress=False).ran == [("prior", 1)]


def test_a_dir_made_with_another_configuration_is_refused(tmp_path, capsys):
    assert cli_main(["evaluate", *TINY, "--methods", "prior", "--out", str(tmp_path)]) == 0
    capsys.readouterr()
    other = ["--task", "halfcheetah", "--max-steps", "6", "--samples", "64", "--episodes", "2", "--no-progress"]
    assert cli_main(["evaluate", *other, "--methods", "prior", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "was made with another configuration" in err
    assert "samples: run dir has 32, this run asks for 64" in err and "max_steps: run dir has 5, this run asks for 6" in err
    with pytest.raises(RunDirMismatchError, match="dynamics: run dir has 'learned', this run asks for 'simulator'"):
        evaluate(EvalConfig(EvalSpec("halfcheetah", samples=32, max_steps=5, dynamics="simulator"), ("prior",), 2), tmp_path)
    # an entry the first run did not use is filled in, not refused
    evaluate(EvalConfig(TINY_SPEC, ("residual",), episodes=1), tmp_path, progress=False, report=False)
    assert json.loads((tmp_path / "run.json").read_text())["identity"]["learned_model"]["class"] == "MLPDynamics"


def test_report_rebuilds_tables_and_figures_from_the_episode_files(tmp_path, capsys):
    evaluate(EvalConfig(TINY_SPEC, ("prior", "greedy"), episodes=2), tmp_path, progress=False)
    expected = {name: (tmp_path / name).read_text() for name in ("results.json", "results.md")}
    for name in ("results.json", "results.md", "trace.png", "rewards.png"):
        (tmp_path / name).unlink()
    assert cli_main(["report", str(tmp_path)]) == 0
    assert "| Greedy-MPPI | 2 |" in capsys.readouterr().out
    assert {name: (tmp_path / name).read_text() for name in expected} == expected
    assert (tmp_path / "trace.png").exists() and (tmp_path / "rewards.png").exists()
    assert cli_main(["report", str(tmp_path / "nothing")]) == 2
    assert "is not a run directory" in capsys.readouterr().err


def test_bad_method_names_list_the_valid_ones(tmp_path, capsys):
    assert cli_main(["evaluate", *TINY, "--methods", "prior,residual-mpi", "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err
    assert "unknown method 'residual-mpi'" in err
    assert "valid methods: prior, greedy, full, guided, valued, residual, residual-fewshot, residual-sim" in err
    assert not (tmp_path / "x").exists()
    with pytest.raises(ValueError, match="no method given"):
        parse_methods(" , ")


def test_a_missing_learned_model_is_reported_not_raised(tmp_path, capsys, monkeypatch):
    import dataclasses

    def missing():
        raise FileNotFoundError("no shipped dynamics model called 'cheetah_mlp'; shipped: []")

    monkeypatch.setitem(TASKS, "nomodel", dataclasses.replace(get_task("halfcheetah"), name="nomodel", dynamics_factory=missing))
    assert cli_main(["evaluate", *TINY[2:], "--task", "nomodel", "--methods", "prior,residual", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "task 'nomodel' has no learned dynamics model yet, and residual need it" in err and "--dynamics simulator" in err
    assert "Traceback" not in err


def test_full_plans_from_a_zero_nominal_without_any_prior(monkeypatch):
    task, method = get_task("halfcheetah"), METHODS["full"]
    assert not method.needs_prior
    env = build_env(method, task, task.make_env(), None, task.dynamics(), planner_config(task, method, samples=16))
    assert env.planner.prior is None and not env.planner.objective.prior_nominal
    env.reset(seed=0)
    _, _, _, _, info = env.step(env.action_space.sample())
    assert np.all(np.isfinite(info["executed_action"]))
    env.close()

    def no_prior(task):
        raise AssertionError("full must not load the prior")

    monkeypatch.setattr(jobs, "load_task_prior", no_prior)
    record = episode_job(TINY_SPEC, "full", 0)
    assert record["result"]["steps"] == 5 and record["result"]["planning_ms"] > 0


def test_fewshot_preparation_runs_once_and_resumes_by_round(tmp_path):
    spec = EvalSpec("halfcheetah", samples=32, max_steps=5, fewshot=FewShotConfig(collect_steps=40, episodes=2, train_steps=5))
    config = EvalConfig(spec, ("residual-fewshot",), episodes=1)
    assert not evaluate(config, tmp_path, progress=False, report=False).failed
    model, round0 = tmp_path / "fewshot_model.pt", tmp_path / "fewshot" / "round_0" / "model.pt"
    done = json.loads((tmp_path / "fewshot" / "round_1" / "done.json").read_text())
    assert done["result"]["seed"] == 1_000_001 and done["history"]["steps"] == 5
    assert model.read_bytes() == (tmp_path / "fewshot" / "round_1" / "model.pt").read_bytes()
    stamp = model.stat().st_mtime_ns
    assert evaluate(EvalConfig(spec, ("residual-fewshot",), episodes=2), tmp_path, progress=False, report=False).ran == [
        ("residual-fewshot", 1)
    ]
    assert model.stat().st_mtime_ns == stamp  # prepared once per run directory

    os.remove(model)  # interrupted during round 1: rounds before it are kept
    os.remove(tmp_path / "fewshot" / "round_1" / "done.json")
    episode_path(tmp_path, "residual-fewshot", 0).unlink()
    stamp0 = round0.stat().st_mtime_ns
    assert evaluate(config, tmp_path, progress=False, report=False).ran == [("residual-fewshot", 0)]
    assert round0.stat().st_mtime_ns == stamp0 and model.exists()

    # Committed with the round records only (no model.pt / data.npz) and no final model: round 0 runs again.
    os.remove(model)
    for name in ("model.pt", "data.npz"):
        for i in (0, 1):
            os.remove(tmp_path / "fewshot" / f"round_{i}" / name)
    episode_path(tmp_path, "residual-fewshot", 0).unlink()
    assert evaluate(config, tmp_path, progress=False, report=False).ran == [("residual-fewshot", 0)]
    assert round0.exists() and (tmp_path / "fewshot" / "round_1" / "model.pt").exists()
    assert model.read_bytes() == (tmp_path / "fewshot" / "round_1" / "model.pt").read_bytes()
    with pytest.raises(ValueError, match="overlap the few-shot preparation's seeds"):
        EvalConfig(spec, ("residual-fewshot",), episodes=3, seed0=999_999)
    with pytest.raises(ValueError, match="drop residual-fewshot or use --dynamics learned"):
        EvalConfig(EvalSpec("halfcheetah", dynamics="simulator"), ("residual-fewshot",))


def test_demo_prints_prior_and_residual_mppi_with_k(capsys):
    assert cli_main(["demo", "--episodes", "1", "--samples", "16", "--max-steps", "5"]) == 0
    out = capsys.readouterr().out
    assert "K=16 samples" in out and "| prior |" in out and "| residual-mppi |" in out
    assert "| Policy | Total | Basic | Add-on | \\|θ\\| | ms/step |" in out
    assert cli_main(["demo", "--task", "pendulum", "--episodes", "1", "--max-steps", "5"]) == 0
    assert "K=256 samples" in capsys.readouterr().out


def test_env_kwargs_shift_the_simulator_and_belong_to_the_run(tmp_path, capsys):
    spec = EvalSpec("halfcheetah", samples=32, max_steps=5, env_kwargs={"forward_reward_weight": 0.0})
    env = spec.make_env(get_task("halfcheetah"))
    assert env.unwrapped._forward_reward_weight == 0.0 and env.spec.max_episode_steps == 5
    env.close()
    shifted = episode_job(spec, "prior", 0)["result"]
    nominal = episode_job(TINY_SPEC, "prior", 0)["result"]
    assert shifted["addon"] == pytest.approx(nominal["addon"])  # the same actions and states
    assert shifted["basic"] != pytest.approx(nominal["basic"])  # a reward without the forward term
    args = ["evaluate", *TINY, "--methods", "prior", "--out", str(tmp_path)]
    assert cli_main([*args, "--env-kwargs", '{"forward_reward_weight": 0.0}']) == 0
    identity = json.loads((tmp_path / "run.json").read_text())["identity"]
    assert identity["env_kwargs"]["forward_reward_weight"] == 0.0
    capsys.readouterr()
    assert cli_main(args) == 2  # the nominal env is another run
    assert "env_kwargs.forward_reward_weight" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        cli_main([*args, "--env-kwargs", "[1, 2]"])
    assert "expected a JSON object, got list" in capsys.readouterr().err
    with pytest.raises(ValueError, match="max_steps"):
        EvalSpec("halfcheetah", env_kwargs={"max_episode_steps": 3})


def test_a_spec_with_env_kwargs_stays_hashable_and_compares_by_them():
    shifted, nominal = EvalSpec("halfcheetah", env_kwargs={"forward_reward_weight": 0.0}), EvalSpec("halfcheetah")
    assert shifted != nominal and shifted == EvalSpec("halfcheetah", env_kwargs={"forward_reward_weight": 0.0})
    assert len({shifted, nominal}) == 2


def test_seed_order_runs_every_method_of_a_seed_first_and_changes_no_result(tmp_path):
    """--order seed: (prior, residual-fewshot, residual) of seed 0, then of seed 1; the same episodes as --order method."""
    spec = EvalSpec("halfcheetah", samples=32, max_steps=5, fewshot=FewShotConfig(collect_steps=40, episodes=1, train_steps=5))
    methods = ("prior", "residual-fewshot", "residual")
    by_seed = evaluate(EvalConfig(spec, methods, episodes=2, order="seed"), tmp_path / "seed", progress=False, report=False)
    assert by_seed.ran == [(m, s) for s in (0, 1) for m in methods]
    by_method = evaluate(EvalConfig(spec, methods, episodes=2), tmp_path / "method", progress=False, report=False)
    assert by_method.ran == [
        ("residual-fewshot", 0),
        ("residual-fewshot", 1),
        ("prior", 0),
        ("prior", 1),
        ("residual", 0),
        ("residual", 1),
    ]
    assert results(tmp_path / "seed") == results(tmp_path / "method")
    with pytest.raises(ValueError, match=r"order must be one of \('method', 'seed'\), got 'seeds'"):
        EvalConfig(spec, methods, order="seeds")


def test_pending_episodes_are_generated_lazily_in_run_order(tmp_path):
    import itertools

    from residual_mppi_gym.eval.harness import PendingEpisodes, finished_episodes, iter_episode_order

    config = EvalConfig(TINY_SPEC, ("prior", "greedy"), episodes=100_000, order="seed")
    pending = PendingEpisodes(config, {("prior", 0)})
    assert len(pending) == 199_999
    assert list(itertools.islice(pending, 3)) == [("greedy", 0), ("prior", 1), ("greedy", 1)]
    assert all(pending.rank(ms) == i for i, ms in enumerate(itertools.islice(iter_episode_order(config), 50)))
    assert finished_episodes(config, tmp_path) == []
    with pytest.raises(ValueError, match="largest seed"):
        EvalConfig(TINY_SPEC, ("prior",), episodes=2, seed0=2**32 - 1)


def test_episode_job_calls_on_step_with_every_executed_transition():
    from residual_mppi_gym.eval.jobs import EvalSpec, episode_job

    seen = []
    out = episode_job(EvalSpec("pendulum", max_steps=6), "prior", 3, on_step=lambda o, a, n, i: seen.append((o, a, n)))
    assert len(seen) == out["result"]["steps"] == 6
    assert all(np.array_equal(seen[t][2], seen[t + 1][0]) for t in range(5))  # each next_obs is the next step's obs
    again = episode_job(EvalSpec("pendulum", max_steps=6), "prior", 3)
    assert again["result"] == out["result"]  # the hook observes, it changes nothing


def test_an_episode_goes_on_from_a_replayed_mujoco_state_as_the_replay_did():
    """``episode_job(start_state=...)``: an episode from a state replayed mid-episode repeats the replay's next steps
    (the prior acts deterministically); the planner wrapper plans from that state, not the reset's."""
    from residual_mppi_gym.eval.episodes import restore_observed_state

    seen = []
    spec = EvalSpec("hopper", max_steps=12)
    episode_job(spec, "prior", 3, on_step=lambda o, a, n, i: seen.append((np.array(o), np.array(n))))
    start = 5
    later = []
    out = episode_job(EvalSpec("hopper", max_steps=4), "prior", 0, start_state=seen[start][0],
                      on_step=lambda o, a, n, i: later.append((np.array(o), np.array(n))))  # fmt: skip
    assert out["result"]["steps"] == 4  # the time limit counts from the restored state
    assert np.allclose(later[0][0], seen[start][0], atol=1e-12)
    assert np.allclose(np.stack([n for _, n in later]), np.stack([n for _, n in seen[start : start + 4]]), atol=1e-6)

    task = get_task("hopper")
    env = build_env(METHODS["residual"], task, task.make_env(), jobs.load_task_prior(task), task.dynamics(),
                    planner_config(task, METHODS["residual"], samples=8))  # fmt: skip
    env.reset(seed=0)
    restored = restore_observed_state(env, seen[start][0])
    assert np.array_equal(env.last_obs, restored) and np.allclose(restored, seen[start][0], atol=1e-12)
    with pytest.raises(ValueError, match="expected an observation qpos"):
        restore_observed_state(env, np.zeros(20))
    env.close()
    pendulum = get_task("pendulum").make_env()
    pendulum.reset(seed=0)
    with pytest.raises(TypeError, match="needs a MuJoCo env"):
        restore_observed_state(pendulum, np.zeros(3))


def test_model_plans_with_another_learned_model_and_a_run_dir_keeps_them_apart(tmp_path, capsys):
    from residual_mppi_gym.cli.harness import default_out
    from residual_mppi_gym.dynamics import MLPDynamics

    env = get_task("halfcheetah").make_env()
    other = MLPDynamics(env.observation_space, env.action_space, hidden=(8,))
    other.save(tmp_path / "other.pt")
    env.close()
    # a model file: the run plans with it, and run.json records its fingerprint, not the task's model's
    assert (
        cli_main(
            ["evaluate", *TINY, "--methods", "residual", "--model", str(tmp_path / "other.pt"), "--out", str(tmp_path / "a")]
        )
        == 0
    )
    recorded = json.loads((tmp_path / "a" / "run.json").read_text())["identity"]["learned_model"]
    assert cli_main(["evaluate", *TINY, "--methods", "residual", "--out", str(tmp_path / "b")]) == 0
    shipped = json.loads((tmp_path / "b" / "run.json").read_text())["identity"]["learned_model"]
    assert recorded != shipped and recorded["class"] == shipped["class"] == "MLPDynamics"
    # and the episodes plan with it (the model each job builds, not only the one the identity records)
    spec = EvalSpec("halfcheetah", samples=32, max_steps=5, model=str(tmp_path / "other.pt"))
    job_env = get_task("halfcheetah").make_env()
    model, exact = jobs.planning_model(METHODS["residual"], get_task("halfcheetah"), job_env, spec, None)
    job_env.close()
    assert not exact and model.hidden == (8,)
    # a shipped model's name loads it; the same model as the task's gives the same identity
    capsys.readouterr()
    assert cli_main(["evaluate", *TINY, "--methods", "residual", "--model", "halfcheetah_mlp", "--out", str(tmp_path / "b")]) == 0
    assert json.loads((tmp_path / "b" / "run.json").read_text())["identity"]["learned_model"] == shipped
    # another model into the same run dir is refused, naming the model
    assert (
        cli_main(
            ["evaluate", *TINY, "--methods", "residual", "--model", str(tmp_path / "other.pt"), "--out", str(tmp_path / "b")]
        )
        == 2
    )
    assert "learned_model" in capsys.readouterr().err
    # a name that is neither a file nor a shipped model, and a model with the simulator, are refused clearly
    assert cli_main(["evaluate", *TINY, "--methods", "residual", "--model", "cheetah_ens", "--out", str(tmp_path / "c")]) == 2
    assert "--model 'cheetah_ens'" in capsys.readouterr().err
    with pytest.raises(ValueError, match="use it with dynamics='learned'"):
        EvalSpec("halfcheetah", dynamics="simulator", model="halfcheetah_mlp")
    assert str(default_out(EvalSpec("halfcheetah", model=str(tmp_path / "other.pt")))).endswith("-learned-model_other")
    # a model folder's file (learn-dynamics writes DIR/model.pt) is named by its folder, a shipped model by its name
    assert str(default_out(EvalSpec("halfcheetah", model="runs/my_cheetah/model.pt"))).endswith("-model_my_cheetah")
    assert str(default_out(EvalSpec("halfcheetah", model="halfcheetah_mlp"))).endswith("-model_halfcheetah_mlp")
