"""What a Table 1 run is: everything an episode's numbers depend on besides its method and seed.

:func:`run_identity` is what ``run.json`` records (:mod:`residual_mppi_gym.eval.rundir` writes and
compares it): the task and its env, ``K``, ``T``, the planner's settings, the prior's and the learned
model's hashes, the few-shot settings, the package versions.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from typing import TYPE_CHECKING, Any

import torch

from residual_mppi_gym._version import __version__
from residual_mppi_gym.eval.methods import METHODS, planner_config
from residual_mppi_gym.nn.scope import resolve_precision
from residual_mppi_gym.tasks import Task
from residual_mppi_gym.utils.pipeline import package_versions

if TYPE_CHECKING:
    from residual_mppi_gym.eval.harness import EvalConfig

#: Distribution -> key of the packages a run directory's ``versions`` records.
RUN_PACKAGES = {"torch": "torch", "gymnasium": "gymnasium", "stable-baselines3": "stable-baselines3", "mujoco": "mujoco"}


def model_fingerprint(model: Any) -> dict[str, Any]:
    """A model's class and, for a torch module, the SHA-256 of its weights (in key order)."""
    fingerprint: dict[str, Any] = {"class": type(model).__name__}
    if isinstance(model, torch.nn.Module):
        digest = hashlib.sha256()
        for key, value in sorted(model.state_dict().items()):
            digest.update(key.encode())
            digest.update(value.detach().cpu().contiguous().numpy().tobytes())
        fingerprint["sha256"] = digest.hexdigest()
    return fingerprint


def versions() -> dict[str, str]:
    """Versions of the packages an episode's numbers depend on."""
    return {"residual-mppi-gym": __version__, **package_versions(RUN_PACKAGES)}


def _jsonable(obj: Any) -> Any:
    return json.loads(json.dumps(obj, default=str))


def prior_identity(name: str) -> dict[str, Any]:
    """The prior's name and the SHA-256 of the files it loads from.

    ``sha256`` is its ``model.zip``'s; ``vec_normalize_sha256`` (only for a prior trained on
    normalized observations) its statistics file's, ``vecnormalize.npz`` since the shipped
    statistics are pickle-free (the hash changed with the file, not the numbers: the ``.npz``
    normalizes exactly as the ``.pkl`` did). :func:`~residual_mppi_gym.assets.load_prior` checks
    the same files against the hashes their manifest records.
    """
    from residual_mppi_gym.assets import prior_files
    from residual_mppi_gym.utils.integrity import sha256_file

    model, *stats = prior_files(name)
    identity = {"name": name, "sha256": sha256_file(model)}
    if stats:
        identity["vec_normalize_sha256"] = sha256_file(stats[0])
    return identity


def _rl_baselines_identity(config: EvalConfig, task: Task) -> dict[str, Any] | None:
    """Each trained baseline's run folder, checkpoint and model hash, ``None`` when the run evaluates none."""
    from residual_mppi_gym.eval.rl_baselines import reference_identity

    trained = [m for m in config.method_objects if m.trained is not None]
    if not trained:
        return None
    # (a missing folder was refused before: check_components loads each one, jobs.load_trained)
    return {m.name: reference_identity(config.spec.rl_baselines[m.name], m.name, str(m.trained), task.name) for m in trained}


def run_identity(config: EvalConfig, task: Task, learned_model: Any | None) -> dict[str, Any]:
    """Everything an episode's numbers depend on besides its method and seed.

    Entries a run does not use are ``None`` (the learned model's hash when no method needs it,
    the few-shot settings without ``residual-fewshot``); a later run may fill them in.
    """
    spec, methods = config.spec, config.method_objects
    resolved = planner_config(task, METHODS["residual"], **spec.planner_overrides)
    planner = dataclasses.asdict(resolved)
    for key in ("objective", "samples", "horizon"):  # samples and horizon sit at the top
        planner.pop(key)
    planner["dtype"] = str(planner["dtype"]).removeprefix("torch.")
    # "auto" is recorded as what it resolved to here (bf16 or fp32), so runs on machines that resolve it apart never mix.
    planner["precision"] = resolve_precision(str(planner["precision"]), torch.device(str(planner["device"])))
    needs_prior = any(m.needs_prior for m in methods)
    identity = {
        "task": task.name,
        "env_id": task.env_id,
        "env_kwargs": spec.env_make_kwargs(task),
        "max_steps": spec.max_steps,
        "samples": resolved.samples,
        "horizon": resolved.horizon,
        "dynamics": spec.dynamics,
        "planner": planner,
        "basic_weight": task.basic_weight,
        "prior": prior_identity(task.prior) if needs_prior else None,
        "learned_model": model_fingerprint(learned_model) if learned_model is not None else None,
        "fewshot": dataclasses.asdict(spec.fewshot) if "residual-fewshot" in config.methods else None,
        "rl_baselines": _rl_baselines_identity(config, task),
        "versions": versions(),
    }
    return _jsonable(identity)
