"""``Task``: everything that defines one customization problem, usable on its own."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym

from residual_mppi_gym.planner.config import MPPIConfig
from residual_mppi_gym.types import RewardFn

#: A per-step function of one real transition ``(obs, action, next_obs, info) -> float``.
StepFn = Callable[[Any, Any, Any, dict[str, Any]], float]


def shipped_model(name: str, what: str, remedy: str) -> Any:
    """The shipped planning model ``name`` (:func:`~residual_mppi_gym.assets.load_dynamics`), for a task's factory.

    Args:
        name: Folder under ``assets/dynamics``.
        what: What the model is, for the error (``"the racetrack's learned split-state model"``).
        remedy: What to do when it is missing.

    Raises:
        FileNotFoundError: saying which file was expected, and ``remedy``.
    """
    from residual_mppi_gym.assets import ASSETS, load_dynamics

    path = ASSETS / "dynamics" / name / "model.pt"
    if not path.exists():
        raise FileNotFoundError(f"{what} {name!r} is not shipped yet (expected {path}, got no such file): {remedy}")
    return load_dynamics(name)


@dataclass(frozen=True)
class Trace:
    """What the paper's visualisation figure plots for a task, one line per method.

    Attributes:
        x: Key of the horizontal axis (``"step"`` for the step index) in :attr:`values`' output.
        y: Key of the vertical axis.
        xlabel: Axis label.
        ylabel: Axis label.
        values: ``(next_obs, info) -> {key: float}`` recorded after every step.
    """

    x: str
    y: str
    xlabel: str
    ylabel: str
    values: Callable[[Any, dict[str, Any]], dict[str, float]]


@dataclass(frozen=True)
class EpisodeMetrics:
    """Metrics of a whole episode from its step infos (lap times), pooled over episodes in reports.

    Attributes:
        compute: ``infos -> {key: [values]}`` from the infos of one episode's steps, in order;
            a report pools each key's values over every episode of a method (mean ± std).
        labels: Column header of each key, in table order.
        digits: Decimals of each key in tables (default 2).
        count_label: Header of the column counting the first key's pooled values.
        note: One line for the report: what is pooled, and how the paper measured it.
        heading: The report's section heading of the table.
    """

    compute: Callable[[Sequence[dict[str, Any]]], dict[str, list[float]]]
    labels: dict[str, str]
    digits: dict[str, int] = field(default_factory=dict)
    count_label: str = "n"
    note: str = ""
    heading: str = "Per lap"


@dataclass(frozen=True)
class Task:
    """A customization task: env, add-on, basic reward, model and planning defaults.

    Attributes:
        name: Short name (``"pendulum"``).
        env_id: Gymnasium id.
        addon_reward: ``r_R(obs, action, next_obs) -> (N,)``, the new requirement.
        basic_reward: The env's own reward as a batched torch function (for the
            guided/full/valued baselines), or ``None`` if not available.
        basic_weight: ``ω`` of the full task ``ω·r + r_R``.
        config: Planning hyperparameters tuned for this task.
        prior: Name of the shipped prior (see :mod:`residual_mppi_gym.assets`).
        dynamics_factory: Builds the default dynamics model.
        metric: Name of the add-on metric and a per-step function of one real transition
            ``(obs, action, next_obs, info)`` (numpy arrays and the env's info), averaged over
            an episode.
        env_kwargs: Keyword arguments of ``gym.make``.
        description: One line for humans.
        step_addon: The add-on on one real transition from the simulator's own quantities
            (``info``), where the batched :attr:`addon_reward` only estimates it from
            observations (Ant's ``Δy/Δt``); ``None`` when :attr:`addon_reward` is exact.
        basic_note: How exact :attr:`basic_reward` is, for humans.
        trace: What to plot per step in the visualisation figure.
        paper: The paper's numbers for this task, for reports: Table 1 rows
            (``{paper_key: {"total", "basic", "metric", "addon": (mean, std)}}``), or rows of
            :attr:`episode_metrics` keys by method name (the racetrack's Table 2; ``nan``: failed).
        episode_metrics: Whole-episode metrics (e.g. lap time and off-course steps per lap),
            computed from each episode's step infos and reported pooled over episodes.
        figures: Task-specific figures of a run directory, ``(episodes, out_dir) -> [paths]``
            (``episodes``: :func:`residual_mppi_gym.eval.report.load_episodes`), drawn by the
            report after the generic ones (the racetrack's racing lines and additive actions).
    """

    name: str
    env_id: str
    addon_reward: RewardFn
    basic_reward: RewardFn | None
    basic_weight: float
    config: MPPIConfig
    prior: str
    dynamics_factory: Callable[[], Any]
    metric: tuple[str, StepFn] | None = None
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    description: str = ""
    step_addon: StepFn | None = None
    basic_note: str = ""
    trace: Trace | None = None
    paper: dict[str, dict[str, tuple[float, float]]] | None = None
    episode_metrics: EpisodeMetrics | None = None
    figures: Callable[[Any, Any], list[Any]] | None = None

    def make_env(self, **kwargs: Any) -> gym.Env:
        """``gym.make(env_id, **env_kwargs, **kwargs)``."""
        return gym.make(self.env_id, **{**self.env_kwargs, **kwargs})

    def dynamics(self) -> Any:
        """A fresh default dynamics model."""
        return self.dynamics_factory()

    def simulator(self, env: gym.Env) -> Any:
        """The true simulator of ``env`` as a planning model (MuJoCo tasks; plan in float64).

        Raises:
            TypeError: if the env is not a MuJoCo env this package can observe.
        """
        from residual_mppi_gym.dynamics.oracle import MuJoCoSimulatorDynamics

        return MuJoCoSimulatorDynamics(env)

    def load_prior(self, device: str = "cpu") -> Any:
        """The shipped prior: its SB3 model, or a normalizing one (:func:`~residual_mppi_gym.assets.load_prior`)."""
        from residual_mppi_gym.assets import load_prior

        return load_prior(self.prior, device=device)
