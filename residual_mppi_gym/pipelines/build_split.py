r"""Build the shipped racetrack split-state model: collect, train, measure, write ``model.pt`` + ``manifest.json``.

Run as a module::

    python -m residual_mppi_gym.pipelines.build_split --out residual_mppi_gym/assets/dynamics/racetrack_split \\
        --data runs/racing_dynamics --policy prior --steps 60000

1. **Data.** ``--steps`` transitions on ``Racetrack-v0`` with ``start="random"`` (the whole loop)
   and the default 3 m run-off, episodes of at most ``--episode-steps``: the shipped
   ``racetrack_ppo`` prior's mode (``--policy prior``) or a scripted centre-line follower with
   a random target speed and a wandering lateral offset (``--policy scripted``), plus Gaussian
   exploration noise ``--noise-std`` (:class:`~residual_mppi_gym.wrappers.ExplorationNoiseCollector`).
   Held-out data: the same with other seeds, on the kinematic car and on ``vehicle="dynamical"``
   (the sim-to-sim check). Datasets are reused by a rerun that asks for the same data.
2. **Model.** :class:`~residual_mppi_gym.racing.split.SplitStateDynamics` trained by
   :func:`~residual_mppi_gym.dynamics.train_dynamics` (multi-step loss, ``H=8``, ``γ=0.9``).
3. **Evidence.** Open-loop errors of the dynamic state (position [m], heading [rad], speeds) at
   1, 5 and 15 steps on the held-out kinematic and dynamical episodes, with the exact kinematic
   model (:class:`~residual_mppi_gym.racing.model.KinematicCarModel`) as the reference.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
import torch

from residual_mppi_gym.dynamics.dataset import TransitionDataset
from residual_mppi_gym.dynamics.training import DynamicsTrainingConfig, train_dynamics
from residual_mppi_gym.envs import RACETRACK_ID
from residual_mppi_gym.pipelines.build_dynamics import read_data_plan
from residual_mppi_gym.racing import layout
from residual_mppi_gym.racing.split import SplitStateDynamics
from residual_mppi_gym.utils.io import atomic_write_json
from residual_mppi_gym.utils.pipeline import (
    add_config_arguments,
    config_from_args,
    config_record,
    read_manifest,
    reproduce_command,
    write_manifest,
)
from residual_mppi_gym.utils.provenance import machine_description

ENV_ID = f"residual_mppi_gym.envs:{RACETRACK_ID}"
PRIOR = "racetrack_ppo"
REPORT_STEPS = (1, 5, 15)
_CURVATURE = layout.OBS_COLUMNS.index("curvature")
_SIN_ERR, _COS_ERR = layout.OBS_COLUMNS.index("sin_heading_err"), layout.OBS_COLUMNS.index("cos_heading_err")


#: The split-state models' training: :class:`~residual_mppi_gym.dynamics.training.DynamicsTrainingConfig`'s
#: defaults but 4,000 gradient steps at most and a patience of 8 evaluations (the shipped ``racetrack_split`` and
#: ``racetrack_grip_split`` manifests were made with these; their reproduce commands rely on them).
SPLIT_TRAINING = DynamicsTrainingConfig(max_steps=4000, patience=8)


@dataclass(frozen=True)
class SplitBuildConfig:
    """What data to collect for the racetrack split model and how to train it.

    Attributes:
        policy: ``"prior"`` (the shipped prior ``prior``, its mode) or ``"scripted"``.
        steps: Training transitions.
        heldout_steps: Held-out transitions on the kinematic car, and again on the dynamical one.
        episode_steps: Time limit of the collection episodes [policy steps].
        noise_std: Std of the Gaussian exploration noise on both actions.
        collect_seed: Seed of the training data; held-out data use ``+1`` (kinematic) and ``+2`` (dynamical).
        training: How the model trains (:data:`SPLIT_TRAINING` by default; options ``--horizon``, ``--discount``,
            ``--train-steps``, ``--batch-size``, ``--learning-rate``, ``--patience``); its seed is :attr:`seed`, it
            shows no progress bar, and a continued model (:attr:`init`) keeps its normalisation.
        hidden: Hidden widths.
        history: Past states the network reads.
        frame: ``"body"`` or ``"world"`` (see :class:`SplitStateDynamics`).
        seed: Seed of the weights and of the training.
        init: A saved model to continue training (its architecture and normalisation are kept;
            ``hidden``, ``history`` and ``frame`` are then ignored): a second stage at a lower
            learning rate, Adam's stand-in for a decaying one.
        prior: The shipped prior of ``policy="prior"`` (``racetrack_grip_ppo`` for the grip car).
        vehicle: The car of the training and the first held-out data: ``"kinematic"`` or
            ``"grip"`` (the friction-circle car); the second held-out set is always on
            ``"dynamical"`` (the sim-to-sim shift).
        grip: The grip car's friction circle [m/s²].
    """

    NESTED_OPTIONS: ClassVar[dict[str, dict[str, str]]] = {
        "training": {
            "horizon": "horizon",
            "discount": "discount",
            "max_steps": "train_steps",
            "batch_size": "batch_size",
            "learning_rate": "learning_rate",
            "patience": "patience",
        }
    }

    policy: str = "prior"
    steps: int = 60_000
    heldout_steps: int = 10_000
    episode_steps: int = 200
    noise_std: float = 0.3
    collect_seed: int = 11
    training: DynamicsTrainingConfig = SPLIT_TRAINING
    hidden: tuple[int, ...] = (256, 256, 256)
    history: int = 0
    frame: str = "body"
    seed: int = 0
    init: str | None = None
    prior: str = PRIOR
    vehicle: str = "kinematic"
    grip: float = 30.0

    def __post_init__(self) -> None:
        if self.policy not in ("prior", "scripted"):
            raise ValueError(f"policy must be 'prior' or 'scripted', got {self.policy!r}")
        if self.vehicle not in ("kinematic", "grip"):
            raise ValueError(
                f"vehicle must be 'kinematic' or 'grip' (the dynamical car is the held-out shift), got {self.vehicle!r}"
            )
        if not isinstance(self.training, DynamicsTrainingConfig):
            raise TypeError(f"SplitBuildConfig.training must be a DynamicsTrainingConfig, got {type(self.training).__name__}")
        if self.episode_steps < self.training.horizon + self.history + max(REPORT_STEPS):
            raise ValueError(f"episode_steps must leave room for {max(REPORT_STEPS)}-step windows, got {self.episode_steps}")

    def data_plan(self) -> dict[str, Any]:
        """What the datasets depend on (a rerun must agree to reuse them)."""
        keys = ("policy", "steps", "heldout_steps", "episode_steps", "noise_std", "collect_seed")
        plan = {k: getattr(self, k) for k in keys} | {"env_id": ENV_ID, "start": "random", "runoff": 3.0}
        if self.vehicle != "kinematic":  # (the kinematic car's plans predate the field: they stay as they were)
            plan |= {"vehicle": self.vehicle, "grip": self.grip}
        return plan

    def car_kwargs(self, vehicle: str | None = None) -> dict[str, Any]:
        """``gym.make`` keywords of a car: ``vehicle`` (default: the training car) and, for the grip car, its grip."""
        vehicle = vehicle or self.vehicle
        return {"vehicle": vehicle, **({"grip": self.grip} if vehicle == "grip" else {})}


def centreline_driver(rng: np.random.Generator) -> Callable[[np.ndarray], np.ndarray]:
    """A scripted driver reading the observation: a target speed and a wandering offset, new each lap-quarter.

    The kinematic bicycle's velocity points ``β`` off its heading; ``β`` is chosen so the
    velocity follows the offset line, corrected by ``−atan(2.5·lateral error / v)``.
    """
    plan = {"speed": 25.0, "offset": 0.0, "left": 0}

    def act(obs: np.ndarray) -> np.ndarray:
        if plan["left"] <= 0:
            plan.update(speed=rng.uniform(8.0, 40.0), offset=rng.uniform(-7.0, 7.0), left=int(rng.integers(5, 25)))
        plan["left"] -= 1
        d, offset = float(obs[layout.D_CENTER]), plan["offset"]
        err = math.atan2(obs[_SIN_ERR], obs[_COS_ERR])
        v = max(float(obs[layout.SPEED]), 1.0)
        kappa = float(obs[_CURVATURE]) / max(1.0 - float(obs[_CURVATURE]) * offset, 0.2)
        beta = (-err + 0.1 * kappa * v - math.atan(2.5 * (d - offset) / v)) / (1.0 + 0.04 * v)
        steering = math.atan(2.0 * math.tan(float(np.clip(beta, -0.6, 0.6)))) / (math.pi / 4)
        throttle = (plan["speed"] - float(obs[layout.SPEED])) / 5.0
        return np.clip(np.array([throttle, steering]), -1.0, 1.0).astype(np.float32)

    return act


def make_env(vehicle: str, episode_steps: int, **car: Any) -> gym.Env:
    """The collection env: random starts over the loop, start speeds 5–38 m/s, 3 m run-off (``car``: e.g. ``grip``)."""
    return gym.make(
        ENV_ID, vehicle=vehicle, start="random", start_speed=(5.0, 38.0), laps=3, max_episode_steps=episode_steps, **car
    )


def collect_racing(config: SplitBuildConfig, path: Path, steps: int, seed: int, vehicle: str) -> TransitionDataset:
    """``steps`` noisy transitions of the configured policy, saved to (and reused from) ``path``.

    :func:`~residual_mppi_gym.pipelines.collection.collect_transitions` with Gaussian noise
    ``config.noise_std`` around the policy's action (the prior's mode or the scripted driver's).
    """
    from residual_mppi_gym.pipelines.collection import collect_transitions

    env = make_env(**config.car_kwargs(vehicle), episode_steps=config.episode_steps)
    try:
        if path.exists():
            data = TransitionDataset.load(path, env.observation_space, env.action_space)
            if len(data) == steps:
                return data
        if config.policy == "prior":
            from residual_mppi_gym.assets import load_prior

            policy = load_prior(config.prior)
        else:
            policy = centreline_driver(np.random.default_rng(seed))
        data = collect_transitions(env, policy, steps, noise=config.noise_std, seed=seed)
        data.save(path)  # a file of another length is collected again, not continued
        return data
    finally:
        env.close()


@torch.no_grad()
def state_errors(model: Any, dataset: TransitionDataset, horizon: int) -> dict[str, list[float]]:
    """Open-loop errors of the dynamic state at each of ``horizon`` steps, on all windows of ``dataset``.

    ``model`` is a :class:`SplitStateDynamics` or a stepper ``(states (N, 9), actions) -> (N, 9)``.

    Returns:
        ``position_m`` (mean and ``position_median_m`` median Euclidean error), ``heading_rad``,
        ``speed_mps``, ``lateral_speed_mps``, ``yaw_rate_radps`` (mean absolute errors), each ``(H,)``.
    """
    if isinstance(model, SplitStateDynamics):
        split = model
    else:
        split = SplitStateDynamics(dataset.observation_space, dataset.action_space)
    context = split.context
    batch = dataset.windows(dataset.window_starts(context + horizon), context + horizon)
    if isinstance(model, SplitStateDynamics):
        raw = model.rollout_errors(batch) * model.error_std
    else:
        current, _, actions, targets = split._split_window(batch)
        rows = []
        for t in range(horizon):
            current = model(current.double(), actions[:, t].double()).float()
            rows.append(split.state_error(current, targets[:, t]))
        raw = torch.stack(rows, dim=1)
    position = raw[..., :2].norm(dim=-1)
    out = {"position_m": position.mean(0), "position_median_m": position.median(0).values}
    for k, name in ((2, "heading_rad"), (3, "speed_mps"), (4, "lateral_speed_mps"), (5, "yaw_rate_radps")):
        out[name] = raw[..., k].abs().mean(0)
    return {k: [round(float(x), 4) for x in v] for k, v in out.items()}


def kinematic_stepper(env: gym.Env) -> Callable[[torch.Tensor, torch.Tensor], torch.Tensor]:
    """The exact kinematic car (:class:`KinematicCarModel`) as ``(N, 9), (N, 2) -> (N, 9)``."""
    from residual_mppi_gym.racing.model import KinematicCarModel

    car = KinematicCarModel.from_env(env)

    def step(current: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        state = torch.cat([current, torch.zeros(len(current), 1, dtype=current.dtype)], dim=1)
        return car.step(state, action)[:, : layout.STATE_DIM]

    return step


def _at(errors: dict[str, list[float]]) -> dict[str, dict[str, float]]:
    return {f"{t}_step": {k: v[t - 1] for k, v in errors.items()} for t in REPORT_STEPS}


def prior_fingerprint(name: str = PRIOR) -> dict[str, Any]:
    """The shipped prior's manifest and the sha256 of its files (the data depend on which prior it was)."""
    import hashlib

    from residual_mppi_gym.assets import prior_files, prior_manifest

    digest = hashlib.sha256(b"".join(path.read_bytes() for path in prior_files(name))).hexdigest()
    return {"name": name, "sha256": digest[:16], "manifest": prior_manifest(name)}


