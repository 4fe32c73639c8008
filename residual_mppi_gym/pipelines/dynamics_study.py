"""The dynamics issue's evidence on HalfCheetah-v5, in one resumable command.

    python -m residual_mppi_gym.pipelines.dynamics_study --prior halfcheetah_sac --out runs/dynamics_study
    python -m residual_mppi_gym.pipelines.dynamics_study --prior runs/my_sac/model.zip --trusted --out runs/dynamics_study

``--prior`` is a shipped prior's name (loaded pickle-free and hash-checked) or a SAC
``model.zip`` / prior folder: SB3's loader unpickles a zip's serialized entries, which can
execute code, so a path needs ``--trusted`` (only for files you made or trust). A path into the
shipped assets counts as the shipped prior.

1. **Data.** Transitions from the SAC prior with exploration noise (actions sampled from the
   prior's own distribution, as the paper) and without (its deterministic actions), plus
   held-out noisy episodes with other seeds.
2. **Open-loop error over 8 steps** on the held-out episodes for the same 4×256 Mish network
   trained with the multi-step loss (H=8, γ=0.9) and with the one-step loss, each on noisy
   and on noise-free data, with the same gradient-step budget.
3. **Fine-tuning.** Residual-MPPI (zero-shot, the multi-step/noisy model) customizes the
   prior with the paper's add-on ``−10·|hind-leg angle|``; after each of
   ``--finetune-rounds`` planner episodes the model is fine-tuned on what was executed
   (``OnlineDynamicsFinetuner``); the open-loop error on a separate planner episode's
   states, and that episode's rewards, are compared before (zero-shot) and after (few-shot).
4. **Learned vs true simulator.** The same planner with the learned model and with
   ``MuJoCoSimulatorDynamics`` on the same seeds: basic, add-on and total reward.

Each stage writes its result to ``--out`` and is skipped when it is already there.
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from residual_mppi_gym.dynamics import MLPDynamics, TransitionDataset, open_loop_error
from residual_mppi_gym.dynamics.training import DynamicsTrainingConfig
from residual_mppi_gym.errors import UntrustedFileError
from residual_mppi_gym.pipelines.arguments import load_prior_argument
from residual_mppi_gym.pipelines.collection import collect_transitions
from residual_mppi_gym.pipelines.learn_dynamics import LearnConfig, fit_dynamics
from residual_mppi_gym.planner.config import MPPIConfig
from residual_mppi_gym.utils.figures import pyplot
from residual_mppi_gym.utils.finite import require_finite_action
from residual_mppi_gym.utils.integrity import read_sealed_json
from residual_mppi_gym.utils.io import atomic_write_json
from residual_mppi_gym.utils.pipeline import add_config_arguments, config_from_args
from residual_mppi_gym.wrappers import ExplorationNoiseCollector, OnlineDynamicsFinetuner, ResidualMPPIWrapper

ENV_ID = "HalfCheetah-v5"
HIND_LEG = 2  # obs index of the back-thigh angle (FIELD_NOTES)


def hind_leg_penalty(obs: torch.Tensor, action: torch.Tensor, next_obs: torch.Tensor) -> torch.Tensor:
    """The paper's HalfCheetah add-on ``−10·|θ_hind|`` on the state reached, ``(N,)``."""
    return -10.0 * next_obs[:, HIND_LEG].abs()


def study_planner_config(samples: int) -> MPPIConfig:
    """The paper's HalfCheetah planning row (noise column read as a variance, as its release does)."""
    return MPPIConfig(
        horizon=2,
        samples=samples,
        noise_std=0.017**0.5,
        temperature=5e-5,
        prior_weight=1e-7,
        discount=0.9,
        control_cost="quadratic",  # pinned: the package default is "none" since issue 16
    )


def stage(out: Path, name: str, fn: Any) -> Any:
    """Run ``fn`` unless ``out/name.json`` exists; store its result there atomically."""
    path = out / f"{name}.json"
    if path.exists():
        print(f"[{name}] already done: {path}")
        return read_sealed_json(path, "study stage", "delete it to run the stage again")
    started = time.time()
    result = fn()
    result["seconds"] = round(time.time() - started, 1)
    atomic_write_json(path, result, sealed=True)
    print(f"[{name}] {json.dumps(result)[:400]}")
    return result


def dataset(out: Path, name: str, model: Any, steps: int, noisy: bool, seed: int) -> TransitionDataset:
    """Load ``out/name.npz`` or collect it: prior samples (``noisy``) or its deterministic actions.

    :func:`~residual_mppi_gym.pipelines.collection.collect_transitions`, saved every 5000 steps (an
    interrupted collection continues).
    """
    path = out / f"{name}.npz"
    env = gym.make(ENV_ID)
    if path.exists():
        return TransitionDataset.load(path, env.observation_space, env.action_space)
    model.set_random_seed(seed)
    return collect_transitions(env, model, steps, noise=None if noisy else 0.0, seed=seed, path=path, progress=True)


