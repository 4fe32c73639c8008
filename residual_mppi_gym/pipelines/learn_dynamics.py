r"""``learn_dynamics``: from an env and its prior to a trained multi-step model, and what the model is worth.

One call::

    >>> import gymnasium as gym
    >>> from residual_mppi_gym.assets import load_prior
    >>> env = gym.make("Pendulum-v1")
    >>> from residual_mppi_gym.dynamics import DynamicsTrainingConfig
    >>> config = LearnConfig(DynamicsTrainingConfig(max_steps=20, eval_every=10, patience=8), hidden=(32, 32))
    >>> model, report = learn_dynamics(env, load_prior("pendulum_sac"), steps=500, held_out=0.4, config=config)
    >>> report.train_transitions, report.heldout_transitions, len(report.open_loop_error)
    (300, 200, 8)

or the command line (:mod:`residual_mppi_gym.cli.learn`), writing ``model.pt`` and ``manifest.json`` as the shipped
models have them::

    residual-mppi learn-dynamics --env-id Pendulum-v1 --prior pendulum_sac --steps 4000 --out runs/pendulum_mlp
    residual-mppi learn-dynamics --env-id HalfCheetah-v5 --prior runs/my_sac/model.zip --trusted --steps 20000 \
        --addon halfcheetah --simulator --out runs/cheetah_mlp
    residual-mppi learn-dynamics --env-id Pendulum-v1 --prior pendulum_sac --steps 4000 --addon pendulum \
        --plan-rounds 2 --plan-config 'samples=256,horizon=5' --out runs/pendulum_rounds   # plan=PlanRounds(...)

The paper's offline recipe (Appendix "Offline Dynamics Training"), which the task presets'
builder (:mod:`residual_mppi_gym.pipelines.build_dynamics`) runs through the same functions:

1. **Data** (:func:`collect_transitions`). ``steps`` transitions of the prior with exploration
   noise: by default the executed action is a *sample* of the prior's own distribution, as the
   paper does (``noise=σ`` instead adds ``N(0, σ²)`` to its deterministic action). The held-out
   part (``held_out``: a share of ``steps`` or a number of transitions) is collected as episodes of
   its own, with another seed (``seed + 1``), and never trained on.
2. **Model** (:func:`fit_dynamics`). :class:`~residual_mppi_gym.dynamics.MLPDynamics` (4×256 Mish
   by default, predicting ``Δobs``; for Dict observations the dynamic keys, the goal copied)
   trained by :func:`~residual_mppi_gym.dynamics.train_dynamics` with the multi-step loss
   (``H=8``, ``γ=0.9``); the best weights on validation episodes *of the training part* are kept.
3. **Evidence** (:class:`DynamicsReport`). On the held-out episodes: the open-loop error per step
   (mean and median of ``‖(s_t − ŝ_t)/σ_s‖²/n``) beside the zero-change model's (``ŝ_t = s_0``, a
   known answer any useful model must beat); with an add-on ``r_R``, how the model ranks held-out
   windows by their add-on return (:func:`~residual_mppi_gym.dynamics.ranking.window_ranking`, no
   simulator needed); with ``simulator=True`` on a MuJoCo env, the K-sample ranking against the
   true simulator (:func:`~residual_mppi_gym.dynamics.ranking.simulator_ranking`).

**Bad input** is refused before anything is collected, saying what to change: a ``Discrete``
(non-``Box``) action space, a prior made for other spaces than the env's, ``steps`` too small to
leave a window of ``H`` steps on both sides of the held-out split.
"""

from __future__ import annotations

import dataclasses
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

import gymnasium as gym
import torch

from residual_mppi_gym.dynamics.dataset import TransitionDataset
from residual_mppi_gym.dynamics.ensemble import EnsembleDynamics, train_ensemble
from residual_mppi_gym.dynamics.mlp import MLPDynamics
from residual_mppi_gym.dynamics.ranking import simulator_ranking, window_ranking
from residual_mppi_gym.dynamics.training import DynamicsTrainingConfig, open_loop_error, train_dynamics
from residual_mppi_gym.pipelines.collection import (
    _check_noise,
    _noise_std,
    _require_mujoco,
    collect_transitions,
    describe_data,
    describe_noise,
)
from residual_mppi_gym.pipelines.dynamics_report import DynamicsReport, median_open_loop_error, zero_model_error
from residual_mppi_gym.pipelines.learn_checks import check_learnable, split_sizes
from residual_mppi_gym.pipelines.plan_data import PlanRounds, collect_planned, plan_coverage, planner_policy, warn_outside
from residual_mppi_gym.utils.pipeline import write_manifest
from residual_mppi_gym.utils.provenance import machine_description

