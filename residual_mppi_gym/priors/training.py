"""Train an SB3 prior policy with checkpoints, resume, and a manifest of how it was made.

Run as a module::

    python -m residual_mppi_gym.priors.training --env-id HalfCheetah-v5 --algo SAC \
        --steps 300000 --out models/halfcheetah

The output folder holds ``checkpoints/`` (model + replay buffer every ``--checkpoint-every``
steps, so an interrupted run resumes where it stopped), the final ``model.zip`` and
``manifest.json`` (env id, algorithm, steps, seed, hyperparameters, evaluation return, the
command that reproduces it, package versions). Only ``model.zip`` and ``manifest.json``
are meant to be committed.
"""

from __future__ import annotations

import argparse
import json
import platform
import re
import shlex
import sys
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from residual_mppi_gym.utils.io import atomic_path, atomic_write_json

_ALGOS = ("SAC", "TQC", "PPO", "A2C", "TD3", "DDPG")


@dataclass(frozen=True)
class PriorTrainingConfig:
    """How to train one prior.

    Attributes:
        env_id: Gymnasium id of the environment.
        algo: SB3 (or sb3-contrib) algorithm name, one of SAC, TQC, PPO, A2C, TD3, DDPG.
        total_steps: Environment steps to train for.
        seed: Seed of the algorithm and the environment.
        checkpoint_every: Steps between checkpoints (model and, for off-policy algorithms,
            the replay buffer).
        eval_episodes: Episodes of the deterministic policy for the manifest's return.
        n_envs: Parallel environments (in one process, ``DummyVecEnv``).
        env_kwargs: Keyword arguments of ``gym.make``.
        algo_kwargs: Keyword arguments of the algorithm's constructor.
        torch_threads: ``torch.set_num_threads`` for the training process.
    """

    env_id: str
    algo: str = "SAC"
    total_steps: int = 100_000
    seed: int = 0
    checkpoint_every: int = 25_000
    eval_episodes: int = 10
    n_envs: int = 1
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    algo_kwargs: dict[str, Any] = field(default_factory=dict)
    torch_threads: int = 1

    def __post_init__(self) -> None:
        if self.algo.upper() not in _ALGOS:
            raise ValueError(f"algo must be one of {_ALGOS}, got {self.algo!r}")
        if self.total_steps <= 0 or self.checkpoint_every <= 0:
            raise ValueError(
                f"total_steps and checkpoint_every must be positive, got {self.total_steps} and {self.checkpoint_every}"
            )


def algo_class(name: str) -> type:
    """Return the SB3 / sb3-contrib class called ``name`` (case-insensitive)."""
    name = name.upper()
    if name == "TQC":
        from sb3_contrib import TQC

        return TQC
    import stable_baselines3 as sb3

    if not hasattr(sb3, name):
        raise ValueError(f"unknown algorithm {name!r}; expected one of {_ALGOS}")
    return getattr(sb3, name)


def _latest_checkpoint(ckpt_dir: Path) -> tuple[int, Path] | None:
    found = []
    for p in ckpt_dir.glob("model_*_steps.zip"):
        m = re.fullmatch(r"model_(\d+)_steps\.zip", p.name)
        if m:
            found.append((int(m.group(1)), p))
    return max(found) if found else None


def evaluate(model: Any, env_id: str, env_kwargs: dict[str, Any], episodes: int, seed: int) -> tuple[float, float]:
    """Mean and std of the deterministic policy's undiscounted return over ``episodes``."""
    env = gym.make(env_id, **env_kwargs)
    returns = []
    for i in range(episodes):
        obs, _ = env.reset(seed=seed + 10_000 + i)
        done, total = False, 0.0
        while not done:
            action, _ = model.predict(obs, deterministic=True)
            obs, reward, terminated, truncated, _ = env.step(action)
            total += float(reward)
            done = terminated or truncated
        returns.append(total)
    env.close()
    return float(np.mean(returns)), float(np.std(returns))


