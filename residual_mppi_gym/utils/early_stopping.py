"""One training loop with early stopping on a validation score, its settings and its record, for every trainer.

:class:`SupervisedTrainingConfig` holds the settings of that loop that every trainer shares (batch, learning
rate, steps, evaluations, patience, held-out share, gradient clip, seed, progress bar), each declared once:
:class:`~residual_mppi_gym.dynamics.DynamicsTrainingConfig` and
:class:`~residual_mppi_gym.pipelines.cloning.BehaviourCloningConfig` are it plus what is theirs.
:func:`train_with_early_stopping` takes gradient steps, evaluates every ``eval_every`` steps,
keeps the weights of the best evaluation and stops when ``patience`` evaluations in a row did not
improve on it; at the end (or on an exception) the best weights are loaded back. What a step or
an evaluation is, the caller says: the dynamics trainer (:func:`~residual_mppi_gym.dynamics.train_dynamics`,
a multi-step loss, lower is better) and behaviour cloning
(:func:`~residual_mppi_gym.pipelines.cloning.behaviour_cloning`, a log-likelihood, higher is better)
both run it; :class:`TrainingHistory` is what it did.

Example:
    >>> import torch
    >>> weight = torch.nn.Parameter(torch.tensor([4.0]))
    >>> module = torch.nn.ParameterList([weight])
    >>> optimizer = torch.optim.SGD(module.parameters(), lr=0.1)
    >>> def step():
    ...     loss = (weight - 1.0).pow(2).sum()
    ...     optimizer.zero_grad(); loss.backward(); optimizer.step()
    ...     return loss.item()
    >>> result = train_with_early_stopping(module, step, lambda: (weight - 1.0).abs().item(),
    ...                                    max_steps=50, eval_every=10, patience=2, progress=False)
    >>> result.steps, result.best_step, round(weight.item(), 3)
    (50, 50, 1.0)
"""

from __future__ import annotations

import copy
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch
from tqdm.auto import tqdm


@dataclass(frozen=True)
class SupervisedTrainingConfig:
    """The early-stopping loop's settings, shared by every trainer: each field declared here once.

    A trainer's config is this class plus what is its own: :class:`~residual_mppi_gym.dynamics.DynamicsTrainingConfig`
    (the multi-step loss's horizon and discount, weight decay, validation windows, normalisation) and
    :class:`~residual_mppi_gym.pipelines.cloning.BehaviourCloningConfig` (the clamp of the target actions).
    The defaults are the dynamics trainer's (its docstring says where they were measured); a trainer or builder
    that departs from them does so by a named instance of its own config
    (:data:`~residual_mppi_gym.pipelines.cloning.CLONING_TRAINING`, ``pipelines.learn_dynamics.LEARN_TRAINING``, ...).

    Attributes:
        batch_size: Items per gradient step (windows of transitions, demonstration pairs).
        learning_rate: Adam's learning rate.
        max_steps: Gradient steps at most.
        eval_every: Gradient steps between validation evaluations.
        patience: Evaluations without a better validation score before stopping early.
        val_fraction: Share of the episodes held out for validation (whole episodes; 0 disables it where the
            trainer allows it).
        grad_clip: Max gradient norm (``None``: no clipping).
        seed: Seed of the split and the batch sampling.
        progress: Show a tqdm progress bar.
    """

    batch_size: int = 256
    learning_rate: float = 1e-3
    max_steps: int = 5000
    eval_every: int = 250
    patience: int = 6
    val_fraction: float = 0.1
    grad_clip: float | None = 10.0
    seed: int = 0
    progress: bool = True

    def __post_init__(self) -> None:
        name = type(self).__name__
        for field_name in ("batch_size", "max_steps", "eval_every", "patience"):
            value = getattr(self, field_name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"{name}.{field_name} must be an integer >= 1, got {value!r}")
        if not 0 <= self.val_fraction < 1:
            raise ValueError(f"{name}.val_fraction must be in [0, 1), got {self.val_fraction}")
        if not (math.isfinite(self.learning_rate) and self.learning_rate > 0):
            raise ValueError(f"{name}.learning_rate must be > 0, got {self.learning_rate}")
        if self.grad_clip is not None and not self.grad_clip > 0:
            raise ValueError(f"{name}.grad_clip must be > 0 or None, got {self.grad_clip}")

    def loop_settings(self) -> dict[str, Any]:
        """The keywords of :func:`train_with_early_stopping` these settings give (``max_steps``, ..., ``progress``)."""
        return {"max_steps": self.max_steps, "eval_every": self.eval_every, "patience": self.patience,
                "progress": self.progress}  # fmt: skip