#: The training options of a dynamics builder's command line and manifest: the composed
#: :class:`~residual_mppi_gym.dynamics.training.DynamicsTrainingConfig`'s fields -> the option (and manifest key)
#: names they have always gone by (:func:`~residual_mppi_gym.utils.pipeline.add_config_arguments`).
TRAINING_OPTIONS = {
    "max_steps": "train_steps",
    "horizon": "horizon",
    "discount": "discount",
    "batch_size": "batch_size",
    "learning_rate": "learning_rate",
    "eval_every": "eval_every",
    "patience": "patience",
    "val_fraction": "val_fraction",
}

#: :func:`learn_dynamics`' training: :class:`~residual_mppi_gym.dynamics.training.DynamicsTrainingConfig`'s
#: defaults but 3,000 gradient steps at most and a patience of 8 evaluations (its defaults since it was written;
#: kept, so the runs made with them reproduce).
LEARN_TRAINING = DynamicsTrainingConfig(max_steps=3000, patience=8)


@dataclass(frozen=True)
class LearnConfig:
    """How :func:`learn_dynamics` trains the model and measures it.

    Attributes:
        training: How the model trains (:data:`LEARN_TRAINING` by default); its ``horizon`` is also the
            reported open-loop error's, its ``seed`` and ``progress`` are the run's (:meth:`training_config`).
        members: ``E``: 1 (default) trains one MLP; more train an
            :class:`~residual_mppi_gym.dynamics.EnsembleDynamics` of ``E`` MLPs, each on its own
            bootstrap resample of the training episodes (:func:`~residual_mppi_gym.dynamics.train_ensemble`;
            the report's training curve and steps are member 0's, its errors and rankings the ensemble's).
        hidden: Hidden widths of the MLP (paper: 4x256).
        activation: Activation of the MLP (paper: mish).
        ranking_horizon: T of the add-on returns the rankings compare (None: horizon).
        ranking_discount: γ of those returns.
        top_k: k of the top-k gain share.
        simulator_samples: K of the simulator ranking (simulator=True).
        simulator_noise_std: σ of its samples around the prior's actions, in action units.
        simulator_episodes: Prior episodes whose states it samples from (every 50 steps).
        progress: Show tqdm progress bars.
    """

    NESTED_OPTIONS: ClassVar[dict[str, dict[str, str]]] = {"training": TRAINING_OPTIONS}

    training: DynamicsTrainingConfig = LEARN_TRAINING
    members: int = 1
    hidden: tuple[int, ...] = (256, 256, 256, 256)
    activation: str = "mish"
    ranking_horizon: int | None = None
    ranking_discount: float = 0.9
    top_k: int = 10
    simulator_samples: int = 256
    simulator_noise_std: float = 0.3
    simulator_episodes: int = 2
    progress: bool = True

    def __post_init__(self) -> None:
        if not isinstance(self.training, DynamicsTrainingConfig):
            raise TypeError(f"LearnConfig.training must be a DynamicsTrainingConfig, got {type(self.training).__name__}")
        for name in ("members", "top_k", "simulator_samples", "simulator_episodes"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"LearnConfig.{name} must be an integer >= 1, got {value!r}")
        if self.ranking_horizon is not None and (isinstance(self.ranking_horizon, bool) or self.ranking_horizon < 1):
            raise ValueError(f"LearnConfig.ranking_horizon must be an integer >= 1 or None, got {self.ranking_horizon!r}")
        if not self.simulator_noise_std >= 0:
            raise ValueError(f"LearnConfig.simulator_noise_std must be >= 0, got {self.simulator_noise_std}")
        MLPDynamics(gym.spaces.Box(-1.0, 1.0, (1,)), gym.spaces.Box(-1.0, 1.0, (1,)), self.hidden, self.activation)

    def training_config(self, seed: int) -> DynamicsTrainingConfig:
        """:attr:`training` with the run's ``seed`` and :attr:`progress`."""
        return dataclasses.replace(self.training, seed=seed, progress=self.progress)


def model_kind(model: Any) -> str:
    """``"MLPDynamics"``, or ``"EnsembleDynamics of E MLPs"``, for the manifest."""
    if isinstance(model, EnsembleDynamics):
        return f"EnsembleDynamics of {model.size} MLPs (bootstrapped episodes, mean propagation)"
    return "MLPDynamics"