def train_prior(config: PriorTrainingConfig, out_dir: str | Path, *, command: str | None = None) -> dict[str, Any]:
    """Train (or resume training) a prior and write ``model.zip`` and ``manifest.json``.

    Args:
        config: What to train.
        out_dir: Output folder; an existing ``checkpoints/`` inside it is resumed from.
        command: The command line to record in the manifest.

    Returns:
        The manifest written to ``out_dir / "manifest.json"``.
    """
    import torch
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.env_util import make_vec_env

    torch.set_num_threads(config.torch_threads)
    out = Path(out_dir)
    ckpt_dir = out / "checkpoints"
    ckpt_dir.mkdir(parents=True, exist_ok=True)
    cls = algo_class(config.algo)
    venv = make_vec_env(config.env_id, n_envs=config.n_envs, seed=config.seed, env_kwargs=config.env_kwargs)
    off_policy = hasattr(cls, "load_replay_buffer")

    latest = _latest_checkpoint(ckpt_dir)
    if latest is None:
        model = cls("MlpPolicy", venv, seed=config.seed, verbose=0, **config.algo_kwargs)
        done_steps = 0
    else:
        done_steps, path = latest
        model = cls.load(path, env=venv)
        buffer = ckpt_dir / f"replay_buffer_{done_steps}_steps.pkl"
        if off_policy and buffer.exists():
            model.load_replay_buffer(buffer)
        print(f"resuming from {path} ({done_steps} steps)", flush=True)

    class _Checkpoint(BaseCallback):
        def _on_step(self) -> bool:
            if self.num_timesteps % config.checkpoint_every < config.n_envs:
                self._save(self.num_timesteps)
            return True

        def _save(self, steps: int) -> None:
            with atomic_path(ckpt_dir / f"model_{steps}_steps.zip") as tmp:
                self.model.save(tmp)
            if off_policy:
                with atomic_path(ckpt_dir / f"replay_buffer_{steps}_steps.pkl") as tmp:
                    self.model.save_replay_buffer(tmp)
                # Keep only the newest buffer: they are large.
                for old in ckpt_dir.glob("replay_buffer_*_steps.pkl"):
                    if old.name != f"replay_buffer_{steps}_steps.pkl":
                        old.unlink()

    started = time.time()
    remaining = config.total_steps - done_steps
    if remaining > 0:
        model.learn(total_timesteps=remaining, callback=_Checkpoint(), reset_num_timesteps=False, progress_bar=True)
    elapsed = time.time() - started
    with atomic_path(out / "model.zip") as tmp:
        model.save(tmp)
    mean, std = evaluate(model, config.env_id, config.env_kwargs, config.eval_episodes, config.seed)

    import gymnasium
    import stable_baselines3

    manifest = {
        "env_id": config.env_id,
        "algo": config.algo.upper(),
        "total_steps": config.total_steps,
        "seed": config.seed,
        "config": asdict(config),
        "eval_return_mean": mean,
        "eval_return_std": std,
        "eval_episodes": config.eval_episodes,
        "train_seconds_last_run": round(elapsed, 1),
        "reproduce": command or "",
        "versions": {
            "python": platform.python_version(),
            "torch": torch.__version__,
            "gymnasium": gymnasium.__version__,
            "stable_baselines3": stable_baselines3.__version__,
        },
        "machine": f"{platform.machine()} {platform.processor() or ''}".strip(),
    }
    atomic_write_json(out / "manifest.json", manifest)
    venv.close()
    return manifest


def main(argv: Sequence[str] | None = None) -> None:
    """Command-line entry point."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    where = parser.add_mutually_exclusive_group(required=True)
    where.add_argument("--env-id", help="Gymnasium id")
    where.add_argument("--task", help="a task preset: its env id and env kwargs (e.g. ant: the paper's 27-dim Ant)")
    parser.add_argument("--algo", default="SAC", choices=_ALGOS)
    parser.add_argument("--steps", type=int, default=100_000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--checkpoint-every", type=int, default=25_000)
    parser.add_argument("--eval-episodes", type=int, default=10)
    parser.add_argument("--n-envs", type=int, default=1)
    parser.add_argument("--env-kwargs", type=json.loads, default={}, help="JSON dict for gym.make")
    parser.add_argument("--algo-kwargs", type=json.loads, default={}, help="JSON dict for the algorithm")
    parser.add_argument("--torch-threads", type=int, default=1)
    parser.add_argument("--out", required=True)
    args = parser.parse_args(argv)
    env_id, env_kwargs = args.env_id, args.env_kwargs
    if args.task is not None:
        from residual_mppi_gym.tasks import get_task

        task = get_task(args.task)
        env_id, env_kwargs = task.env_id, {**task.env_kwargs, **args.env_kwargs}
    config = PriorTrainingConfig(
        env_id=env_id,
        algo=args.algo,
        total_steps=args.steps,
        seed=args.seed,
        checkpoint_every=args.checkpoint_every,
        eval_episodes=args.eval_episodes,
        n_envs=args.n_envs,
        env_kwargs=env_kwargs,
        algo_kwargs=args.algo_kwargs,
        torch_threads=args.torch_threads,
    )
    argv_list = list(argv) if argv is not None else sys.argv[1:]
    manifest = train_prior(config, args.out, command="python -m residual_mppi_gym.priors.training " + shlex.join(argv_list))
    print(json.dumps({k: manifest[k] for k in ("env_id", "algo", "total_steps", "eval_return_mean", "eval_return_std")}))


if __name__ == "__main__":
    main()
