"""``Task``: everything that defines one customization problem, usable on its own."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym

from residual_mppi_gym.planner.config import MPPIConfig
from residual_mppi_gym.types import RewardFn, TerminationFn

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
        terminated: The env's termination as a batched predicate ``(obs, action, next_obs) -> (N,)``
            bool, for ``MPPIConfig.termination``: Hopper's healthy range; Ant's, or a flip onto its
            back, which ends an Ant episode in all but name; ``None`` for envs that never terminate.

    What a report records and draws for a task (its per-step trace, the paper's numbers, episode
    metrics, figures) is not part of the problem: :mod:`residual_mppi_gym.eval.task_reports`.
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
    terminated: TerminationFn | None = None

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
        from residual_mppi_gym.dynamics.simulator import MuJoCoSimulatorDynamics

        return MuJoCoSimulatorDynamics(env)

    def load_prior(self, device: str = "cpu") -> Any:
        """The shipped prior: its SB3 model, or a normalizing one (:func:`~residual_mppi_gym.assets.load_prior`)."""
        from residual_mppi_gym.assets import load_prior

        return load_prior(self.prior, device=device)