def fit_dynamics(
    observation_space: gym.Space[Any],
    action_space: gym.Space[Any],
    train: TransitionDataset,
    heldout: TransitionDataset,
    config: LearnConfig | None = None,
    *,
    seed: int = 0,
    addon: Any | None = None,
    noise: str = "",
    collect_seconds: float = 0.0,
    report_horizon: int | None = None,
) -> tuple[MLPDynamics | EnsembleDynamics, DynamicsReport]:
    """Train an :class:`~residual_mppi_gym.dynamics.MLPDynamics` on ``train``; measure it on ``heldout``.

    Args:
        observation_space: The env's observation space (a ``Box``, or a ``Dict`` of them).
        action_space: The env's action ``Box``.
        train: Training transitions (validation episodes are taken from them).
        heldout: Held-out transitions, never trained on.
        config: Model, training and measurement settings.
        seed: Seed of the initial weights (``torch.manual_seed``), the validation split and the batches.
        addon: ``r_R(obs, action, next_obs) -> (N,)``: also rank the held-out windows by it.
        noise: How the data were explored, for the report.
        collect_seconds: Seconds the collection took, for the report.
        report_horizon: Open-loop steps measured (default: the training horizon; a one-step
            model is measured over more steps than it was trained on).

    Raises:
        ValueError: the held-out data hold no window of ``H`` steps, or the training data none
            (checked before training).
    """
    config = config or LearnConfig()
    horizon = report_horizon or config.training.horizon
    starts = heldout.window_starts(horizon)
    if len(starts) == 0:
        raise ValueError(
            f"the held-out data ({describe_data(heldout)}) holds no window of {horizon} steps: episodes ended sooner "
            "(terminations); collect more held-out transitions or lower the horizon"
        )
    started = time.time()
    model: Any
    if config.members > 1:
        model, trained = train_ensemble(
            train, config.members, config.training_config(seed), hidden=config.hidden, activation=config.activation, seed=seed
        )
        history = trained.members[0]
    else:
        torch.manual_seed(seed)
        model = MLPDynamics(observation_space, action_space, hidden=config.hidden, activation=config.activation)
        history = train_dynamics(model, train, config.training_config(seed))
    train_seconds = time.time() - started
    error = open_loop_error(model, heldout, horizon, starts)
    ranking = None
    if addon is not None:
        ranking = window_ranking(
            model, heldout, addon, config.ranking_horizon or horizon, discount=config.ranking_discount, top_k=config.top_k
        )
    report = DynamicsReport(
        horizon=horizon,
        open_loop_error=tuple(float(e) for e in error),
        open_loop_error_median=tuple(float(e) for e in median_open_loop_error(model, heldout, horizon, starts)),
        zero_model_error=tuple(float(e) for e in zero_model_error(model, heldout, horizon, starts)),
        train_transitions=len(train),
        train_episodes=len(train.episode_ids()),
        heldout_transitions=len(heldout),
        heldout_episodes=len(heldout.episode_ids()),
        train_terminated=train.terminated_episodes(),
        heldout_terminated=heldout.terminated_episodes(),
        heldout_windows=len(starts),
        gradient_steps=history.steps,
        best_step=history.best_step,
        stopped_early=history.stopped_early,
        val_loss=tuple((int(s), float(v)) for s, v in history.val),
        train_loss=tuple((int(s), float(v)) for s, v in history.train),
        noise=noise,
        train_seconds=train_seconds,
        collect_seconds=collect_seconds,
        ranking=ranking,
    )
    return model, report