@dataclass
class TrainingHistory:
    """What a training run did: the one record of every trainer of the package.

    :func:`train_with_early_stopping` fills it; :func:`~residual_mppi_gym.dynamics.train_dynamics` (scores:
    the multi-step loss, lower is better) and behaviour cloning
    (:func:`~residual_mppi_gym.pipelines.cloning.behaviour_cloning`, scores: the mean log-likelihood
    ``log π(a|x)``, higher is better) return it with what they add.

    Attributes:
        train: ``(step, mean of the step values)`` over each ``eval_every`` interval.
        val: ``(step, score)`` at each evaluation (with ``initial``, first ``(0, initial)``; empty
            without a validation split).
        best_step: Step whose weights were kept (0: the initial ones).
        steps: Steps taken.
        stopped_early: Whether patience ran out.
        skipped_nonfinite: Rows of the dataset left out because they were not finite
            (``train_dynamics(..., nonfinite="skip")``).
        train_size: Items trained on, where the trainer counts them (behaviour cloning: demonstration pairs).
        val_size: Items validated on (behaviour cloning: held-out pairs).
    """

    train: list[tuple[int, float]] = field(default_factory=list)
    val: list[tuple[int, float]] = field(default_factory=list)
    best_step: int = 0
    steps: int = 0
    stopped_early: bool = False
    skipped_nonfinite: int = 0
    train_size: int = 0
    val_size: int = 0


def train_with_early_stopping(
    module: torch.nn.Module,
    step: Callable[[], float],
    validate: Callable[[], float] | None,
    *,
    max_steps: int,
    eval_every: int,
    patience: int,
    maximize: bool = False,
    initial: float | None = None,
    desc: str = "training",
    progress: bool = True,
) -> TrainingHistory:
    """Run ``step`` up to ``max_steps`` times; keep ``module``'s weights of the best ``validate`` score.

    Args:
        module: Whose ``state_dict`` is kept and restored (the weights ``step`` trains).
        step: One gradient step; returns the value averaged into :attr:`TrainingHistory.train`.
        validate: The validation score of the current weights, called every ``eval_every``
            steps and at the last; ``None``: no validation, the latest weights are kept.
        max_steps: Steps at most.
        eval_every: Steps between evaluations.
        patience: Evaluations in a row without a better score before stopping.
        maximize: Higher scores are better (a likelihood) instead of lower (a loss).
        initial: The score of the weights before training, recorded as step 0: later weights
            are kept only if they beat it.
        desc: The progress bar's label.
        progress: Show a tqdm progress bar.

    Returns:
        The :class:`TrainingHistory`; ``module`` holds the kept weights.
    """
    result = TrainingHistory()
    best = (-math.inf if maximize else math.inf) if initial is None else initial
    if initial is not None:
        result.val.append((0, initial))
    best_state, bad = copy.deepcopy(module.state_dict()), 0
    running: list[float] = []
    bar = tqdm(range(1, max_steps + 1), desc=desc, disable=not progress, leave=False)
    try:
        for index in bar:
            running.append(step())
            result.steps = index
            if index % eval_every and index != max_steps:
                continue
            result.train.append((index, float(np.mean(running))))
            running.clear()
            if validate is None:
                best_state, result.best_step = copy.deepcopy(module.state_dict()), index
                continue
            score = validate()
            result.val.append((index, score))
            bar.set_postfix(train=f"{result.train[-1][1]:.3g}", val=f"{score:.3g}")
            if score > best if maximize else score < best:
                best, best_state, bad, result.best_step = score, copy.deepcopy(module.state_dict()), 0, index
            else:
                bad += 1
                if bad >= patience:
                    result.stopped_early = True
                    break
    finally:
        bar.close()
        module.load_state_dict(best_state)
    return result
