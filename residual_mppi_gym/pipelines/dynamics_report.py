"""What a learned model is worth on held-out episodes: :class:`DynamicsReport`.

The open-loop error per step (mean and median of ``‖(s_t − ŝ_t)/σ_s‖²/n``) beside the zero-change model's
(:func:`zero_model_error`, ``ŝ_t = s_0``: the known answer any useful model must beat), the training's course and,
with an add-on, how the model ranks held-out windows.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
import torch

from residual_mppi_gym.dynamics.dataset import TransitionDataset
from residual_mppi_gym.dynamics.mlp import MLPDynamics
from residual_mppi_gym.dynamics.ranking import WindowRanking


@dataclass(frozen=True)
class DynamicsReport:
    """What ``learn_dynamics`` (or ``fit_dynamics``) measured. Errors are ``‖(s_t − ŝ_t)/σ_s‖²/n``.

    Attributes:
        horizon: ``H``, open-loop steps measured.
        open_loop_error: ``(H,)`` mean error over the held-out windows at each open-loop step.
        open_loop_error_median: ``(H,)`` the median (a few bad windows can dominate the mean).
        zero_model_error: ``(H,)`` mean error of the zero-change model ``ŝ_t = s_0`` on the same
            windows: the reference a model must beat.
        train_transitions: Transitions trained on (validation episodes included).
        train_episodes: Their episodes.
        heldout_transitions: Held-out transitions.
        heldout_episodes: Their episodes.
        heldout_windows: Held-out windows of ``H`` steps measured.
        gradient_steps: Gradient steps taken.
        best_step: Step whose weights were kept.
        stopped_early: Whether the validation loss stopped improving before ``train_steps``.
        val_loss: ``(step, loss)`` at each validation evaluation.
        train_loss: ``(step, mean loss)`` over each evaluation interval.
        noise: How the actions were explored.
        train_seconds: Seconds of training.
        collect_seconds: Seconds of collection.
        ranking: How the model ranks held-out windows by their add-on return (with an add-on).
        simulator: The K-sample ranking against the true simulator (``simulator=True``):
            ``{"states", "addon_spread", "prior_term_spread", "models": {"model": {"correlation",
            "top_k_gain_share", "abs_bias"}}}``.
        train_terminated: Training episodes that ended by termination (a fall); ``-1``: not counted (older reports).
        heldout_terminated: Held-out episodes that did.
        coverage: With ``plan=PlanRounds(...)``: one
            :class:`~residual_mppi_gym.pipelines.plan_data.PlanCoverage` per round, that round's model on
            held-out episodes of the planner built on it (the last is the returned model's).
    """

    horizon: int
    open_loop_error: tuple[float, ...]
    open_loop_error_median: tuple[float, ...]
    zero_model_error: tuple[float, ...]
    train_transitions: int
    train_episodes: int
    heldout_transitions: int
    heldout_episodes: int
    heldout_windows: int
    gradient_steps: int
    best_step: int
    stopped_early: bool
    val_loss: tuple[tuple[int, float], ...]
    train_loss: tuple[tuple[int, float], ...]
    noise: str
    train_seconds: float
    collect_seconds: float = 0.0
    ranking: WindowRanking | None = None
    simulator: dict[str, Any] | None = None
    coverage: tuple[Any, ...] = ()
    train_terminated: int = -1
    heldout_terminated: int = -1

    @property
    def best_val_loss(self) -> float | None:
        """The lowest validation loss (``None`` without validation episodes)."""
        return min(loss for _, loss in self.val_loss) if self.val_loss else None

    def to_dict(self) -> dict[str, Any]:
        """The fields (and ``best_val_loss``) as a JSON-able dict."""
        out = asdict(self)
        out["ranking"] = self.ranking.to_dict() if self.ranking is not None else None
        out["coverage"] = [c.to_dict() for c in self.coverage]
        out["best_val_loss"] = self.best_val_loss
        return json.loads(json.dumps(out))

    def summary(self) -> str:
        """A few lines for humans: data, training, held-out errors against the zero-change model, rankings."""
        steps = sorted({1, 2, 4, self.horizon} & set(range(1, self.horizon + 1)))
        cells = "  ".join(f"{t:>9}" for t in steps)
        model = "  ".join(f"{self.open_loop_error[t - 1]:9.4g}" for t in steps)
        zero = "  ".join(f"{self.zero_model_error[t - 1]:9.4g}" for t in steps)

        def ended(count: int) -> str:
            return "" if count < 0 else f", {count} ended by termination"

        lines = [
            f"data: {self.train_transitions:,} training transitions ({self.train_episodes} episodes"
            f"{ended(self.train_terminated)}), {self.heldout_transitions:,} held-out ({self.heldout_episodes} episodes"
            f"{ended(self.heldout_terminated)}); {self.noise}",
            f"training: {self.gradient_steps} gradient steps, best at {self.best_step}"
            + (", stopped early" if self.stopped_early else "")
            + (f", validation loss {self.best_val_loss:.4g}" if self.best_val_loss is not None else "")
            + f" ({self.train_seconds:.0f} s)",
            f"held-out open-loop error, {self.heldout_windows} windows (normalised squared error per dimension):",
            f"  {'step':<12}{cells}",
            f"  {'model':<12}{model}",
            f"  {'zero-change':<12}{zero}",
        ]
        if self.ranking is not None:
            r = self.ranking
            lines.append(
                f"add-on ranking of {r.windows} held-out windows (T={r.horizon}): Spearman {r.spearman:.3f} "
                f"(zero-change model {r.zero_model_spearman:.3f}), of the change {r.change_spearman:.3f}, "
                f"top-{r.top_k} gain share {r.top_k_gain_share:.3f}"
            )
        if self.simulator is not None:
            row = self.simulator["models"]["model"]
            lines.append(
                f"against the simulator, {self.simulator['states']} states: correlation {row['correlation']:.3f}, "
                f"top-k gain share {row['top_k_gain_share']:.3f}"
            )
        lines += [coverage.summary() for coverage in self.coverage]
        return "\n".join(lines)


@torch.no_grad()
def median_open_loop_error(model: MLPDynamics, dataset: TransitionDataset, horizon: int, starts: np.ndarray) -> np.ndarray:
    """Median over windows of ``‖(s_t − ŝ_t)/σ_s‖²/n`` at each open-loop step, ``(H,)``.

    :func:`~residual_mppi_gym.dynamics.open_loop_error` reports the mean, which a few large
    errors can dominate; the median shows the typical window.
    """
    batch = dataset.windows(starts, horizon)
    pred, medians = batch.obs, []
    for t in range(horizon):
        pred = model(pred, batch.actions[:, t])
        medians.append(model.scaled_error(pred, batch.next_obs[:, t]).pow(2).mean(-1).median().item())
    return np.array(medians)


@torch.no_grad()
def zero_model_error(model: MLPDynamics, dataset: TransitionDataset, horizon: int, starts: np.ndarray) -> np.ndarray:
    """``(H,)`` mean ``‖(s_t − s_0)/σ_s‖²/n``: the error of predicting no change, in the model's scaling."""
    batch = dataset.windows(starts, horizon)
    return np.array([model.scaled_error(batch.obs, batch.next_obs[:, t]).pow(2).mean().item() for t in range(horizon)])