def learn_dynamics(
    env: gym.Env,
    prior: Any,
    steps: int,
    *,
    held_out: float | int = 0.2,
    noise: Any = None,
    config: LearnConfig | None = None,
    seed: int = 0,
    addon: Any | None = None,
    simulator: bool = False,
    plan: PlanRounds | None = None,
) -> tuple[MLPDynamics | EnsembleDynamics, DynamicsReport]:
    """Collect with exploration noise, keep held-out episodes apart, train the multi-step model, measure it.

    With ``plan``, also where the customized planner goes (:mod:`~residual_mppi_gym.pipelines.plan_data`): after
    each round the planner on that round's model runs held-out episodes and the model is measured on them
    (``report.coverage``); each round after the first collects ``plan.steps`` transitions with that planner (plus
    noise) and trains the model again on everything collected.

    Args:
        env: The env (``Box`` actions; ``Box`` or ``Dict``-of-``Box`` observations). Its own time
            limit ends the episodes; it is left open.
        prior: An SB3 model of the env (a loaded prior, e.g. :func:`~residual_mppi_gym.assets.load_prior`).
        steps: Transitions to collect in all, training and held-out.
        held_out: The held-out part: a share of ``steps`` (float in (0, 1)) or a number of
            transitions (int), collected as episodes of its own with seed ``seed + 1``.
        noise: ``None``: actions sampled from the prior's own distribution (the paper's
            exploration noise); ``σ``: Gaussian noise of std ``σ`` (action units) around its
            deterministic action (``0``: none).
        config: Model, training and measurement settings (:class:`LearnConfig`).
        seed: Seed of the training data's collection (the held-out part: ``seed + 1``), of the
            initial weights and of the training.
        addon: An add-on reward ``r_R(obs, action, next_obs) -> (N,)`` (on Dict observations for a
            Dict env): the report then ranks held-out windows by it
            (:attr:`DynamicsReport.ranking`).
        simulator: Also rank ``K`` samples against the true simulator (a Gymnasium MuJoCo env made
            again from ``env.spec``; needs ``addon``): :attr:`DynamicsReport.simulator`.
        plan: :class:`~residual_mppi_gym.pipelines.plan_data.PlanRounds` (needs ``addon``): the planner the
            data are for, the rounds, their steps and noise. A :class:`~residual_mppi_gym.errors.ResidualMPPIWarning`
            says when the last round's planner still leaves the training data.

    Returns:
        ``(model, report)``: the trained model (eval mode) and the :class:`DynamicsReport`.

    Raises:
        UnsupportedSpaceError: a ``Discrete`` (non-``Box``) action space, or observations that are not
            ``Box`` or ``Dict`` of ``Box``.
        SpaceMismatchError: the prior was made for other spaces than the env's.
        ValueError: ``steps`` too small for the held-out split, bad ``held_out`` or ``noise``,
            ``simulator=True`` without an add-on or on an env that was not made by id.
    """
    config = config or LearnConfig()
    check_learnable(env, prior)
    n_train, n_heldout = split_sizes(steps, held_out, config.training.horizon)
    _check_noise(_noise_std(noise), env.action_space)  # type: ignore[arg-type]  # a Box: check_learnable said so
    spec = env.spec
    if simulator and addon is None:
        raise ValueError("simulator=True ranks samples by the add-on's return: give addon= (the add-on reward r_R)")
    if plan is not None and not isinstance(plan, PlanRounds):
        raise TypeError(f"plan must be a PlanRounds (residual_mppi_gym.pipelines.plan_data), got {type(plan).__name__}")
    if plan is not None and addon is None:
        raise ValueError("plan= runs the customized planner, which needs the add-on: give addon= (the add-on reward r_R)")
    if simulator and spec is None:
        raise ValueError("simulator=True rebuilds the env from env.spec: give an env made with gym.make")
    if simulator:
        _require_mujoco(env)
    started = time.time()
    train = collect_transitions(env, prior, n_train, noise=noise, seed=seed, progress=config.progress)
    heldout = collect_transitions(env, prior, n_heldout, noise=noise, seed=seed + 1, progress=config.progress)
    collect_seconds = time.time() - started
    model, report = fit_dynamics(
        env.observation_space, env.action_space, train, heldout, config, seed=seed, addon=addon,
        noise=describe_noise(noise), collect_seconds=collect_seconds,
    )  # fmt: skip
    if plan is not None and addon is not None:
        model, report = _plan_rounds(env, prior, addon, plan, model, report, train, heldout, config, seed)
    if simulator and spec is not None and addon is not None:
        measured = simulator_ranking(
            lambda: gym.make(spec), prior, addon, {"model": model}, horizon=config.ranking_horizon or config.training.horizon,
            samples=config.simulator_samples, noise_std=config.simulator_noise_std, discount=config.ranking_discount,
            episodes=config.simulator_episodes, top_k=config.top_k, progress=config.progress,
        )  # fmt: skip
        report = dataclasses.replace(report, simulator=measured)
    return model, report


