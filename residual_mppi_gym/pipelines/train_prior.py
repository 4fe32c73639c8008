"""Train an SB3 prior policy with checkpoints, resume, and a manifest of how it was made.

Run as a module::

    python -m residual_mppi_gym.pipelines.train_prior --env-id HalfCheetah-v5 --algo SAC \
        --steps 300000 --out runs/halfcheetah_sac

The output folder holds ``checkpoints/`` (model + replay buffer every ``--checkpoint-every``
steps, so an interrupted run resumes where it stopped), the final ``model.zip`` and
``manifest.json`` (env id, algorithm, steps, seed, hyperparameters, evaluation return, the
command that reproduces it, package versions, the plain data that loads ``model.zip`` without
unpickling (``"sb3"``, :func:`residual_mppi_gym.priors.sb3_files.describe_model`) and the
SHA-256 of each file (``"files"``)). Only ``model.zip`` and ``manifest.json`` (and
``vecnormalize.npz``, see below) are meant to be committed: such a folder can be shipped as an
asset, which then loads with nothing unpickled.

**Observation normalization** (``--normalize``): the training envs are wrapped in SB3's
``VecNormalize`` (observations only, unless ``--normalize-reward`` also scales rewards by a
running return std). Its statistics are saved as arrays (no pickle,
:func:`residual_mppi_gym.priors.statistics_files.save_vec_normalize_npz`) next to every checkpoint
(``checkpoints/vecnormalize_<steps>_steps.npz``) and the final model (``vecnormalize.npz``,
frozen: ``training=False``), restored on resume, and recorded in the manifest
(``"vec_normalize": "vecnormalize.npz"``). The policy only ever sees normalized observations,
so whoever loads it must normalize too: :func:`residual_mppi_gym.assets.load_prior` does.

**Resume and trust.** Resuming loads the latest checkpoint with SB3's own loader and its replay
buffer with ``pickle``: both can execute code. The trainer lists every checkpoint file it
writes, with its SHA-256, in ``checkpoints/record.json``; a resume without ``trusted=True``
(``--trusted``) only loads checkpoints listed there, hash-checked (a newer checkpoint whose
save was interrupted is skipped), and refuses a ``checkpoints/`` folder without a record
(made by an older version, or not by this trainer) with
:class:`~residual_mppi_gym.errors.UntrustedFileError`. The record marks the files as this
trainer's and catches damaged ones; it is no defence against someone who can write into your
output folder: resume only output folders you made. A rerun of a finished run (its manifest
records this config, the same ``total_steps``, and files that match their SHA-256) returns that
manifest unchanged, so a queue of training commands can be rerun without losing the finished
runs' training times (``train_seconds_last_run``) to a 0-step "resume".

**Goal-conditioned envs** (``Dict`` observations, gymnasium-robotics' mazes): the policy is
SB3's ``MultiInputPolicy``, chosen from the observation space. ``--her`` (off-policy algorithms
only) trains with SB3's ``HerReplayBuffer`` (goal selection ``"future"``, 4 sampled goals per
transition; recorded in the manifest's ``"her"``), and learning starts after one episode's time
limit (HER samples only finished episodes) unless ``learning_starts`` is given. Checkpoints keep
the HER buffer, and a resume reloads it with the training env (SB3 needs the env to load one);
the final ``model.zip`` is saved without the HER buffer settings, so that it loads without an
env (:func:`residual_mppi_gym.assets.load_prior`) into a plain ``DictReplayBuffer``; its policy
and critic are the trained ones.

**A checkpoint without its replay buffer** (only ``model_<steps>_steps.zip`` kept, e.g. committed
to a repository while the ~60 MB buffer was not, and the working copy lost): an off-policy resume
first collects ``--refill-steps`` env steps (default 10,000) with the checkpoint's own stochastic
policy and no updates (:func:`refill_replay_buffer`), then trains on. Those steps count toward
``--steps``; each refill is listed in ``checkpoints/buffer_refills.json`` and the manifest's
``"buffer_refills"``. The run is then no longer the same as an uninterrupted one (its buffer
lacks the older transitions): the manifest says so.

**Warm starts** (``--init-from hopper_sac --critic-warmup 20000``): a fresh run takes its networks
(policy, critics and targets, SAC's entropy coefficient) and observation statistics from a prior
(:mod:`residual_mppi_gym.priors.warm_start`) and records what it began from in the manifest
(``"init_from"``: name, ``model.zip`` and its SHA-256). The replay buffer starts empty, and
updates on a nearly empty buffer undo the actor within a few hundred steps (measured on Hopper:
3161 → 295 after 200 updates), so ``--critic-warmup`` holds the actor while the critic learns
on the prior's own transitions.

**Flips** (``--terminate-on-flip``, ``--flip-up-z``): a training episode ends on the step the root
body tilts past a threshold (:class:`~residual_mppi_gym.wrappers.termination.FlipTermination`,
inside SB3's ``Monitor``), so an Ant that turns over loses every later reward instead of lying
on its back to the time limit; ``--tilt-penalty W`` charges ``W · (1 − up_z)`` per step
(:class:`~residual_mppi_gym.wrappers.tilt.TiltPenalty`), a cost that grows before the flip. The
manifest's evaluation runs on the env as it is.

**Lap metrics**: when the env reports finished laps in its step infos (``lap_time``,
``lap_off_course_steps``, as the racetrack env does), the manifest also records them
(``eval_laps``: every lap and the flying laps, those after each episode's first).
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from collections.abc import Sequence
from dataclasses import asdict
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from residual_mppi_gym.errors import CorruptFileError, UntrustedFileError
from residual_mppi_gym.pipelines.prior_checkpoints import (
    VEC_NORMALIZE,
    _read_record,
    _resume_point,
    _vec_normalize_checkpoint,
    _write_record,
    save_vec_normalize,
)
from residual_mppi_gym.pipelines.prior_config import (
    HER_KWARGS,
    PriorTrainingConfig,
    TrainingHooks,
    algo_discount,
    env_factory,
    policy_and_kwargs,
)
from residual_mppi_gym.pipelines.prior_evaluation import evaluate_prior, lap_summary
from residual_mppi_gym.pipelines.replay_refill import (
    _INIT_FROM_FORMAT,
    DEFAULT_REFILL_STEPS,
    INIT_FROM_RECORD,
    _append_refill,
    _init_from_record,
    _read_refills,
    _with_progress,
    refill_replay_buffer,
)
from residual_mppi_gym.pipelines.trainer_arguments import (
    add_refill_argument,
    add_resume_trust_argument,
    check_training_arguments,
    harden_training_arguments,
)
from residual_mppi_gym.priors.algorithms import ALGOS, algo_class  # algo_class: re-exported here too
from residual_mppi_gym.utils import cli_args
from residual_mppi_gym.utils.cli_args import cli_words
from residual_mppi_gym.utils.io import atomic_path, atomic_write_json
from residual_mppi_gym.utils.pipeline import (
    add_config_arguments,
    config_from_args,
    file_hashes,
    read_manifest,
    reproduce_command,
    write_manifest,
)

if TYPE_CHECKING:
    from stable_baselines3.common.vec_env import VecNormalize


def _finished_manifest(out: Path, config: PriorTrainingConfig, hooks: TrainingHooks) -> dict[str, Any] | None:
    """The manifest of ``out`` if it is this config's finished run (same config and steps, files intact), else ``None``."""
    path = out / "manifest.json"
    try:
        manifest = read_manifest(path)
    except (OSError, CorruptFileError):
        return None  # none, or damaged: train (or resume) and rewrite it
    if not isinstance(manifest, dict) or manifest.get("total_steps") != config.total_steps:
        return None
    try:
        same = json.loads(json.dumps({"config": asdict(config), **hooks.manifest}))
    except (TypeError, ValueError):  # an entry JSON cannot hold: not comparable, train as before
        return None
    if any(manifest.get(key) != value for key, value in same.items()):
        return None
    files = manifest.get("files")
    if not isinstance(files, dict) or "model.zip" not in files or not all((out / name).is_file() for name in files):
        return None
    return manifest if file_hashes(out, list(files)) == files else None  # what write_manifest recorded, recomputed


