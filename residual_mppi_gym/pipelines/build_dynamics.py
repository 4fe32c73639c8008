"""Build a task's shipped learned dynamics model, resumably, with a manifest of how it was made.

Run as a module::

    python -m residual_mppi_gym.pipelines.build_dynamics --task swimmer --steps 20000 --train-steps 3000 --out runs/swimmer_mlp

The paper's offline pipeline (Appendix "Offline Dynamics Training"), for one task preset
(:func:`residual_mppi_gym.tasks.get_task`):

1. **Data.** ``--steps`` transitions of the task's shipped prior with exploration noise: the
   executed action is *sampled* from the prior's own distribution, as the paper does
   (:class:`~residual_mppi_gym.wrappers.ExplorationNoiseCollector` with ``prior=``), collection
   seed ``--collect-seed``; plus ``--heldout-steps`` transitions collected the same way with
   another seed (``--heldout-seed``), never trained on. Envs come from ``task.make_env()`` (so
   Ant gets its kwargs).
2. **Model.** :class:`~residual_mppi_gym.dynamics.MLPDynamics` (4×256 Mish, predicting ``Δobs``),
   trained by :func:`~residual_mppi_gym.dynamics.train_dynamics` with the multi-step loss
   (``H=8``, ``γ=0.9``); the best weights on 10% validation episodes of the training data are kept.
3. **Evidence.** The open-loop error over ``H`` steps on the held-out episodes
   (:func:`~residual_mppi_gym.dynamics.open_loop_error`).

``--out`` receives ``model.pt`` and ``manifest.json`` (the format of the shipped
``assets/dynamics/*/manifest.json``, whose ``"files"`` records ``model.pt``'s SHA-256, checked by
:func:`~residual_mppi_gym.assets.load_dynamics`); ``--data`` (default: ``--out``) the datasets
``train.npz`` / ``heldout.npz`` with ``data.json`` (how they were collected, with the SHA-256 of
its content). The datasets are saved atomically every 5000 steps and reused by a rerun: an
interrupted collection resumes where its last save stopped (the resumed part uses reset and
sampling seeds offset by the steps already there, so it differs from an uninterrupted run's).
A rerun that asks for other data in the same ``--out`` is refused.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import torch

from residual_mppi_gym.dynamics.dataset import TransitionDataset
from residual_mppi_gym.dynamics.training import DynamicsTrainingConfig
from residual_mppi_gym.pipelines.collection import collect_transitions, describe_data, describe_noise
from residual_mppi_gym.pipelines.learn_dynamics import TRAINING_OPTIONS, LearnConfig, fit_dynamics, model_kind
from residual_mppi_gym.utils.integrity import read_sealed_json
from residual_mppi_gym.utils.io import atomic_write_json
from residual_mppi_gym.utils.pipeline import (
    add_config_arguments,
    config_from_args,
    config_record,
    reproduce_command,
    write_manifest,
)
from residual_mppi_gym.utils.provenance import machine_description

SAVE_EVERY = 5000


#: The shipped MLP models' training: :class:`~residual_mppi_gym.dynamics.training.DynamicsTrainingConfig`'s
#: defaults but 3,000 gradient steps at most and a patience of 100 evaluations, i.e. no early stop within them (the
#: shipped models' manifests were made with these; their reproduce commands rely on them).
BUILD_TRAINING = DynamicsTrainingConfig(max_steps=3_000, patience=100)


@dataclass(frozen=True)
class DynamicsBuildConfig:
    """What data to collect for a task's model and how to train it.

    Attributes:
        task: Task preset name (``halfcheetah``, ``hopper``, ``swimmer``, ``ant``, ...).
        steps: Training transitions to collect.
        heldout_steps: Held-out transitions (other seed) for the open-loop error.
        episode_steps: Time limit of the collection episodes (``None``: the env's own).
        collect_seed: Seed of the training data (resets and the prior's sampling).
        heldout_seed: Seed of the held-out data.
        training: How the model trains (:data:`BUILD_TRAINING` by default; options ``--train-steps``,
            ``--horizon``, ...: :data:`~residual_mppi_gym.pipelines.learn_dynamics.TRAINING_OPTIONS`); its
            ``horizon`` is also the reported open-loop error's, its seed and progress bar are :attr:`seed` and
            :attr:`progress`.
        hidden: Hidden widths of the MLP (paper: 4×256).
        activation: Activation of the MLP (paper: Mish).
        members: ``E``: 1 (default, the shipped models) builds one MLP; more build an
            :class:`~residual_mppi_gym.dynamics.EnsembleDynamics` of ``E`` MLPs on bootstrap resamples of the same
            training episodes (``--members E``; the same datasets, so ``--data`` can reuse a single model's).
        seed: Seed of the model's initial weights and of the training.
        torch_threads: ``torch.set_num_threads`` for the run.
        progress: Show tqdm progress bars.
        prior: A shipped prior to collect with instead of the task's (``None``: the task's), e.g.
            a new prior's model built before the task switches to it.
    """

    NESTED_OPTIONS: ClassVar[dict[str, dict[str, str]]] = {"training": TRAINING_OPTIONS}

    task: str
    steps: int = 20_000
    heldout_steps: int = 5_000
    episode_steps: int | None = None
    collect_seed: int = 1
    heldout_seed: int = 3
    training: DynamicsTrainingConfig = BUILD_TRAINING
    hidden: tuple[int, ...] = (256, 256, 256, 256)
    activation: str = "mish"
    members: int = 1
    seed: int = 0
    torch_threads: int = 1
    progress: bool = True
    prior: str | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.training, DynamicsTrainingConfig):
            raise TypeError(f"DynamicsBuildConfig.training must be a DynamicsTrainingConfig, got {type(self.training).__name__}")
        for name in ("steps", "heldout_steps", "torch_threads"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"DynamicsBuildConfig.{name} must be an integer >= 1, got {value!r}")
        horizon = self.training.horizon
        if self.episode_steps is not None and self.episode_steps < horizon:
            raise ValueError(
                f"DynamicsBuildConfig.episode_steps ({self.episode_steps}) must be >= horizon ({horizon}): "
                "windows of H steps never cross an episode boundary"
            )
        if self.collect_seed == self.heldout_seed:
            raise ValueError(f"collect_seed and heldout_seed must differ (held-out episodes), both are {self.collect_seed}")
        self.learn_config()  # validates the model's fields

    def learn_config(self) -> LearnConfig:
        """The :class:`~residual_mppi_gym.pipelines.learn_dynamics.LearnConfig` of the model and its training."""
        return LearnConfig(
            self.training, members=self.members, hidden=self.hidden, activation=self.activation, progress=self.progress
        )

    def training_config(self) -> DynamicsTrainingConfig:
        """The :class:`DynamicsTrainingConfig` these settings describe."""
        return self.learn_config().training_config(self.seed)

    def data_plan(self, env_id: str, prior: str) -> dict[str, Any]:
        """What the collected datasets depend on (a rerun must agree with it to reuse them)."""
        return {
            "task": self.task,
            "env_id": env_id,
            "prior": prior,
            "steps": self.steps,
            "heldout_steps": self.heldout_steps,
            "episode_steps": self.episode_steps,
            "collect_seed": self.collect_seed,
            "heldout_seed": self.heldout_seed,
            "actions": "sampled from the prior's own distribution",
        }


def collect_dataset(
    task: Any,
    prior: Any,
    path: Path,
    steps: int,
    seed: int,
    *,
    episode_steps: int | None = None,
    progress: bool = True,
) -> TransitionDataset:
    """``steps`` transitions of ``prior`` sampled from its own distribution, saved to ``path`` and reused.

    :func:`~residual_mppi_gym.pipelines.collection.collect_transitions` in the task's env.

    Args:
        task: The task (its ``make_env`` builds the env).
        prior: An SB3 model (sampled with ``predict(deterministic=False)``).
        path: The ``.npz`` the dataset is saved to (atomically, every 5000 steps and at the end)
            and read back from when it exists.
        steps: Transitions wanted in all.
        seed: Seed of the first reset and of the prior's sampling (a resumed collection offsets
            both by the transitions already there).
        episode_steps: Time limit of the episodes (``None``: the env's own).
        progress: Show a tqdm progress bar.

    Raises:
        ValueError: ``path`` holds more transitions than ``steps``.
    """
    env = task.make_env(**({} if episode_steps is None else {"max_episode_steps": episode_steps}))
    try:
        return collect_transitions(env, prior, steps, noise=None, seed=seed, path=path, save_every=SAVE_EVERY, progress=progress)
    finally:
        env.close()


def read_data_plan(path: str | os.PathLike) -> dict[str, Any]:
    """The content of a data folder's ``data.json`` (how its datasets were collected), its checksum checked.

    ``data.json`` carries the SHA-256 of its content (``"sha256"``, removed from what is
    returned). One written by an older version, without it, is read as it is: a data folder
    may hold datasets collected before checksums existed.

    Args:
        path: The ``data.json`` file.

    Raises:
        CorruptFileError: it is not a JSON object, or its content does not match its checksum
            (it was edited or damaged after it was written; naming the file).
    """
    redo = (
        "it records how the datasets beside it were collected: restore it, or delete it together with the datasets "
        "to collect them again"
    )
    return read_sealed_json(path, "data plan", redo)


def build_dynamics(
    config: DynamicsBuildConfig,
    out_dir: str | os.PathLike,
    *,
    data_dir: str | os.PathLike | None = None,
    command: str | None = None,
) -> dict[str, Any]:
    """Collect (or reuse) the data, train the model, measure it, write ``model.pt`` and ``manifest.json``.

    Args:
        config: What to build.
        out_dir: Folder of ``model.pt`` and ``manifest.json``.
        data_dir: Folder of the datasets (default ``out_dir``; see the module docstring).
        command: The command line to record in the manifest.

    Returns:
        The manifest written to ``out_dir / "manifest.json"``.

    Raises:
        ValueError: ``data_dir`` holds datasets collected another way.
        CorruptFileError: ``data_dir``'s ``data.json`` (or a dataset) does not match its checksum.
        KeyError: unknown task.
        FileNotFoundError: the prior (the task's, or ``config.prior``) is not shipped.
    """
    from residual_mppi_gym.assets import load_prior
    from residual_mppi_gym.tasks import get_task

    torch.set_num_threads(config.torch_threads)
    task = get_task(config.task)
    prior_name = config.prior or task.prior
    prior = load_prior(prior_name)  # before anything is written: a prior that is not shipped stops here
    out = Path(out_dir)
    data = Path(data_dir) if data_dir is not None else out
    out.mkdir(parents=True, exist_ok=True)
    data.mkdir(parents=True, exist_ok=True)
    plan = config.data_plan(task.env_id, prior_name)
    plan_path = data / "data.json"
    earlier = 0.0  # seconds earlier runs spent collecting (recorded once their collection finished)
    if plan_path.exists():
        found = read_data_plan(plan_path)
        earlier = found.pop("collect_seconds", 0.0)
        if found != plan:
            raise ValueError(
                f"{data} holds datasets collected with {found}; this run asks for {plan}. Use another --data/--out or "
                f"delete {data / 'train.npz'}, {data / 'heldout.npz'} and {plan_path}"
            )
    atomic_write_json(plan_path, {**plan, "collect_seconds": earlier}, sealed=True)
    started = time.time()
    kwargs: dict[str, Any] = {"episode_steps": config.episode_steps, "progress": config.progress}
    train = collect_dataset(task, prior, data / "train.npz", config.steps, config.collect_seed, **kwargs)
    heldout = collect_dataset(task, prior, data / "heldout.npz", config.heldout_steps, config.heldout_seed, **kwargs)
    collect_seconds = earlier + round(time.time() - started, 1)
    atomic_write_json(plan_path, {**plan, "collect_seconds": collect_seconds}, sealed=True)

    env = task.make_env()
    model, report = fit_dynamics(env.observation_space, env.action_space, train, heldout, config.learn_config(),
                                 seed=config.seed, noise=describe_noise(None), collect_seconds=collect_seconds)  # fmt: skip
    env.close()
    error, median, train_seconds = np.array(report.open_loop_error), np.array(report.open_loop_error_median), report.train_seconds
    model.save(out / "model.pt", task=config.task, env_id=task.env_id, prior=prior_name, horizon=config.training.horizon,
               train_steps=report.gradient_steps, best_step=report.best_step, open_loop_error=error.tolist())  # fmt: skip

    widths = config.hidden
    hidden = f"{len(widths)}x{widths[0]}" if len(set(widths)) == 1 else "-".join(str(h) for h in widths)
    manifest = {
        "data": f"{describe_data(train)} of the shipped {prior_name} prior with actions sampled from its own distribution "
        f"(exploration noise as in the paper), collection seed {config.collect_seed}",
        "env_id": task.env_id,
        "machine": f"{machine_description()}; {train_seconds:.0f} s of training",
        "model": f"{model_kind(model)}, {hidden} {config.activation.capitalize()}, predicts \u0394obs with stored normalisation",
        "open_loop_error_heldout": f"normalised MSE per step over {config.training.horizon} open-loop steps on "
        f"{len(heldout.episode_ids())} held-out noisy episodes (seed {config.heldout_seed}): "
        f"{[float(f'{e:.3g}') for e in error]}",
        "training": {
            "batch_size": config.training.batch_size,
            "gradient_steps": report.gradient_steps,
            "learning_rate": config.training.learning_rate,
            "loss": f"multi-step, H={config.training.horizon}, gamma={config.training.discount}",
            "seed": config.seed,
            "val_fraction": config.training.val_fraction,
            "best_step": report.best_step,
            "stopped_early": report.stopped_early,
            "val_loss": [list(v) for v in report.val_loss],
        },
        "task": config.task,
        "prior": prior_name,
        "open_loop_error_per_step": error.tolist(),
        "open_loop_error_median_per_step": median.tolist(),
        "heldout": {"transitions": len(heldout), "episodes": len(heldout.episode_ids()), "seed": config.heldout_seed},
        "config": config_record(config),
        "collect_seconds": round(collect_seconds, 1),
        "train_seconds": round(train_seconds, 1),
    }
    manifest = write_manifest(out, manifest, files=["model.pt"], command=command)
    return manifest


def main(argv: Sequence[str] | None = None) -> None:
    """Command-line entry point."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--out", required=True, help="folder of model.pt and manifest.json")
    parser.add_argument("--data", default=None, help="folder of the collected datasets (default: --out)")
    add_config_arguments(parser, DynamicsBuildConfig, flags={"learning_rate": "--lr"},
                         skip=("val_fraction", "hidden", "activation"),
                         help={"task": "task preset (swimmer, halfcheetah, hopper, ant, pointmaze)"})  # fmt: skip
    args = parser.parse_args(argv)
    config = config_from_args(DynamicsBuildConfig, args)
    command = reproduce_command("python -m residual_mppi_gym.pipelines.build_dynamics", argv)
    manifest = build_dynamics(config, args.out, data_dir=args.data, command=command)
    print(json.dumps({k: manifest[k] for k in ("env_id", "open_loop_error_per_step", "train_seconds", "collect_seconds")}))


if __name__ == "__main__":
    from residual_mppi_gym.utils.cli_args import run_module

    run_module(main, "python -m residual_mppi_gym.pipelines.build_dynamics")
