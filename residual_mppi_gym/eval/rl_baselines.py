"""Residual-SAC and Fulltask-SAC as Table 1 rows: per-episode basic, add-on and total returns on fixed seeds.

A run folder of :mod:`residual_mppi_gym.pipelines.train_rl_baseline` (its final ``model.zip``, or a
checkpoint ``checkpoints/model_<steps>_steps.zip``: the paper's 200K row from a longer run) is
loaded as a policy of the env's own action space (:func:`load_rl_baseline`: for Residual-SAC the
task's shipped prior plus the trained residual,
:class:`~residual_mppi_gym.wrappers.residual_sac.ResidualPolicy`) and run by the harness's
:func:`~residual_mppi_gym.eval.episodes.run_episode` (the same accounting as every Table 1 row:
basic ``Σr``, add-on ``Σr_R`` on the executed action, from the task's exact per-step add-on where it
has one, total ``ω·basic + add-on``, the add-on metric)::

    python -m residual_mppi_gym.eval.rl_baselines runs/rl_baselines/halfcheetah_residual_sac \
        --seeds 0 1 2 3 4 --prior --trusted

``--trusted`` is needed for a run folder outside the shipped assets: SB3's loader unpickles.
A run still training has no manifest yet: its checkpoints load all the same (``--steps``), what
the manifest would say rebuilt from its ``rl_baseline.json``
(:func:`~residual_mppi_gym.pipelines.train_rl_baseline.read_unfinished_run`).
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from residual_mppi_gym.eval.episodes import EpisodeResult, run_episode
from residual_mppi_gym.tasks import get_task
from residual_mppi_gym.tasks.base import Task
from residual_mppi_gym.utils.io import atomic_write_json
from residual_mppi_gym.utils.pipeline import read_manifest


def _manifest(run_dir: Path) -> dict[str, Any]:
    """The run's manifest; for a run still training (no manifest, its ``rl_baseline.json`` there), its rebuilt section."""
    from residual_mppi_gym.pipelines.train_rl_baseline import SETTINGS, read_unfinished_run

    path = run_dir / "manifest.json"
    if not path.exists() and (run_dir / SETTINGS).exists():
        return {"rl_baseline": read_unfinished_run(run_dir)}
    if not path.exists():
        raise FileNotFoundError(f"expected an RL-baseline run's manifest at {path}, got no such file (not a run folder?)")
    manifest = read_manifest(path, "RL-baseline run's manifest")
    if "rl_baseline" not in manifest:
        raise ValueError(f"{path} has no 'rl_baseline' section: not made by residual_mppi_gym.pipelines.train_rl_baseline")
    return dict(manifest)


def load_rl_baseline(
    run_dir: str | Path, *, steps: int | None = None, trusted: bool = False, device: str = "cpu"
) -> tuple[Any, dict[str, Any]]:
    """An RL-baseline run as a policy with SB3's ``predict`` in the task's action space, and its manifest's ``rl_baseline``.

    Args:
        run_dir: The run's output folder.
        steps: A checkpoint's step count (``checkpoints/model_<steps>_steps.zip``); ``None``: the final model.
        trusted: Allow SB3's (unpickling) loader for a folder outside the shipped assets.
        device: Torch device.

    Raises:
        UntrustedFileError: a user folder without ``trusted=True``.
        FileNotFoundError: no such checkpoint.
        ValueError: a Residual-SAC run whose prior is not the task's shipped prior any more.
    """
    from residual_mppi_gym.assets import load_prior_files, prior_manifest
    from residual_mppi_gym.wrappers.residual_sac import ResidualPolicy

    run = Path(run_dir)
    info = dict(_manifest(run)["rl_baseline"])
    path = run if steps is None else model_file(run, steps)
    model, _ = load_prior_files(path, algo="SAC", trusted=trusted, device=device)
    task = get_task(info["task"])
    if info["method"] != "residual":
        return model, info
    shipped = prior_manifest(info["prior"])["files"]["model.zip"]["sha256"]
    if shipped != info["prior_sha256"]:
        raise ValueError(
            f"{run} trained a residual on prior {info['prior']!r} with SHA-256 {info['prior_sha256']}, the shipped one is "
            f"{shipped}: the residual corrects the prior it was trained on"
        )
    env = task.make_env()
    action_space = env.action_space
    env.close()
    if not isinstance(action_space, gym.spaces.Box):
        raise TypeError(f"task {task.name!r}: a residual policy needs a Box action space, got {action_space}")
    return ResidualPolicy(model, task.load_prior(device=device), action_space), info