def run_planner(env: gym.Env, model: Any, seed: int, steps: int) -> dict[str, float]:
    """One episode of at most ``steps`` steps; sums of ``info``'s basic and add-on rewards."""
    obs, _ = env.reset(seed=seed)
    basic = addon = angle = 0.0
    taken = 0
    while taken < steps:
        action = require_finite_action(model.predict(obs, deterministic=True)[0], "the study prior's action")
        obs, _, terminated, truncated, info = env.step(action)
        basic += float(info["basic_reward"])
        addon += float(info["addon_reward"])
        angle += abs(float(obs[HIND_LEG]))
        taken += 1
        if terminated or truncated:
            break
    return {"basic": basic, "addon": addon, "total": basic + addon, "mean_abs_angle": angle / taken, "steps": taken}


def customized(prior: Any, dynamics: Any, samples: int, env: gym.Env | None = None) -> ResidualMPPIWrapper:
    """HalfCheetah customized with the hind-leg add-on, planning with ``dynamics``."""
    return ResidualMPPIWrapper(env or gym.make(ENV_ID), prior, hind_leg_penalty, dynamics, config=study_planner_config(samples))


def load_study_prior(prior: str, *, trusted: bool = False) -> Any:
    """The study's HalfCheetah prior: a shipped prior's name, or (``trusted``) a SAC ``model.zip`` / prior folder.

    :func:`residual_mppi_gym.pipelines.arguments.load_prior_argument` with ``algo="SAC"``.

    Raises:
        UntrustedFileError: a path outside the shipped assets without ``trusted=True``.
        FileNotFoundError: neither a shipped name nor an existing path.
    """
    return load_prior_argument(prior, trusted=trusted, algo="SAC")


@dataclass(frozen=True)
class DynamicsStudyConfig:
    """The study's budget.

    Attributes:
        steps: Transitions per training dataset.
        train_steps: Gradient steps per model.
        samples: Planner K.
        episode_steps: Steps per planner episode.
        heldout_steps: Held-out noisy transitions.
        finetune_rounds: Planner episodes, each followed by fine-tuning.
        threads: torch.set_num_threads of the study.
    """

    steps: int = 20_000
    train_steps: int = 3000
    samples: int = 1000
    episode_steps: int = 300
    heldout_steps: int = 5000
    finetune_rounds: int = 3
    threads: int = 2


