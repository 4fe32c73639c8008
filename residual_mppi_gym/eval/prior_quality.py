"""How good is a prior on its own: return, falls, forward speed and flips over seeded episodes.

    python -m residual_mppi_gym.eval.prior_quality --task hopper --episodes 20
    python -m residual_mppi_gym.eval.prior_quality --task hopper --checkpoints runs/hopper_ws --trusted

A customization can only be read against a prior that does its own task reliably: a Hopper
prior that falls, or an Ant that ends on its back, decides more of a paired difference than the
planner does (docs/results.md). This measures, for the deterministic prior on the task's env
(its own reward, no add-on), episode seeds ``seed_base + i``:

* ``return``: the env's undiscounted return, mean and std (ddof=0);
* ``falls``: episodes the env *terminated* (Hopper: unhealthy, i.e. fallen) before the time limit;
* ``forward_speed``: the mean of ``info["x_velocity"]`` over all steps [m/s], where the env reports it;
* ``flips``: episodes in which the root body's up axis points down at some step (its world z
  component below 0), for a body on a free joint (Ant: the healthy range of its z does not end
  an episode on its back).

``--checkpoints RUN`` measures every ``model_<steps>_steps.zip`` of a training run folder
(:mod:`residual_mppi_gym.pipelines.train_prior`, its ``vecnormalize_<steps>_steps.npz`` beside it),
which is how a checkpoint is chosen to ship; checkpoints load with SB3's own loader and need
``--trusted``.

``--as-evaluated`` drives a prior trained on normalized observations the way ``residual-mppi
evaluate`` does (:class:`~residual_mppi_gym.assets.NormalizedSB3Model`: the observation rounded
to float32, then normalized), so ``--seed-base 0`` reproduces Table 1's prior episodes seed for
seed. Without it the float64 observation is normalized, as SB3's ``VecNormalize`` did in
training. The two differ by float32 rounding (~1e-7 relative), which Ant's contacts amplify into
a different episode (seed 3: 2530.0 against 1128.2); a prior without ``VecNormalize`` acts the same
either way.
"""

from __future__ import annotations

import argparse
import re
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from tqdm.auto import tqdm

from residual_mppi_gym.tasks import get_task
from residual_mppi_gym.utils.finite import require_finite_action
from residual_mppi_gym.wrappers.termination import root_up_z


@dataclass(frozen=True)
class PriorQuality:
    """One prior's figures over ``episodes`` episodes (see the module docstring).

    Attributes:
        name: What was measured (a prior name or a checkpoint file).
        episodes: Episodes run.
        return_mean: Mean undiscounted env return.
        return_std: Its std over episodes (ddof=0).
        falls: Episodes terminated before the time limit.
        mean_length: Mean episode length [steps].
        forward_speed: Mean ``info["x_velocity"]`` over all steps [m/s]; ``None`` if not reported.
        flips: Episodes with the root body upside down at some step; ``None`` without a free root joint.
    """

    name: str
    episodes: int
    return_mean: float
    return_std: float
    falls: int
    mean_length: float
    forward_speed: float | None
    flips: int | None


def measure(
    model: Any,
    env_id: str,
    env_kwargs: dict[str, Any],
    *,
    episodes: int = 20,
    seed_base: int = 10_000,
    vec_normalize: Any | None = None,
    name: str = "prior",
) -> PriorQuality:
    """Run the deterministic ``model`` for ``episodes`` seeded episodes and measure it.

    Args:
        model: Anything with SB3's ``predict(obs, deterministic=True)``.
        env_id: Gymnasium id.
        env_kwargs: Keyword arguments of ``gym.make``.
        episodes: Episodes, reset seeds ``seed_base + i``.
        seed_base: The first seed.
        vec_normalize: Frozen SB3 ``VecNormalize`` whose ``normalize_obs`` the model reads through.
        name: A label for the result.
    """
    env = gym.make(env_id, **env_kwargs)
    returns, lengths, speeds = [], [], []
    falls, flips, has_root = 0, 0, None
    for i in tqdm(range(episodes), desc=name, leave=False):
        obs, _ = env.reset(seed=seed_base + i)
        total, steps, flipped, done = 0.0, 0, False, False
        terminated = False
        while not done:
            seen = vec_normalize.normalize_obs(obs) if vec_normalize is not None else obs
            action, _ = model.predict(seen, deterministic=True)
            obs, reward, terminated, truncated, info = env.step(require_finite_action(action, "the prior's action"))
            total, steps, done = total + float(reward), steps + 1, bool(terminated or truncated)
            if "x_velocity" in info:
                speeds.append(float(info["x_velocity"]))
            up = root_up_z(env)
            has_root = up is not None
            flipped = flipped or (up is not None and up < 0.0)
        returns.append(total)
        lengths.append(steps)
        falls += int(bool(terminated))
        flips += int(flipped)
    env.close()
    return PriorQuality(
        name=name,
        episodes=episodes,
        return_mean=float(np.mean(returns)),
        return_std=float(np.std(returns)),
        falls=falls,
        mean_length=float(np.mean(lengths)),
        forward_speed=float(np.mean(speeds)) if speeds else None,
        flips=flips if has_root else None,
    )