def _plan_rounds(
    env: gym.Env,
    prior: Any,
    addon: Any,
    plan: PlanRounds,
    model: Any,
    report: DynamicsReport,
    train: TransitionDataset,
    heldout: TransitionDataset,
    config: LearnConfig,
    seed: int,
) -> tuple[Any, DynamicsReport]:
    """``plan``'s rounds after the first (:func:`learn_dynamics`): measure, collect with the planner, retrain."""
    horizon = config.training.horizon
    first_train, first_noise, coverage = len(train), report.noise, []
    collect_seconds = report.collect_seconds
    for round_ in range(1, plan.rounds + 1):
        policy = planner_policy(prior, model, addon, env, plan)
        started = time.time()
        planned = collect_planned(
            env, policy, plan.heldout_steps(first_train), plan, seed=seed + 1000 + 2 * round_ + 1, progress=config.progress
        )
        collect_seconds += time.time() - started
        measured = plan_coverage(model, train, heldout, planned, addon, round=round_, horizon=config.ranking_horizon or horizon,
                                 discount=config.ranking_discount, top_k=config.top_k, seed=seed)  # fmt: skip
        coverage.append(measured)
        if round_ == plan.rounds:
            break
        started = time.time()
        more = collect_planned(env, policy, plan.round_steps(first_train), plan, seed=seed + 1000 + 2 * round_,
                               progress=config.progress)  # fmt: skip
        collect_seconds += time.time() - started
        union = TransitionDataset(train.observation_codec or train.observation_space, train.action_space,
                                  capacity=len(train) + len(more))  # fmt: skip
        union.extend(train)
        union.extend(more)
        train = union
        noise = f"{first_noise}; then {round_} round(s) of the customized planner with noise {plan.noise} of the half range"
        model, report = fit_dynamics(env.observation_space, env.action_space, train, heldout, config, seed=seed,
                                     addon=addon, noise=noise, collect_seconds=collect_seconds)  # fmt: skip
    report = dataclasses.replace(report, coverage=tuple(coverage), collect_seconds=collect_seconds)
    warn_outside(coverage[-1], plan.rounds)
    return model, report


def save_learned(
    out: str | os.PathLike[str],
    model: MLPDynamics | EnsembleDynamics,
    report: DynamicsReport,
    about: dict[str, Any],
    *,
    command: str = "",
) -> dict[str, Any]:
    """Write ``model.pt`` and ``manifest.json`` (the shipped models' format: ``files`` records ``model.pt``'s SHA-256).

    Args:
        out: The folder.
        model: The trained model.
        report: Its report (recorded whole under ``"report"``).
        about: What the model is of: ``env_id``, ``env_kwargs``, ``prior``, ``config``, ... (merged in).
        command: The command that reproduces it.

    Returns:
        The manifest written.
    """
    folder = Path(out)
    folder.mkdir(parents=True, exist_ok=True)
    model.save(folder / "model.pt", env_id=about.get("env_id"), prior=about.get("prior"), horizon=report.horizon,
               train_steps=report.gradient_steps, best_step=report.best_step,
               open_loop_error=list(report.open_loop_error))  # fmt: skip
    widths = model.hidden
    hidden = f"{len(widths)}x{widths[0]}" if len(set(widths)) == 1 else "-".join(str(h) for h in widths)
    manifest = {
        **about,
        "data": f"{report.train_transitions:,} transitions ({report.train_episodes} episodes), {report.noise}",
        "machine": f"{machine_description()}; {report.train_seconds:.0f} s of training",
        "model": f"{model_kind(model)}, {hidden} {model.activation.capitalize()}, predicts \u0394obs with stored normalisation",
        "open_loop_error_heldout": f"normalised MSE per step over {report.horizon} open-loop steps on "
        f"{report.heldout_episodes} held-out episodes (never trained on): {[float(f'{e:.3g}') for e in report.open_loop_error]}; "
        f"zero-change model: {[float(f'{e:.3g}') for e in report.zero_model_error]}",
        "open_loop_error_per_step": list(report.open_loop_error),
        "open_loop_error_median_per_step": list(report.open_loop_error_median),
        "zero_model_error_per_step": list(report.zero_model_error),
        "heldout": {"transitions": report.heldout_transitions, "episodes": report.heldout_episodes},
        "training": {
            "gradient_steps": report.gradient_steps,
            "best_step": report.best_step,
            "stopped_early": report.stopped_early,
            "val_loss": [list(v) for v in report.val_loss],
        },
        "report": report.to_dict(),
        "collect_seconds": round(report.collect_seconds, 1),
        "train_seconds": round(report.train_seconds, 1),
    }
    return write_manifest(folder, manifest, files=["model.pt"], command=command)


if __name__ == "__main__":  # the command moved to the CLI (CHANGELOG.md): say so rather than run nothing
    raise SystemExit("python -m residual_mppi_gym.pipelines.learn_dynamics is gone: use residual-mppi learn-dynamics")
