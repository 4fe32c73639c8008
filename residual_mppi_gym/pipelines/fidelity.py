"""Planning fidelity: does a learned model rank the planner's samples as the true simulator does?

    python -m residual_mppi_gym.pipelines.fidelity --task ant --models residual_mppi_gym/assets/dynamics/ant_mlp/model.pt

A model's open-loop error says how far its predictions are from the truth; MPPI only needs the
model to *order* its samples right, since a bias shared by all samples cancels in the softmax
weights. This check measures that order on the states a planner meets:

1. The prior acts deterministically for ``episodes`` episodes; every ``every`` steps its state
   is kept with the prior's next ``T`` actions (the nominal sequence).
2. At each kept state, ``K`` sequences ``clip(nominal + σ·ε)`` (the task's ``T``, ``K`` and
   ``σ`` unless overridden) are rolled ``T`` steps through the true simulator
   (:class:`~residual_mppi_gym.dynamics.simulator.MuJoCoSimulatorDynamics`, from the env's own
   physics state) and through each model, and scored with the task's add-on,
   ``R = Σ_t γ^t r_R(x_t, u_t, x_{t+1})``.
3. Per model: the Pearson correlation of the model's and the simulator's ``R`` over the ``K``
   samples, and the *top-k gain share*: the simulator's ``R`` of the model's ``k`` best
   samples above the mean, as a share of the simulator's own ``k`` best (1: the model picks
   what the simulator would; 0: no better than chance). Both averaged over the kept states.

The add-on alone is scored (``log π`` and the basic reward are left out): it is the part of the
objective that the model must get right for the customization to move.
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from residual_mppi_gym.dynamics.ranking import simulator_ranking, top_k_gain_share  # noqa: F401 - re-exported here
from residual_mppi_gym.tasks import Task, get_task
from residual_mppi_gym.utils.pipeline import add_config_arguments, config_from_args


@dataclass(frozen=True)
class FidelityConfig:
    """What to measure the models on.

    Attributes:
        episodes: Prior episodes (reset seeds ``seed .. seed + episodes − 1``).
        seed: First reset seed.
        every: Steps between kept states (the first at ``every // 2``).
        samples: ``K`` (``None``: the task's).
        horizon: ``T`` (``None``: the task's).
        noise_std: ``σ`` (``None``: the task's first action dimension's).
        top_k: ``k`` of the top-k gain share.
        max_steps: Steps per episode at most (``None``: the env's limit).
        sample_seed: Seed of the action noise.
        prior_weight: ``ω′`` of the prior-term spread (``None``: the task's).
    """

    episodes: int = 3
    seed: int = 0
    every: int = 50
    samples: int | None = None
    horizon: int | None = None
    noise_std: float | None = None
    top_k: int = 10
    max_steps: int | None = None
    sample_seed: int = 0
    prior_weight: float | None = None

    def __post_init__(self) -> None:
        for name in ("episodes", "every", "top_k"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"FidelityConfig.{name} must be an integer >= 1, got {value!r}")


def measure_fidelity(
    task: Task, models: dict[str, Any], config: FidelityConfig | None = None, progress: bool = True
) -> dict[str, Any]:
    """Correlation and top-k gain share of each model against the true simulator (module docstring).

    The task's prior, add-on, env and planning row, measured by
    :func:`residual_mppi_gym.dynamics.ranking.simulator_ranking`.

    Args:
        task: A MuJoCo task preset (its prior, add-on, env and planning row).
        models: Name to Box dynamics model ``(obs (N, n), action (N, m)) -> next_obs (N, n)``.
        config: Where and how to sample.
        progress: Show a tqdm bar over the kept states.

    Returns:
        ``{"states", "addon_spread", "prior_term_spread", "models": {name: {"correlation",
        "top_k_gain_share", "abs_bias"}}}``: means over the kept states (``abs_bias``:
        ``|mean R_model − mean R_true|``; the spreads: std over the samples, see step 4).
    """
    config = config or FidelityConfig()
    return simulator_ranking(
        task.make_env,
        task.load_prior(),
        task.addon_reward,
        models,
        horizon=config.horizon or task.config.horizon,
        samples=config.samples or task.config.samples,
        noise_std=config.noise_std if config.noise_std is not None else float(np.ravel(task.config.noise_std)[0]),
        discount=task.config.discount,
        prior_weight=config.prior_weight if config.prior_weight is not None else task.config.prior_weight,
        episodes=config.episodes,
        seed=config.seed,
        every=config.every,
        max_steps=config.max_steps,
        top_k=config.top_k,
        sample_seed=config.sample_seed,
        progress=progress,
    )


def main(argv: Sequence[str] | None = None) -> None:
    """Command-line entry point: prints one JSON line per model."""
    from residual_mppi_gym.trust import load_model_file

    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--task", required=True, help="a MuJoCo task preset (halfcheetah, hopper, swimmer, ant)")
    parser.add_argument("--models", nargs="+", required=True, help="model files (MLPDynamics or EnsembleDynamics .pt)")
    add_config_arguments(parser, FidelityConfig, skip=("sample_seed",))
    parser.add_argument("--no-progress", action="store_true")
    args = parser.parse_args(argv)
    config = config_from_args(FidelityConfig, args)
    task = get_task(args.task)
    models = {path: load_model_file(path) for path in args.models}
    result = measure_fidelity(task, models, config, progress=not args.no_progress)
    print(json.dumps({k: round(v, 4) if isinstance(v, float) else v for k, v in result.items() if k != "models"}))
    for name, row in result["models"].items():
        print(json.dumps({"model": name, **{k: round(v, 4) for k, v in row.items()}}))


if __name__ == "__main__":
    from residual_mppi_gym.utils.cli_args import run_module

    run_module(main, "python -m residual_mppi_gym.pipelines.fidelity")