def parse_reference(text: str) -> tuple[str, int | None]:
    """A run folder reference ``"DIR"`` (its final model) or ``"DIR@STEPS"`` (checkpoint ``model_<STEPS>_steps.zip``).

    Raises:
        ValueError: an empty folder or a step count that is not a positive integer.
    """
    folder, sep, steps = str(text).rpartition("@") if "@" in str(text) else (str(text), "", "")
    if not folder:
        raise ValueError(f"expected an RL-baseline run folder as DIR or DIR@STEPS, got {text!r}")
    if not sep:
        return folder, None
    if not steps.isdigit() or int(steps) < 1:
        raise ValueError(f"expected DIR@STEPS with STEPS a positive integer (a checkpoint's step count), got {text!r}")
    return folder, int(steps)


def model_file(run_dir: str | Path, steps: int | None) -> Path:
    """The model file a reference names: ``model.zip`` or ``checkpoints/model_<steps>_steps.zip``.

    Raises:
        FileNotFoundError: it does not exist.
    """
    run = Path(run_dir)
    path = run / "model.zip" if steps is None else run / "checkpoints" / f"model_{int(steps)}_steps.zip"
    if not path.exists():
        raise FileNotFoundError(f"expected the RL-baseline model {path}, got no such file")
    return path


def portable_path(folder: str | Path) -> str:
    """``folder`` relative to the working directory when it lies inside it, else absolute.

    A run directory committed with a repository records its baselines' folders as the
    repository names them (``results/rl_baselines/...``), so a clone elsewhere, run from its
    root, asks for the same folder.
    """
    resolved, here = Path(folder).resolve(), Path.cwd().resolve()
    return resolved.relative_to(here).as_posix() if resolved.is_relative_to(here) else str(resolved)


def reference_identity(text: str, method: str, trained: str, task: str) -> dict[str, Any]:
    """What a run directory records of an RL baseline: its folder, steps, model SHA-256 and training record.

    The folder is recorded by :func:`portable_path` (relative to the working directory inside it).

    Reads the manifest and hashes the model file; loads nothing.

    Args:
        text: ``"DIR"`` or ``"DIR@STEPS"``.
        method: The method name it stands for (``"residual-sac"``).
        trained: Which baseline that method is (``"residual"``, ``"fulltask"``).
        task: The run's task name.

    Raises:
        ValueError: the folder trained another baseline or on another task.
    """
    from residual_mppi_gym.utils.integrity import sha256_file

    folder, steps = parse_reference(text)
    info = _manifest(Path(folder))["rl_baseline"]
    if info.get("method") != trained or info.get("task") != task:
        raise ValueError(
            f"{method} was given {folder}, which trained {info.get('label')!r} on task {info.get('task')!r}; "
            f"expected a {trained} baseline on task {task!r}"
        )
    path = model_file(folder, steps)
    return {
        "run": portable_path(folder),
        "steps": steps,
        "sha256": sha256_file(path),
        "prior_sha256": info.get("prior_sha256"),
        "prior_weight": info.get("prior_weight"),
    }