def as_evaluated(model: Any, vec_normalize: Any | None) -> tuple[Any, None]:
    """``(model, vec_normalize)`` as ``residual-mppi evaluate`` acts with them, for :func:`measure`.

    A model with statistics becomes a :class:`~residual_mppi_gym.assets.NormalizedSB3Model`
    (float32-rounded observations, then normalized: the harness's prior); one without is unchanged.
    """
    if vec_normalize is None:
        return model, None
    from residual_mppi_gym.assets import NormalizedSB3Model

    return NormalizedSB3Model(model, vec_normalize), None


def checkpoints(run: str | Path) -> list[tuple[int, Path]]:
    """The ``(steps, model_<steps>_steps.zip)`` of a training run folder, oldest first."""
    found = []
    for path in (Path(run) / "checkpoints").glob("model_*_steps.zip"):
        match = re.fullmatch(r"model_(\d+)_steps\.zip", path.name)
        if match:
            found.append((int(match.group(1)), path))
    if not found:
        raise FileNotFoundError(f"expected model_<steps>_steps.zip files in {Path(run) / 'checkpoints'}, got none")
    return sorted(found)


def load_checkpoint(path: Path, algo: str, *, trusted: bool) -> tuple[Any, Any | None]:
    """A training checkpoint and its statistics (``vecnormalize_<steps>_steps.npz`` beside it, if any)."""
    from residual_mppi_gym.priors import loading, statistics_files

    model, _, _ = loading.load_user_files(path, algo, trusted=trusted)
    stats = path.with_name(path.name.replace("model_", "vecnormalize_").replace(".zip", ".npz"))
    vec = statistics_files.load_vec_normalize(stats) if stats.exists() else None
    return model, vec


def format_table(rows: Sequence[PriorQuality]) -> str:
    """A Markdown table of the results."""

    def opt(value: float | int | None, spec: str) -> str:
        return "—" if value is None else format(value, spec)

    lines = ["| prior | episodes | return | falls | mean length | forward speed [m/s] | flips |", "|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(
            f"| {r.name} | {r.episodes} | {r.return_mean:.1f} ± {r.return_std:.1f} | {r.falls} | {r.mean_length:.0f} | "
            f"{opt(r.forward_speed, '.2f')} | {opt(r.flips, 'd')} |"
        )
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> None:
    """Command-line entry point."""
    parser = argparse.ArgumentParser(description=(__doc__ or "").split("\n")[0])
    parser.add_argument("--task", required=True, help="a task preset: its env, env kwargs and shipped prior")
    parser.add_argument("--prior", action="append", default=[], help="a prior folder (repeatable); default the task's")
    parser.add_argument("--checkpoints", help="a training run folder: measure each of its checkpoints")
    parser.add_argument("--algo", help="the algorithm of the checkpoints (default: the task prior's)")
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--seed-base", type=int, default=10_000)
    parser.add_argument("--every", type=int, default=1, help="with --checkpoints, measure every n-th checkpoint")
    parser.add_argument("--trusted", action="store_true", help="load priors and checkpoints outside the package")
    parser.add_argument(
        "--as-evaluated",
        action="store_true",
        help="normalize float32-rounded observations, as `residual-mppi evaluate` does (reproduces its prior episodes)",
    )
    parser.add_argument("--out", help="write the results as JSON here")
    args = parser.parse_args(argv)
    task = get_task(args.task)
    from residual_mppi_gym.assets import prior_manifest
    from residual_mppi_gym.priors.loading import read_prior_folder
    from residual_mppi_gym.priors.warm_start import source_path

    jobs: list[tuple[str, Any, Any]] = []
    if args.checkpoints:
        algo = args.algo or prior_manifest(task.prior)["algo"]
        for steps, path in checkpoints(args.checkpoints)[:: args.every]:
            model, vec = load_checkpoint(path, algo, trusted=args.trusted)
            jobs.append((f"{Path(args.checkpoints).name}@{steps}", model, vec))
    for folder in args.prior or ([] if args.checkpoints else [task.prior]):
        model, vec = read_prior_folder(source_path(folder).parent, trusted=args.trusted)  # a shipped name or a folder
        jobs.append((str(folder), model, vec))
    rows = []
    for name, model, vec in jobs:
        env_kwargs = dict(task.env_kwargs)
        if args.as_evaluated:
            model, vec = as_evaluated(model, vec)
        rows.append(
            measure(
                model, task.env_id, env_kwargs, episodes=args.episodes, seed_base=args.seed_base, vec_normalize=vec, name=name
            )
        )
        print(format_table(rows[-1:]).splitlines()[-1], flush=True)
    print(format_table(rows))
    if args.out:
        from residual_mppi_gym.utils.io import atomic_write_json

        atomic_write_json(args.out, {"task": task.name, "seed_base": args.seed_base, "rows": [asdict(r) for r in rows]})


if __name__ == "__main__":
    from residual_mppi_gym.utils.cli_args import run_module

    run_module(main, "python -m residual_mppi_gym.eval.prior_quality")


__all__ = ["PriorQuality", "checkpoints", "format_table", "load_checkpoint", "measure"]