def main(argv: list[str] | None = None) -> None:
    """Command-line entry point."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument(
        "--prior", required=True, help="HalfCheetah-v5 SAC prior: a shipped name (halfcheetah_sac) or a model.zip"
    )
    parser.add_argument(
        "--trusted",
        action="store_true",
        help="allow a --prior path: SB3 model zips unpickle entries and can execute code (only for files you made or trust)",
    )
    parser.add_argument("--out", default="runs/dynamics_study")
    add_config_arguments(parser, DynamicsStudyConfig)
    args = parser.parse_args(argv)
    study = config_from_args(DynamicsStudyConfig, args)
    torch.set_num_threads(study.threads)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    try:
        prior = load_study_prior(args.prior, trusted=args.trusted)
    except UntrustedFileError as exc:
        parser.error(str(exc))
    env = gym.make(ENV_ID)
    noisy = dataset(out, "data_noisy", prior, study.steps, True, seed=1)
    clean = dataset(out, "data_clean", prior, study.steps, False, seed=2)
    held_out = dataset(out, "data_heldout", prior, study.heldout_steps, True, seed=3)

    def model_path(name: str) -> Path:
        return out / f"model_{name}.pt"

    def train(name: str, data: TransitionDataset, horizon: int) -> dict[str, Any]:
        training = DynamicsTrainingConfig(horizon=horizon, max_steps=study.train_steps, patience=100)  # no early stop in it
        cfg = LearnConfig(training, progress=True)
        model, report = fit_dynamics(env.observation_space, env.action_space, data, held_out, cfg, seed=0, report_horizon=8)
        model.save(model_path(name), horizon=horizon, data=name, train_steps=report.gradient_steps)
        val_loss = [list(v) for v in report.val_loss]
        return {"open_loop_error": list(report.open_loop_error), "best_step": report.best_step, "val_loss": val_loss}

    results: dict[str, Any] = {}
    for data_name, data in (("noisy", noisy), ("clean", clean)):
        for loss_name, horizon in (("multistep", 8), ("onestep", 1)):
            name = f"{loss_name}_{data_name}"
            results[name] = stage(out, f"train_{name}", lambda d=data, n=name, h=horizon: train(n, d, h))

    def finetune() -> dict[str, Any]:
        model = MLPDynamics.load(model_path("multistep_noisy"), env=env)
        data = TransitionDataset.load(out / "data_noisy.npz", env.observation_space, env.action_space, capacity=200_000)
        probe = ExplorationNoiseCollector(customized(prior, model, study.samples), noise_std=0.0)
        zero_shot = run_planner(probe, prior, seed=100, steps=study.episode_steps)  # planner-visited states, never trained on
        visited = probe.dataset
        before = open_loop_error(model, visited, 8)
        tuner = OnlineDynamicsFinetuner(customized(prior, model, study.samples), model, data, every=10**9)  # updated below
        rounds = []
        for episode in range(study.finetune_rounds):
            rounds.append(run_planner(tuner, prior, seed=101 + episode, steps=study.episode_steps))
            tuner.update()
        after = open_loop_error(model, visited, 8)
        few_shot = run_planner(customized(prior, model, study.samples), prior, seed=100, steps=study.episode_steps)
        model.save(model_path("finetuned"))
        return {
            "before": before.tolist(),
            "after": after.tolist(),
            "zero_shot_seed100": zero_shot,
            "few_shot_seed100": few_shot,
            "finetune_episodes": rounds,
            "visited": len(visited),
        }

    results["finetune"] = stage(out, "finetune", finetune)

    def learned_vs_simulator() -> dict[str, Any]:
        from residual_mppi_gym.dynamics.simulator import MuJoCoSimulatorDynamics

        rows: dict[str, list[dict[str, float]]] = {"prior": [], "learned": [], "simulator": []}
        learned = MLPDynamics.load(model_path("multistep_noisy"), env=env)
        for seed in (200, 201, 202):
            rows["prior"].append(run_planner(_Scored(gym.make(ENV_ID)), prior, seed, study.episode_steps))
            rows["learned"].append(run_planner(customized(prior, learned, study.samples), prior, seed, study.episode_steps))
            sim_env = gym.make(ENV_ID)
            simulator = customized(prior, MuJoCoSimulatorDynamics(sim_env), study.samples, env=sim_env)
            rows["simulator"].append(run_planner(simulator, prior, seed, study.episode_steps))
        return {k: {m: float(np.mean([r[m] for r in v])) for m in v[0]} for k, v in rows.items()}

    results["learned_vs_simulator"] = stage(out, "learned_vs_simulator", learned_vs_simulator)
    atomic_write_json(out / "summary.json", results)
    labels = {
        "multistep_noisy": "multi-step (H=8), noisy data",
        "onestep_noisy": "one-step, noisy data",
        "multistep_clean": "multi-step (H=8), noise-free data",
        "onestep_clean": "one-step, noise-free data",
    }
    curves = {label: results[key]["open_loop_error"] for key, label in labels.items()}
    print("figure:", plot_open_loop_errors(curves, out / "open_loop_error.png", f"{ENV_ID}, held-out episodes"))


def plot_open_loop_errors(curves: Mapping[str, Sequence[float]], path: str | Path, title: str = "") -> Path:
    """Open-loop prediction error vs step, one line per model; saved to ``path`` (PNG).

    Args:
        curves: Model name -> error at steps 1..H.
        path: Output file.
        title: Figure title.
    """
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(5.5, 3.6), dpi=120)
    for name, errors in curves.items():
        ax.plot(range(1, len(errors) + 1), errors, marker="o", label=name)
    ax.set_xlabel("open-loop step")
    ax.set_ylabel("normalised squared error per dimension")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path


class _Scored(gym.Wrapper):
    """Reports ``basic_reward`` and ``addon_reward`` in ``info`` for an un-customized env."""

    def reset(self, **kwargs: Any) -> tuple[Any, dict[str, Any]]:
        obs, info = self.env.reset(**kwargs)
        self._obs = obs
        return obs, info

    def step(self, action: Any) -> tuple[Any, Any, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = self.env.step(require_finite_action(action, "the incoming action"))
        t = torch.as_tensor
        info["basic_reward"] = float(reward)
        info["addon_reward"] = float(hind_leg_penalty(t(self._obs[None]), t(action[None]), t(obs[None]))[0])
        self._obs = obs
        return obs, reward, terminated, truncated, info


if __name__ == "__main__":
    from residual_mppi_gym.utils.cli_args import run_module

    run_module(main, "python -m residual_mppi_gym.pipelines.dynamics_study")