def build(
    config: SplitBuildConfig, out_dir: str, data_dir: str, command: str = "", eval_data: Sequence[str] = ()
) -> dict[str, Any]:
    """Collect (or reuse) the data, train, measure; write ``model.pt`` and ``manifest.json`` to ``out_dir``.

    Args:
        config: What to build.
        out_dir: Folder of ``model.pt`` and ``manifest.json``.
        data_dir: Folder of the datasets (``train.npz``, ``heldout.npz``, ``heldout_dynamical.npz``, ``data.json``).
        command: The command line recorded in the manifest.
        eval_data: Further held-out ``.npz`` datasets (e.g. another policy's) whose errors are recorded too.

    Returns:
        The manifest written to ``out_dir / "manifest.json"`` (its ``"files"`` records ``model.pt``'s SHA-256).

    Raises:
        ValueError: ``data_dir`` holds datasets collected another way.
        CorruptFileError: ``data_dir``'s ``data.json`` (or a dataset) does not match its checksum.
    """
    torch.set_num_threads(1)
    out, data = Path(out_dir), Path(data_dir)
    out.mkdir(parents=True, exist_ok=True)
    data.mkdir(parents=True, exist_ok=True)
    plan, plan_path = config.data_plan(), data / "data.json"
    if config.policy == "prior":
        plan["prior"] = prior_fingerprint(config.prior)
    if plan_path.exists() and (found := read_data_plan(plan_path)) != plan:
        raise ValueError(f"{data} holds datasets collected with {found}; this run asks for {plan}")
    atomic_write_json(plan_path, plan, sealed=True)
    started = time.time()
    seed = config.collect_seed
    train = collect_racing(config, data / "train.npz", config.steps, seed, config.vehicle)
    heldout = collect_racing(config, data / "heldout.npz", config.heldout_steps, seed + 1, config.vehicle)
    dynamical = collect_racing(config, data / "heldout_dynamical.npz", config.heldout_steps, seed + 2, "dynamical")
    collect_seconds = time.time() - started

    env = make_env(**config.car_kwargs(), episode_steps=config.episode_steps)
    torch.manual_seed(config.seed)
    if config.init is None:
        model = SplitStateDynamics.for_env(env, hidden=config.hidden, history=config.history, frame=config.frame)
        earlier: dict[str, Any] | None = None  # the model trained on from config.init: its stages and manifest
    else:
        model = SplitStateDynamics.load(config.init, env=env)
        earlier = {"init": config.init, **{k: model.extra.get(k) for k in ("train_steps", "best_step")}}
        init_manifest = Path(config.init).with_name("manifest.json")
        made = read_manifest(init_manifest) if init_manifest.exists() else {}
        lr, earlier["reproduce"] = made.get("config", {}).get("learning_rate"), made.get("reproduce")
        earlier["stages"] = model.extra.get("stages") or [{"lr": lr, "steps": model.extra.get("train_steps")}]
    training = dataclasses.replace(config.training, seed=config.seed, progress=False, fit_normalization=config.init is None)
    started = time.time()
    history = train_dynamics(model, train, training)
    train_seconds = time.time() - started
    horizon = max(REPORT_STEPS)
    errors = {"kinematic": state_errors(model, heldout, horizon), "dynamical": state_errors(model, dynamical, horizon)}
    reference = state_errors(kinematic_stepper(env), dynamical, horizon)
    others = {}
    for path in eval_data:
        other = TransitionDataset.load(path, env.observation_space, env.action_space)
        others[str(path)] = {"transitions": len(other), **_at(state_errors(model, other, horizon))}
    stages = [*(earlier["stages"] if earlier else []), {"lr": training.learning_rate, "steps": history.steps}]
    model.save(out / "model.pt", env_id=ENV_ID, track=model.track_name, train_steps=history.steps,
               best_step=history.best_step, stages=stages, heldout_errors=_at(errors["kinematic"]))  # fmt: skip
    source = f"the shipped {config.prior} prior's mode" if config.policy == "prior" else "a scripted centre-line follower"
    car = "kinematic" if config.vehicle == "kinematic" else f"grip (friction circle {config.grip:g} m/s²)"
    manifest = {
        "model": f"SplitStateDynamics: MLP {'x'.join(map(str, config.hidden))} {model.activation}, frame={config.frame}, "
        f"history={config.history}; predicts the change of (x, y, heading, speed, lateral speed, yaw rate), displacement in "
        "the car's body frame; previous-action columns copied from the action; map features from the known track",
        "env_id": ENV_ID,
        "track": model.track_name,
        "data": f"{len(train):,} transitions ({len(train.episode_ids())} episodes) of {source} plus Gaussian noise "
        f"std {config.noise_std} on both actions, {'' if config.vehicle == 'kinematic' else f'vehicle={car}, '}"
        f"start='random', start_speed 5-38 m/s, 3 m run-off, episodes of at most "
        f"{config.episode_steps} steps, seed {seed}",
        "heldout": f"{len(heldout):,} {car} transitions (seed {seed + 1}) and {len(dynamical):,} on vehicle='dynamical' "
        f"(seed {seed + 2}), same policy and noise; errors are means over every window",
        "heldout_errors": _at(errors["kinematic"]),
        "heldout_errors_dynamical": _at(errors["dynamical"]),
        "kinematic_reference_on_dynamical": _at(reference),
        "heldout_errors_other_data": others,
        "prior": plan.get("prior"),
        "heldout_errors_per_step": errors,
        "training": {
            "loss": f"multi-step, H={training.horizon}, gamma={training.discount}, errors scaled by the one-step change's std",
            "gradient_steps": history.steps,
            "best_step": history.best_step,
            "stopped_early": history.stopped_early,
            "batch_size": training.batch_size,
            "stages": stages,
            "continued_from": earlier,
            "learning_rate": training.learning_rate,
            "val_loss": history.val,
        },
        "machine": f"{machine_description()}; {train_seconds:.0f} s of training, {collect_seconds:.0f} s of collection",
        "train_seconds": round(train_seconds, 1),
        "collect_seconds": round(collect_seconds, 1),
        "config": config_record(config),
    }
    return write_manifest(out, manifest, files=["model.pt"], command=command)


def main(argv: Sequence[str] | None = None) -> None:
    """Command-line entry point."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--out", required=True, help="folder of model.pt and manifest.json")
    parser.add_argument("--data", required=True, help="folder of the datasets")
    add_config_arguments(parser, SplitBuildConfig, choices={"policy": ("prior", "scripted"), "frame": ("body", "world")},
                         help={"init": "a saved model.pt to continue training (keeps its normalisation)"})  # fmt: skip
    parser.add_argument("--eval-data", nargs="*", default=[], help="further held-out .npz datasets to measure on")
    args = parser.parse_args(argv)
    out, data, eval_data = args.out, args.data, args.eval_data
    config = config_from_args(SplitBuildConfig, args)
    command = reproduce_command("python -m residual_mppi_gym.pipelines.build_split", argv)
    manifest = build(config, out, data, command, eval_data)
    print(json.dumps({k: manifest[k] for k in ("heldout_errors", "heldout_errors_dynamical", "train_seconds")}, indent=1))


if __name__ == "__main__":
    from residual_mppi_gym.utils.cli_args import run_module

    run_module(main, "python -m residual_mppi_gym.pipelines.build_split")
