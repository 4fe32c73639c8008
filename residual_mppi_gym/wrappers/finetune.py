"""``OnlineDynamicsFinetuner``: fine-tune the model on the transitions actually executed (few-shot)."""

from __future__ import annotations

import dataclasses
import warnings
from collections.abc import Callable
from typing import Any, Literal, SupportsFloat

import gymnasium as gym
import numpy as np
import torch

from residual_mppi_gym.dynamics.dataset import TransitionDataset
from residual_mppi_gym.dynamics.mlp import MLPDynamics
from residual_mppi_gym.dynamics.training import DynamicsTrainingConfig, TrainingHistory, context_of, train_dynamics
from residual_mppi_gym.errors import NonFiniteModelError, ResidualMPPIWarning, SpaceMismatchError
from residual_mppi_gym.utils.finite import require_finite_action
from residual_mppi_gym.wrappers.common import TransitionWrapper, finite_transition

FINETUNE_DEFAULTS = DynamicsTrainingConfig(
    max_steps=300, eval_every=100, learning_rate=3e-4, fit_normalization=False, progress=False
)


def check_box_shapes(component: Any, env: gym.Env, what: str) -> None:
    """A model or dataset that states Box spaces must match the env's shapes (else it fails only at training).

    Raises:
        SpaceMismatchError: naming both shapes.
    """
    for kind in ("observation", "action"):
        space, expected = getattr(component, f"{kind}_space", None), getattr(env, f"{kind}_space")
        if isinstance(space, gym.spaces.Box) and isinstance(expected, gym.spaces.Box) and space.shape != expected.shape:
            raise SpaceMismatchError(
                f"{what} was made for {kind}s of shape {space.shape}, but the env's {kind} space has shape "
                f"{expected.shape}: is it for another env?"
            )