def train_prior(
    config: PriorTrainingConfig,
    out_dir: str | Path,
    *,
    command: str | None = None,
    trusted: bool = False,
    hooks: TrainingHooks | None = None,
    refill_steps: int = DEFAULT_REFILL_STEPS,
) -> dict[str, Any]:
    """Train (or resume training) a prior and write ``model.zip`` and ``manifest.json``.

    Args:
        config: What to train.
        out_dir: Output folder; an existing ``checkpoints/`` inside it is resumed from.
        command: The command line to record in the manifest.
        trusted: Resume from any checkpoint in ``out_dir/checkpoints`` (SB3's loader and
            ``pickle``: they can execute code), not only those this trainer's record lists
            (see the module docstring).
        hooks: Env wrapping, model initialisation, extra callbacks and manifest entries
            (:class:`TrainingHooks`); none by default.
        refill_steps: Resuming an off-policy checkpoint whose replay buffer is gone (only the
            model was kept, e.g. committed): env steps collected with the checkpoint's policy,
            without updates, before training goes on (see the module docstring).

    Returns:
        The manifest written to ``out_dir / "manifest.json"``.

    Raises:
        UntrustedFileError: checkpoints to resume that the record does not list, without ``trusted``.
    """
    import torch
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.env_util import make_vec_env

    if refill_steps < 0:
        raise ValueError(f"refill_steps must be >= 0 (env steps), got {refill_steps}")
    hooks = hooks or TrainingHooks()
    out = Path(out_dir)
    finished = _finished_manifest(out, config, hooks)
    if finished is not None:
        print(f"{out} is already trained to {config.total_steps} steps with this config (manifest.json)", flush=True)
        return finished
    torch.set_num_threads(config.torch_threads)
    ckpt_dir = out / "checkpoints"
    ckpt_dir.mkdir(parents=True, exist_ok=True)
    _read_refills(ckpt_dir)  # a damaged record fails now, not after the training
    cls = algo_class(config.algo)
    venv = make_vec_env(
        env_factory(config), n_envs=config.n_envs, seed=config.seed, env_kwargs=config.env_kwargs, wrapper_class=hooks.wrap_env
    )
    from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm

    off_policy = issubclass(cls, OffPolicyAlgorithm)  # replay buffers: checkpointed with the model

    latest = _resume_point(ckpt_dir, config.normalize, trusted)
    try:
        record = _read_record(ckpt_dir) or {}
    except CorruptFileError:
        if not trusted:
            raise
        record = {}  # trusted: the damaged record is rewritten with the next checkpoint
    start = None  # the prior a fresh run continues from (config.init_from)
    if latest is None and config.init_from is not None:
        from residual_mppi_gym.priors import warm_start

        start = warm_start.load_warm_start(config.init_from, config.algo, trusted=trusted)
        warm_start.check_normalization(start, config.normalize, config.init_from)
        # a resume's manifest reads it; wrapped, as the record's own "sha256" is the source zip's
        init_from = {"format": _INIT_FROM_FORMAT, "record": start.record(config.init_from)}
        atomic_write_json(ckpt_dir / INIT_FROM_RECORD, init_from, sealed=True)
    normalizer: VecNormalize | None = None  # the VecNormalize wrapping venv, with config.normalize
    if config.normalize:
        from stable_baselines3.common.vec_env import VecNormalize

        from residual_mppi_gym.priors.statistics_files import read_vec_normalize_npz

        stats = _vec_normalize_checkpoint(ckpt_dir, latest[0]) if latest is not None else None
        if stats is not None and stats.exists():
            normalizer = read_vec_normalize_npz(stats, venv=venv)
            normalizer.training = True
        elif stats is not None and latest is not None:  # (stats is set exactly when latest is)
            raise FileNotFoundError(
                f"expected {stats} beside checkpoint {latest[1].name} (this run normalizes observations), got none: "
                "a checkpoint without its statistics cannot be resumed; remove the checkpoints or train without --normalize"
            )
        else:
            normalizer = VecNormalize(venv, norm_obs=True, norm_reward=config.normalize_reward, gamma=algo_discount(cls, config))
            if start is not None:
                warm_start.copy_statistics(start, normalizer)
        venv = normalizer
    policy, algo_kwargs = policy_and_kwargs(cls, config, venv)
    refill = 0  # steps this run collects without updates into an empty buffer (a checkpoint without one)
    if latest is None:
        model = cls(policy, venv, seed=config.seed, verbose=0, **algo_kwargs)
        if start is not None:
            warm_start.copy_networks(start, model, str(config.init_from))
        if hooks.prepare_model is not None:
            hooks.prepare_model(model)
        done_steps = 0
    else:
        done_steps, path = latest
        model = cls.load(path, env=venv)
        buffer = ckpt_dir / f"replay_buffer_{done_steps}_steps.pkl"
        if isinstance(model, OffPolicyAlgorithm) and buffer.exists():
            model.load_replay_buffer(buffer)
        elif isinstance(model, OffPolicyAlgorithm):
            refill = min(refill_steps, max(config.total_steps - done_steps, 0))
            print(
                f"{path.name} has no replay buffer beside it ({buffer.name}): collecting {refill} steps with its policy, "
                "without updates, before training goes on",
                flush=True,
            )
        print(f"resuming from {path} ({done_steps} steps)", flush=True)

    class _Checkpoint(BaseCallback):
        """Every ``checkpoint_every`` steps: model, replay buffer (off-policy), statistics, listed in the record.

        On-policy algorithms save from ``_on_step``. Off-policy ones save at the end of the rollout
        instead: SB3 calls ``on_step`` before it stores that step's transition, so a buffer saved
        there would lack it and a resume would lose one transition per checkpoint; at the rollout's
        end the buffer holds every step counted in ``num_timesteps``.
        """

        last = done_steps

        def _due(self) -> bool:
            return self.num_timesteps // config.checkpoint_every > self.last // config.checkpoint_every

        def _on_step(self) -> bool:
            if not off_policy and self._due():
                self._save(self.num_timesteps)
            return True

        def _on_rollout_end(self) -> None:
            if off_policy and self._due():
                self._save(self.num_timesteps)

        def _save(self, steps: int) -> None:
            from residual_mppi_gym.utils.integrity import sha256_file

            written = []
            if config.normalize:  # first: a checkpoint is only resumed once its model is there
                written.append(_vec_normalize_checkpoint(ckpt_dir, steps))
                save_vec_normalize(venv, written[-1])
            written.append(ckpt_dir / f"model_{steps}_steps.zip")
            with atomic_path(written[-1]) as tmp:
                self.model.save(tmp)
            if isinstance(self.model, OffPolicyAlgorithm):
                written.append(ckpt_dir / f"replay_buffer_{steps}_steps.pkl")
                with atomic_path(written[-1]) as tmp:
                    self.model.save_replay_buffer(tmp)
            # Listed once all are written: an interrupted save leaves the previous checkpoint the resumable one.
            record.update({path.name: sha256_file(path) for path in written})
            _write_record(ckpt_dir, record)
            self.last = steps
            if off_policy:  # keep only the newest buffer: they are large
                for old in ckpt_dir.glob("replay_buffer_*_steps.pkl"):
                    if old.name != f"replay_buffer_{steps}_steps.pkl":
                        old.unlink()
                        record.pop(old.name, None)
                _write_record(ckpt_dir, record)

    started = time.time()
    remaining = config.total_steps - done_steps
    if remaining > 0:
        callback = [_Checkpoint(), *hooks.callbacks]
        if config.critic_warmup:
            from residual_mppi_gym.priors.warm_start import CriticWarmup

            callback.insert(1, CriticWarmup(config.critic_warmup))
        if refill:  # recorded first: an interrupted refill happened all the same
            _append_refill(ckpt_dir, done_steps, refill)
            refill_replay_buffer(model, refill, callback)
        if remaining - refill > 0:
            model.learn(
                total_timesteps=remaining - refill,
                callback=_with_progress(callback, config.algo.upper()),
                reset_num_timesteps=False,
            )
    elapsed = time.time() - started
    vec_normalize = normalizer
    if normalizer is not None:
        normalizer.training, normalizer.norm_reward = False, False  # frozen statistics: what the policy reads from now on
        save_vec_normalize(normalizer, out / VEC_NORMALIZE)
    with atomic_path(out / "model.zip") as tmp:
        # A HerReplayBuffer needs the env to be rebuilt on load: leave its settings out of the final
        # model, which then loads without an env (into a plain DictReplayBuffer), policy unchanged.
        model.save(tmp, exclude=["replay_buffer_class", "replay_buffer_kwargs"] if config.her else None)
    from residual_mppi_gym.priors import sb3_files

    try:
        plain: dict[str, Any] | None = sb3_files.describe_model(model, out / "model.zip")
        plain_note = None
    except ValueError as exc:  # e.g. a custom activation: this model.zip loads only with trusted=True
        plain, plain_note = None, f"model.zip cannot be loaded without unpickling: {exc}"
    laps: list[tuple[int, float, int]] = []
    successes: list[bool] = []
    mean, std = evaluate_prior(
        model,
        config.env_id,
        config.env_kwargs,
        config.eval_episodes,
        config.seed,
        vec_normalize=vec_normalize,
        laps=laps,
        successes=successes,
        wrap_env=hooks.wrap_env,
    )

    her = None
    if config.her and isinstance(model, OffPolicyAlgorithm):  # (her=True is refused for the others)
        her = {**HER_KWARGS, "learning_starts": int(model.learning_starts)}
    manifest = {
        "env_id": config.env_id,
        "algo": config.algo.upper(),
        "total_steps": config.total_steps,
        "seed": config.seed,
        "config": asdict(config),
        "eval_return_mean": mean,
        "eval_return_std": std,
        "eval_episodes": config.eval_episodes,
        "vec_normalize": VEC_NORMALIZE if config.normalize else None,
        "policy": policy,
        "her": her,
        "sb3": plain,
        "train_seconds_last_run": round(elapsed, 1),
        "train_steps_last_run": max(remaining, 0),
        "machine": f"{platform.machine()} {platform.processor() or ''}".strip(),
    }
    if laps:
        manifest["eval_laps"] = lap_summary(laps)
    if successes:
        manifest["eval_success_rate"] = float(np.mean(successes))
    if plain_note:
        manifest["sb3_note"] = plain_note
    if config.init_from is not None:
        manifest["init_from"] = _init_from_record(config.init_from, ckpt_dir)
    refills = _read_refills(ckpt_dir)
    if refills:
        manifest["buffer_refills"] = refills
    manifest.update(hooks.manifest)
    files = ["model.zip", *([VEC_NORMALIZE] if config.normalize else [])]
    written = write_manifest(out, manifest, files=files, command=command)
    venv.close()
    return written