def run_policy(task: Task, policy: Any, seeds: Sequence[int]) -> list[EpisodeResult]:
    """One full episode of ``policy`` (SB3 ``predict``, deterministic) per seed, Table 1's accounting.

    Args:
        task: The task (env, add-on, ω, metric, exact per-step add-on).
        policy: Anything with ``predict(obs, deterministic=True) -> (action, state)``.
        seeds: The reset seeds.
    """
    env = task.make_env()
    metric = task.metric[1] if task.metric is not None else None

    def act(obs: np.ndarray) -> np.ndarray:
        return np.asarray(policy.predict(obs, deterministic=True)[0])

    try:
        return [
            run_episode(
                env,
                act,
                task.addon_reward,
                seed=int(seed),
                basic_weight=task.basic_weight,
                metric=metric,
                step_addon=task.step_addon,
            )
            for seed in seeds
        ]
    finally:
        env.close()


def evaluate_rl_baseline(
    run_dir: str | Path, seeds: Sequence[int], *, steps: int | None = None, trusted: bool = False
) -> list[EpisodeResult]:
    """Per-episode basic, add-on and total returns of an RL-baseline run on ``seeds`` (see :func:`load_rl_baseline`)."""
    policy, info = load_rl_baseline(run_dir, steps=steps, trusted=trusted)
    return run_policy(get_task(info["task"]), policy, seeds)


def summary(results: Sequence[EpisodeResult]) -> dict[str, dict[str, float]]:
    """Mean and std (ddof=0, as the paper's table) of basic, add-on, total and the metric over episodes."""
    out = {}
    for key in ("total", "basic", "addon", "metric"):
        values = np.array([getattr(r, key) for r in results], dtype=float)
        out[key] = {"mean": float(values.mean()), "std": float(values.std())}
    return out


def main(argv: Sequence[str] | None = None) -> None:
    """Command-line entry point: print (and write) the rows."""
    parser = argparse.ArgumentParser(description=(__doc__ or "").split("\n")[0])
    parser.add_argument("run_dir", help="an RL-baseline run folder (residual_mppi_gym.pipelines.train_rl_baseline --out)")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4], help="reset seeds (default: 0 1 2 3 4)")
    parser.add_argument("--steps", type=int, default=None, help="evaluate checkpoint model_<STEPS>_steps.zip instead")
    parser.add_argument("--prior", action="store_true", help="also run the task's shipped prior on the same seeds")
    parser.add_argument("--trusted", action="store_true", help="the run folder is yours: allow SB3's unpickling loader")
    parser.add_argument("--out", default=None, help="JSON file of the episodes (default: RUN_DIR/evaluation[_STEPS].json)")
    args = parser.parse_args(argv)
    policy, info = load_rl_baseline(args.run_dir, steps=args.steps, trusted=args.trusted)
    task = get_task(info["task"])
    rows = {info["label"]: run_policy(task, policy, args.seeds)}
    if args.prior:
        rows = {"prior": run_policy(task, task.load_prior(), args.seeds), **rows}
    name = "evaluation.json" if args.steps is None else f"evaluation_{args.steps}.json"
    out = Path(args.out) if args.out else Path(args.run_dir) / name
    data = {
        "task": task.name,
        "seeds": list(args.seeds),
        "steps": args.steps,
        "rows": {k: {"summary": summary(v), "episodes": [r.as_dict() for r in v]} for k, v in rows.items()},
    }
    atomic_write_json(out, {"format": "residual_mppi_gym.rl_baseline_evaluation/1", **data}, sealed=True)
    metric = task.metric[0] if task.metric else "metric"
    print(f"{'policy':<14} {'total':>18} {'basic':>18} {'add-on':>18} {metric:>14}")
    for label, results in rows.items():
        s = summary(results)
        cells = [f"{s[k]['mean']:.1f} ± {s[k]['std']:.1f}" for k in ("total", "basic", "addon")]
        print(f"{label:<14} {cells[0]:>18} {cells[1]:>18} {cells[2]:>18} {s['metric']['mean']:>8.3f} ± {s['metric']['std']:.3f}")
    print(f"episodes written to {out}")


if __name__ == "__main__":
    from residual_mppi_gym.utils.cli_args import run_module

    run_module(main, "python -m residual_mppi_gym.eval.rl_baselines")