class OnlineDynamicsFinetuner(TransitionWrapper, gym.utils.RecordConstructorArgs):
    """Record executed transitions and fine-tune ``model`` every ``every`` steps or at episode end.

    Put it outside a :class:`~residual_mppi_gym.ResidualMPPIWrapper` that plans with the same
    ``model`` object: training updates the weights in place, so the next plan uses them, and
    it runs between env steps, never inside the planner. The executed action is taken from
    ``info["executed_action"]`` when the inner wrapper reports it.

    Args:
        env: The (planning) env.
        model: The model to fine-tune (the one the planner uses): an ``MLPDynamics`` or another
            model :func:`~residual_mppi_gym.dynamics.train_dynamics` trains (e.g.
            :class:`~residual_mppi_gym.racing.split.SplitStateDynamics`).
        dataset: Where executed transitions go; may already hold the offline data, so
            fine-tuning mixes old and new. In a Dict env, one made for its Dict space
            (dict observations are stored flattened).
        every: ``"episode"`` (train at each episode end) or a number of steps.
        config: Fine-tuning settings (default: 300 steps at lr 3e-4, normalisation kept).
        min_windows: Skip an update until the dataset holds this many windows.
        focus_fraction: Share of every fine-tuning batch drawn from the episodes this wrapper
            recorded (the planner's own states); the rest comes from the whole dataset. The
            planner's data is soon a small part of a large offline dataset: uniform sampling
            would barely see it.
        on_update: Called with each :class:`TrainingHistory`.

    **Safety.** Transitions whose observations or reward are not finite are never stored (they
    would poison the model): they are counted in ``stats["skipped_nonfinite"]`` and flagged in
    ``info["transition_skipped"]``. A fine-tuning round that leaves any weight non-finite is
    rolled back to the weights before it, counted in ``stats["rollbacks"]`` and reported with
    a :class:`~residual_mppi_gym.errors.ResidualMPPIWarning`. ``info["finetune"]`` holds a copy
    of :attr:`stats` after every step. A non-finite incoming action is refused
    (:class:`~residual_mppi_gym.errors.NonFiniteActionError`).

    Attributes:
        stats: ``{"updates", "rollbacks", "skipped_nonfinite"}`` counts.
    """

    def __init__(
        self,
        env: gym.Env,
        model: MLPDynamics,
        dataset: TransitionDataset,
        every: int | Literal["episode"] = "episode",
        config: DynamicsTrainingConfig = FINETUNE_DEFAULTS,
        min_windows: int = 1,
        focus_fraction: float = 0.5,
        on_update: Callable[[TrainingHistory], None] | None = None,
    ) -> None:
        gym.utils.RecordConstructorArgs.__init__(self, every=every, min_windows=min_windows, focus_fraction=focus_fraction)
        gym.Wrapper.__init__(self, env)
        if every != "episode" and (isinstance(every, bool) or not isinstance(every, int) or every < 1):
            raise ValueError(f"every must be 'episode' or a positive number of steps, got {every!r}")
        if isinstance(env.observation_space, gym.spaces.Dict) or dataset.observation_codec is not None:
            dataset.check_env_observations(env.observation_space, "the dataset given")
        else:
            check_box_shapes(model, env, "the model to fine-tune")
            check_box_shapes(dataset, env, "the dataset given")
        if not hasattr(model, "state_dict"):
            raise TypeError(
                f"model must be a torch model train_dynamics can train (e.g. MLPDynamics), got {type(model).__name__}"
            )
        self.model, self.dataset, self.every = model, dataset, every
        self.config, self.min_windows, self.on_update = config, int(min_windows), on_update
        self.focus_fraction = float(focus_fraction)
        self.histories: list[TrainingHistory] = []
        self.online_episodes: set[int] = set()
        self._steps = 0
        self.stats = {"updates": 0, "rollbacks": 0, "skipped_nonfinite": 0}

    def on_reset(self, seed: int | None) -> None:  # noqa: D102
        self.dataset.end_episode()

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:  # noqa: D102
        obs = self.step_start()
        if action is not None:
            require_finite_action(action, "the action given to OnlineDynamicsFinetuner.step")
        next_obs, reward, terminated, truncated, info = self.env.step(action)
        executed = np.asarray(info.get("executed_action", action))
        stored = finite_transition(obs, next_obs, reward) and bool(np.all(np.isfinite(executed)))
        if stored:
            self.online_episodes.add(self.dataset.episode)
            skipped = self.dataset.skipped_nonfinite  # add skips a value beyond float32's range (stored as inf) too
            self.dataset.add(obs, executed, next_obs, float(reward), bool(terminated), bool(truncated), nonfinite="skip")
            stored = self.dataset.skipped_nonfinite == skipped
        else:
            self.dataset.skip(bool(terminated), bool(truncated))  # the transitions around it do not chain
        if not stored:
            self.stats["skipped_nonfinite"] += 1
        self.step_end(next_obs)
        self._steps += 1
        due = (terminated or truncated) if self.every == "episode" else self._steps % self.every == 0
        if due:
            self.update()
        info = dict(info)
        info["transition_skipped"] = not stored
        info["finetune"] = dict(self.stats)
        return next_obs, reward, terminated, truncated, info

    def update(self) -> TrainingHistory | None:
        """Fine-tune now; returns the history (``None`` if there was too little data)."""
        if self.dataset.num_windows(self.config.horizon + context_of(self.model)) < self.min_windows:  # + its history
            return None
        config = dataclasses.replace(self.config, seed=self.config.seed + len(self.histories))
        focus = np.array(sorted(self.online_episodes), dtype=np.int64)
        before = {k: v.detach().clone() for k, v in self.model.state_dict().items()}
        try:
            history = train_dynamics(self.model, self.dataset, config, focus_episodes=focus, focus_fraction=self.focus_fraction)
            broken = ""
        except NonFiniteModelError as exc:  # train_dynamics never returns non-finite weights: it gives back the old ones
            if not isinstance(exc.history, TrainingHistory):
                raise
            history, broken = exc.history, str(exc)
        self.stats["updates"] += 1
        if not broken:  # belt and braces: a model whose training returned non-finite weights anyway
            bad = [k for k, v in self.model.state_dict().items() if v.is_floating_point() and not bool(torch.isfinite(v).all())]
            broken = f"non-finite weights ({bad[:3]})" if bad else ""
        if broken:
            self.model.load_state_dict(before)
            self.stats["rollbacks"] += 1
            warnings.warn(
                f"fine-tuning round {self.stats['updates']} left {broken}; rolled back to the "
                "weights before it (stats['rollbacks'])",
                ResidualMPPIWarning,
                stacklevel=2,
            )
        self.histories.append(history)
        if self.on_update is not None:
            self.on_update(history)
        return history