def main(argv: Sequence[str] | None = None, prog: str | None = None) -> None:
    """Command-line entry point (``prog``: the program name its usage line shows)."""
    parser = argparse.ArgumentParser(prog=prog, description=__doc__.split("\n")[0])
    where = parser.add_mutually_exclusive_group(required=True)
    where.add_argument("--env-id", help="Gymnasium id")
    where.add_argument("--task", help="a task preset: its env id and env kwargs (e.g. ant: the paper's 27-dim Ant)")
    add_config_arguments(parser, PriorTrainingConfig, skip=("env_id",), flags={"total_steps": "--steps"},
                         choices={"algo": ALGOS})  # fmt: skip
    parser.add_argument("--out", required=True, type=cli_args.output_dir, help="the run folder (model, checkpoints, manifest)")
    add_resume_trust_argument(parser)
    add_refill_argument(parser)
    harden_training_arguments(parser)
    args = parser.parse_args(argv)
    env_id, env_kwargs = args.env_id, args.env_kwargs
    if args.task is not None:
        from residual_mppi_gym.tasks import TASKS, get_task

        if args.task not in TASKS:
            parser.error(f"argument --task: expected one of {', '.join(sorted(TASKS))}, got {args.task!r}")
        task = get_task(args.task)
        env_id, env_kwargs = task.env_id, {**task.env_kwargs, **args.env_kwargs}
    try:
        config = config_from_args(PriorTrainingConfig, args, env_id=env_id, env_kwargs=env_kwargs)
    except ValueError as exc:
        parser.error(str(exc))
    check_training_arguments(parser, config, "--env-id" if args.task is None else "--task")
    command = reproduce_command("python -m residual_mppi_gym.pipelines.train_prior", argv)
    try:
        manifest = train_prior(config, args.out, command=command, trusted=args.trusted, refill_steps=args.refill_steps)
    except UntrustedFileError as exc:
        parser.error(cli_words(str(exc)))
    except (ValueError, FileNotFoundError) as exc:
        if str(exc).startswith("init_from="):  # the warm start's errors: name the option
            parser.error(f"argument --init-from: {str(exc).removeprefix('init_from=')}")
        raise
    print(json.dumps({k: manifest[k] for k in ("env_id", "algo", "total_steps", "eval_return_mean", "eval_return_std")}))


if __name__ == "__main__":
    from residual_mppi_gym.utils.cli_args import run_module

    run_module(main, "python -m residual_mppi_gym.pipelines.train_prior")
