"""Behaviour cloning: an imitation-learned, max-entropy-style prior from an expert SB3 SAC policy.

Residual-MPPI needs a *stochastic* prior with a log-likelihood (Appendix "Residual-MPPI with IL
prior": the paper's IL priors were made with GAIL from its RL experts). This module makes one
by maximum likelihood instead:

1. **Demonstrations** (:mod:`~residual_mppi_gym.pipelines.demonstrations`). The expert acts with
   actions *sampled* from its own distribution (``predict(deterministic=False)``), so the clone sees
   the spread of the expert's actions, not only its mode. Observations, actions and episode ids go
   into a ``TransitionDataset``.
2. **Cloning** (:mod:`~residual_mppi_gym.pipelines.cloning`). A fresh SB3 ``SAC`` with the expert's
   ``policy_kwargs`` (same squashed Gaussian actor) maximises ``(1/N) Σ log π_θ(a_i|x_i)`` over the
   demonstrations, with SB3's own ``SquashedDiagGaussianDistribution`` on
   ``actor.get_action_dist_params`` (targets clamped to ``±(1 − boundary_eps)``, as
   :class:`~residual_mppi_gym.priors.SB3Prior` scores them). Whole episodes are held out for
   validation; the best validation weights are kept and training stops early when they stop
   improving (:data:`~residual_mppi_gym.pipelines.cloning.CLONING_TRAINING`).
3. **Files.** The clone is saved as an ordinary SAC ``model.zip`` (load it with
   ``residual_mppi_gym.assets.load_prior(path=..., trusted=True)`` or
   ``SB3Prior.from_file(..., trusted=True)``); the manifest carries the plain data that loads it
   with nothing unpickled once shipped (``"sb3"``) and the files' SHA-256s (``"files"``). Only the
   actor is trained: **the critic is untrained**, so the ``"valued"`` objective (which reads
   the prior's critic) must not be used with a clone. The manifest says so.

**Observation statistics.** An expert trained under SB3's ``VecNormalize`` (a shipped prior whose manifest names
them, or a folder holding SB3's or RL Zoo's ``vecnormalize.pkl``, :func:`load_expert`) keeps them throughout: it
acts on normalized observations while the demonstrations keep the raw ones, the clone is fitted on them
normalized by the same statistics (:func:`~residual_mppi_gym.pipelines.cloning.make_clone`), and ``--out``
receives them beside the clone as ``vecnormalize.npz`` (arrays, no pickle), named by the manifest's
``"vec_normalize"`` and hashed in its ``"files"``, so ``load_prior(path=OUT, trusted=True)`` reads the clone's
observations through them, as the shipped PPO priors with statistics do.

**Trust.** An expert given as a path (a SAC ``model.zip`` or a prior folder) is loaded with
SB3's own loader, which unpickles the zip's serialized entries and can execute code: it needs
``trusted=True`` (``--trusted``), only for files you made or trust. A shipped expert (by name)
loads pickle-free and hash-checked.

Run as a module::

    python -m residual_mppi_gym.pipelines.imitation --expert halfcheetah_sac --episodes 50 --out runs/halfcheetah_bc
    python -m residual_mppi_gym.pipelines.imitation --expert runs/my_sac/model.zip --trusted --env-id HalfCheetah-v5 --out runs/bc

``--out`` receives ``model.zip`` and ``manifest.json``; the demonstrations go to
``--demonstrations`` (default ``OUT/demonstrations.npz``, with a ``.json`` of how they were
made), which a rerun with the same expert, episodes and seed reuses instead of collecting
them again.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import gymnasium as gym
import torch

from residual_mppi_gym.errors import UntrustedFileError
from residual_mppi_gym.pipelines.cloning import (
    CLONING_TRAINING,
    BehaviourCloningConfig,
    behaviour_cloning,
    check_sac,
    clone_pairs,
    make_clone,
    mean_log_prob,
)
from residual_mppi_gym.pipelines.demonstrations import collect_demonstrations, episode_returns
from residual_mppi_gym.utils.integrity import read_sealed_json
from residual_mppi_gym.utils.io import atomic_path, atomic_write_json
from residual_mppi_gym.utils.pipeline import add_config_arguments, config_from_args, reproduce_command, write_manifest
from residual_mppi_gym.utils.provenance import machine_description

if TYPE_CHECKING:  # the dynamics package imports priors.base: import it lazily, not at module load
    from residual_mppi_gym.dynamics.dataset import TransitionDataset


#: The clone's observation statistics beside its ``model.zip`` (an expert trained under ``VecNormalize``).
STATISTICS = "vecnormalize.npz"


@dataclass(frozen=True)
class ImitationConfig:
    """One behaviour-cloned prior: the expert, its demonstrations and the fit.

    Attributes:
        expert: Name of a shipped prior (``residual_mppi_gym.assets``), or a path to a SAC ``model.zip``
            or a prior folder (loading a path needs ``trusted=True``, see the module docstring).
        env_id: Gymnasium id; read from the shipped prior's manifest when ``None``.
        env_kwargs: Keyword arguments of ``gym.make`` (a shipped prior's are used when empty).
        episodes: Demonstration episodes.
        episode_steps: Time limit of the demonstration episodes (``None``: the env's own).
        eval_episodes: Episodes of the deterministic clone for the manifest's return.
        seed: Seed of the demonstrations (resets ``seed + i``), the clone's initial weights and
            the cloning; the evaluation resets with ``seed + 10000 + i``, like ``pipelines.train_prior``.
        torch_threads: ``torch.set_num_threads`` for the run.
        training: How the actor is fitted (:data:`~residual_mppi_gym.pipelines.cloning.CLONING_TRAINING` by default).
    """

    expert: str
    env_id: str | None = None
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    episodes: int = 50
    episode_steps: int | None = None
    eval_episodes: int = 10
    seed: int = 0
    torch_threads: int = 1
    training: BehaviourCloningConfig = CLONING_TRAINING

    def __post_init__(self) -> None:
        if isinstance(self.episodes, bool) or not isinstance(self.episodes, int) or self.episodes < 2:
            raise ValueError(f"ImitationConfig.episodes must be an integer >= 2 (one is held out), got {self.episodes!r}")
        if self.episode_steps is not None and self.episode_steps < 1:
            raise ValueError(f"ImitationConfig.episode_steps must be >= 1 or None, got {self.episode_steps}")
        if self.eval_episodes < 0:
            raise ValueError(f"ImitationConfig.eval_episodes must be >= 0, got {self.eval_episodes}")


def load_expert(
    config: ImitationConfig, *, trusted: bool = False
) -> tuple[Any, str, dict[str, Any], dict[str, Any] | None, Any | None]:
    """The expert model, its env id and env kwargs, its manifest (``None`` for a bare zip) and its statistics.

    Args:
        config: Names the expert: a shipped prior, or a path (zip or prior folder).
        trusted: Allow loading an expert path with SB3's loader (it unpickles: can execute code).

    Returns:
        ``(model, env_id, env_kwargs, manifest, vec_normalize)``: the SB3 SAC model itself, and the frozen
        ``VecNormalize`` it was trained under (a shipped prior's manifest's ``"vec_normalize"``; a folder's
        manifest's, or SB3's and RL Zoo's ``vecnormalize.pkl`` beside the zip), or ``None``.

    Raises:
        UntrustedFileError: an expert path without ``trusted=True``.
        FileNotFoundError: no such path, or no shipped prior of that name.
    """
    from residual_mppi_gym import assets
    from residual_mppi_gym.priors.loading import load_user_files

    path = Path(config.expert)
    name = config.expert
    if path.suffix == ".zip" or path.is_dir() or any(sep in config.expert for sep in ("/", "\\", os.sep)):
        shipped = assets.shipped_prior_name(path)
        if shipped is None:
            if not path.exists():
                raise FileNotFoundError(f"expert model {path} does not exist")
            model, statistics, manifest = load_user_files(path, "SAC", trusted=trusted)
            env_id = config.env_id or (manifest or {}).get("env_id")
            if env_id is None:
                raise ValueError("an expert given as a path needs env_id (--env-id): the model file does not name its env")
            stored = dict((manifest or {}).get("config", {}).get("env_kwargs", {}))
            return model, env_id, dict(config.env_kwargs) or stored, manifest, statistics
        name = shipped
    manifest = assets.prior_manifest(name)  # raises with the list of shipped priors
    if manifest.get("algo") != "SAC":
        raise TypeError(f"the expert must be a SAC prior; shipped prior {name!r} is {manifest.get('algo')}")
    env_id = config.env_id or manifest["env_id"]
    env_kwargs = dict(config.env_kwargs) or dict(manifest.get("config", {}).get("env_kwargs", {}))
    prior = assets.load_prior(name)
    if isinstance(prior, assets.NormalizedSB3Model):  # trained under VecNormalize: the model and its statistics
        return prior.model, env_id, env_kwargs, manifest, prior.vec_normalize
    return prior, env_id, env_kwargs, manifest, None


def _demonstrations(
    config: ImitationConfig, expert: Any, env: gym.Env, data_path: Path, env_id: str, statistics: Any | None = None
) -> tuple[TransitionDataset, float | None]:
    """Reuse ``data_path`` if it was made the same way (its ``.json`` says how), else collect and save it.

    Args:
        config: The run.
        expert: The SB3 expert.
        env: Its env.
        data_path: The demonstrations' ``.npz``.
        env_id: The env's id, for the record.
        statistics: The ``VecNormalize`` the expert acts through, or ``None``.

    Returns:
        The demonstrations and the seconds their collection took (``None`` if not recorded).
    """
    from residual_mppi_gym.dynamics.dataset import TransitionDataset

    meta = {"expert": config.expert, "env_id": env_id, "episodes": config.episodes, "episode_steps": config.episode_steps,
            "seed": config.seed, "actions": "sampled from the expert's distribution"}  # fmt: skip
    if statistics is not None:  # only then: the records of experts without statistics stay as they were
        meta["observations"] = "raw; the expert acted on them normalized by its VecNormalize statistics"
    meta_path = data_path.with_suffix(".json")
    if data_path.exists() and meta_path.exists():
        found = read_sealed_json(meta_path, "demonstrations record", "delete it and the demonstrations to collect again")
        seconds = found.pop("collect_seconds", None)
        if found != meta:
            raise ValueError(
                f"{data_path} was made with {found}, this run asks for {meta}; use another --out or delete the demonstrations"
            )
        print(f"reusing {data_path}", flush=True)
        return TransitionDataset.load(data_path, env.observation_space, env.action_space), seconds
    started = time.time()
    data = collect_demonstrations(expert, env, config.episodes, seed=config.seed, progress=config.training.progress,
                                  vec_normalize=statistics)  # fmt: skip
    seconds = round(time.time() - started, 1)
    data.save(data_path)
    atomic_write_json(meta_path, {**meta, "collect_seconds": seconds}, sealed=True)
    return data, seconds


def clone_expert(
    config: ImitationConfig,
    out_dir: str | os.PathLike,
    *,
    demonstrations: str | os.PathLike | None = None,
    command: str | None = None,
    trusted: bool = False,
) -> dict[str, Any]:
    """Collect demonstrations, clone the expert, evaluate it, write ``model.zip`` and ``manifest.json``.

    Args:
        config: What to clone and how.
        out_dir: Output folder.
        demonstrations: Where the demonstrations are cached (``.npz``; default
            ``out_dir/demonstrations.npz``); reused when made the same way.
        command: The command line to record in the manifest.
        trusted: Allow an expert given as a path (:func:`load_expert`).

    Returns:
        The manifest written to ``out_dir / "manifest.json"`` (with the expert's statistics, ``"vec_normalize"``
        names the ``vecnormalize.npz`` written beside the clone).
    """
    from residual_mppi_gym.dynamics.training import split_episodes
    from residual_mppi_gym.pipelines.prior_evaluation import evaluate_prior

    torch.set_num_threads(config.torch_threads)
    expert, env_id, env_kwargs, expert_manifest, statistics = load_expert(config, trusted=trusted)  # before any writing
    check_sac(expert, "expert")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    limit: dict[str, Any] = {} if config.episode_steps is None else {"max_episode_steps": config.episode_steps}
    env = gym.make(env_id, **env_kwargs, **limit)
    data_path = Path(demonstrations) if demonstrations is not None else out / "demonstrations.npz"
    data, collect_seconds = _demonstrations(config, expert, env, data_path, env_id, statistics)
    returns = episode_returns(data)
    started = time.time()
    clone = make_clone(expert, env, seed=config.seed, vec_normalize=statistics)  # the clone reads them too
    history = behaviour_cloning(clone, data, config.training)
    train_seconds = time.time() - started
    _, val_starts = split_episodes(data, 1, config.training.val_fraction, config.training.seed)  # the split cloning used
    expert_val = mean_log_prob(expert.policy.actor, *clone_pairs(clone, data, val_starts, config.training.boundary_eps))
    with atomic_path(out / "model.zip") as tmp:
        clone.save(tmp)
    files = ["model.zip"]
    if statistics is not None:
        from residual_mppi_gym.priors.statistics_files import save_vec_normalize_npz

        save_vec_normalize_npz(statistics, out / STATISTICS)  # arrays, no pickle; atomic
        files.append(STATISTICS)
    from residual_mppi_gym.priors import sb3_files

    plain = sb3_files.describe_model(clone, out / "model.zip")  # the clone has the expert's (plain) policy_kwargs
    mean, std = (evaluate_prior(clone, env_id, env_kwargs, config.eval_episodes, config.seed, vec_normalize=statistics)
                 if config.eval_episodes else (float("nan"), float("nan")))  # fmt: skip
    env.close()
    manifest = {
        "algo": "SAC",
        "env_id": env_id,
        "method": "behaviour cloning (maximum likelihood of the expert's sampled actions)",
        "expert": config.expert,
        "expert_eval_return_mean": expert_manifest.get("eval_return_mean") if expert_manifest else None,
        "critic_trained": False,
        "warning": "Only the actor was trained; the SAC critic is the untrained initialisation. Do not use the "
        "'valued' objective (or anything reading Q/V) with this prior.",
        "demonstrations": {
            "episodes": config.episodes,
            "transitions": len(data),
            "actions": "sampled from the expert's own distribution (predict(deterministic=False))",
            "reset_seeds": f"{config.seed}..{config.seed + config.episodes - 1}",
            "episode_steps": config.episode_steps or (env.spec.max_episode_steps if env.spec else None),
            "return_note": "return of the sampling (stochastic) expert on these episodes",
            "return_mean": float(returns.mean()),
            "return_std": float(returns.std()),
            "collect_seconds": collect_seconds,
        },
        "training": {
            **asdict(config.training),
            "objective": "maximise mean log π(a|x), SB3 SquashedDiagGaussianDistribution on actor.get_action_dist_params",
            "policy_kwargs": dict(expert.policy_kwargs),
            "train_pairs": history.train_size,
            "val_pairs": history.val_size,
            "steps": history.steps,
            "best_step": history.best_step,
            "stopped_early": history.stopped_early,
            "val_log_likelihood_initial": history.val[0][1],
            "val_log_likelihood_best": max(v for _, v in history.val),
            "val_log_likelihood_expert": expert_val,
            "val_log_likelihood": history.val,
            "train_seconds": round(train_seconds, 1),
        },
        "seed": config.seed,
        # Environment steps the prior was made from (the demonstrations), as an RL prior's manifest counts them.
        "total_steps": len(data),
        "config": {k: v for k, v in asdict(config).items() if k != "training"},
        "eval_return_mean": mean,
        "eval_return_std": std,
        "eval_episodes": config.eval_episodes,
        "eval_note": "deterministic clone, full episodes reset with seeds "
        f"{config.seed + 10_000}..{config.seed + 9_999 + config.eval_episodes}",
        "machine": machine_description(),
        "sb3": plain,
        **({"vec_normalize": STATISTICS} if statistics is not None else {}),
    }
    return write_manifest(out, manifest, files=files, command=command)


def main(argv: Sequence[str] | None = None) -> None:
    """Command-line entry point."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    expert_help = "shipped prior name (e.g. halfcheetah_sac), a SAC model.zip or prior folder"
    add_config_arguments(parser, ImitationConfig, skip=("training",), help={"expert": expert_help,
                         "env_id": "Gymnasium id; needed when --expert is a path"})  # fmt: skip
    parser.add_argument(
        "--trusted",
        action="store_true",
        help="allow an --expert path: SB3 model zips unpickle entries and can execute code (only for files you made or trust)",
    )
    parser.add_argument("--out", required=True)
    parser.add_argument("--demonstrations", default=None, help="demonstrations cache (.npz), default OUT/demonstrations.npz")
    # The clone's fit; its seed is --seed (the demonstrations' and the clone's).
    add_config_arguments(parser.add_argument_group("cloning"), BehaviourCloningConfig, defaults=CLONING_TRAINING,
                         flags={"learning_rate": "--lr"}, skip=("seed", "boundary_eps", "grad_clip"))  # fmt: skip
    args = parser.parse_args(argv)
    given = {f.name: getattr(args, f.name) for f in dataclasses.fields(BehaviourCloningConfig) if hasattr(args, f.name)}
    training = dataclasses.replace(CLONING_TRAINING, **given)  # its seed: --seed
    config = config_from_args(ImitationConfig, args, training=training)
    command = reproduce_command("python -m residual_mppi_gym.pipelines.imitation", argv)
    try:
        manifest = clone_expert(config, args.out, demonstrations=args.demonstrations, command=command, trusted=args.trusted)
    except UntrustedFileError as exc:
        parser.error(str(exc))
    keys = ("env_id", "expert", "eval_return_mean", "eval_return_std", "expert_eval_return_mean")
    print(json.dumps({k: manifest[k] for k in keys} | {"train_seconds": manifest["training"]["train_seconds"]}))


if __name__ == "__main__":
    from residual_mppi_gym.utils.cli_args import run_module

    run_module(main, "python -m residual_mppi_gym.pipelines.imitation")
