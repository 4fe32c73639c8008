"""Multi-step training of dynamics models (the paper's Sec. 3.2 / Algorithm 2 loss).

The model is rolled on its own predictions over windows of ``H`` steps and penalised with
``Σ_{t=1}^{H} γ^{t-1} ‖(s_t − ŝ_t)/σ_s‖²`` (``σ_s``: the model's observation std, so every
observation dimension counts alike). ``horizon=1`` is the usual one-step loss.

Besides :class:`~residual_mppi_gym.dynamics.MLPDynamics`, any ``nn.Module`` with
``fit_normalization(dataset)`` and ``rollout_errors(batch) -> (B, H, k)`` (scaled open-loop
errors) trains here, e.g. :class:`~residual_mppi_gym.racing.split.SplitStateDynamics`; its
``context`` attribute (default 0) is the number of transitions before each window it reads as
history, so windows of ``context + H`` steps are drawn for it.

Non-finite data never train a model: :func:`train_dynamics` refuses a dataset with a NaN or inf
row (or, with ``nonfinite="skip"``, trains on the other rows), and it never returns a model whose
weights or normalisation statistics are not finite: it puts back the weights it was given and
raises :class:`~residual_mppi_gym.errors.NonFiniteModelError`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from residual_mppi_gym.dynamics.dataset import TransitionDataset, WindowBatch
from residual_mppi_gym.dynamics.mlp import MLPDynamics
from residual_mppi_gym.errors import NonFiniteModelError, SpaceMismatchError
from residual_mppi_gym.utils.early_stopping import SupervisedTrainingConfig, train_with_early_stopping
from residual_mppi_gym.utils.early_stopping import TrainingHistory as TrainingHistory  # the one record, returned here
from residual_mppi_gym.utils.finite import NonFinitePolicy, check_nonfinite_policy, require_finite_model


@dataclass(frozen=True)
class DynamicsTrainingConfig(SupervisedTrainingConfig):
    """How to train a dynamics model: the early-stopping loop's settings and the multi-step loss's.

    The one set of dynamics-training settings: every builder composes it (a field ``training``) instead of
    redeclaring its fields; the loop's own (batch size, learning rate, steps, evaluations, patience, held-out
    share, gradient clip, seed, progress) are those of
    :class:`~residual_mppi_gym.utils.early_stopping.SupervisedTrainingConfig`, which behaviour cloning shares.
    Defaults train a 4×256 model on ~10⁴–10⁵ transitions in a few minutes on a 2-core
    CPU (the development machine, x86_64, no GPU). They depart from the paper's table (lr 1e-5, 200k samples)
    where that would take hours here: Adam's learning rate is 1e-3 with early stopping on held-out episodes
    instead. A builder departs from them only where the files it shipped were made otherwise, by a named default
    of its own: ``pipelines.learn_dynamics.LEARN_TRAINING`` (3,000 steps, patience 8),
    ``pipelines.build_dynamics.BUILD_TRAINING`` (3,000 steps, patience 100: the shipped MLPs),
    ``pipelines.build_split.SPLIT_TRAINING`` (4,000 steps, patience 8: the shipped split-state models).

    Attributes:
        batch_size: Windows per gradient step (paper: 256).
        learning_rate: Adam's learning rate.
        max_steps: Gradient steps at most.
        eval_every: Gradient steps between validation evaluations.
        patience: Evaluations without improvement before stopping early.
        val_fraction: Share of the training episodes held out for validation (0 disables it).
        grad_clip: Max gradient norm (``None``: no clipping).
        seed: Seed of the window sampling and the split.
        progress: Show a tqdm progress bar.
        horizon: ``H``, steps the model is rolled on its own predictions (paper: 8).
        discount: ``γ`` of the per-step errors (paper: 0.9).
        weight_decay: Adam's weight decay.
        val_windows: Validation windows evaluated at each evaluation (a fixed set).
        fit_normalization: Refit the model's normalisation on the data first (turn off
            when fine-tuning, so the model's input scaling stays what it was).
    """

    horizon: int = 8
    discount: float = 0.9
    weight_decay: float = 0.0
    val_windows: int = 2048
    fit_normalization: bool = True

    def __post_init__(self) -> None:
        super().__post_init__()
        for name in ("horizon", "val_windows"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"DynamicsTrainingConfig.{name} must be an integer >= 1, got {value!r}")
        if not 0 < self.discount <= 1:
            raise ValueError(f"DynamicsTrainingConfig.discount must be in (0, 1], got {self.discount}")


def _refuse_nonfinite(model: Any, initial: dict[str, torch.Tensor], what: str, history: TrainingHistory | None) -> None:
    """Raise (after putting back the ``initial`` weights) unless ``model``'s weights and statistics are finite."""
    try:
        require_finite_model(model, what)
    except NonFiniteModelError as exc:
        model.load_state_dict(initial)
        error = NonFiniteModelError(f"{exc}; the model was given back its weights from before training")
        error.history = history  # what the failed run did, for a caller that recovers (the fine-tuner)
        raise error from None


def context_of(model: Any) -> int:
    """Transitions a model reads as history before each training window (``model.context``, default 0)."""
    return int(getattr(model, "context", 0))


def multi_step_loss(model: MLPDynamics, batch: WindowBatch, discount: float) -> torch.Tensor:
    """``Σ_{t=1}^{H} γ^{t-1} mean‖(s_t − ŝ_t)/σ_s‖²`` with ``ŝ`` rolled from ``s_0`` on the model's own predictions.

    For a Dict model the norm runs over the predicted (dynamic) keys only. A model with
    ``rollout_errors`` computes the scaled errors itself (its windows include its context).
    """
    rollout_errors = getattr(model, "rollout_errors", None)
    if rollout_errors is not None:
        per_step: torch.Tensor = rollout_errors(batch).pow(2).sum(-1).mean(0)  # (H,)
        weights = discount ** torch.arange(per_step.shape[0], dtype=per_step.dtype, device=per_step.device)
        return (weights * per_step).sum()
    horizon = batch.actions.shape[1]
    pred = batch.obs
    total = batch.obs.new_zeros(())
    for t in range(horizon):
        pred = model(pred, batch.actions[:, t])
        err = model.scaled_error(pred, batch.next_obs[:, t]).pow(2).sum(-1).mean()
        total = total + discount**t * err
    return total


def check_fits(model: MLPDynamics, dataset: TransitionDataset) -> None:
    """Raise ``SpaceMismatchError`` unless the dataset's rows are laid out as the model reads them."""
    check_dataset = getattr(model, "check_dataset", None)
    if check_dataset is not None:
        check_dataset(dataset)
        return
    codec, data_codec = model.observation_codec, dataset.observation_codec
    if codec is not None:
        codec.check_space(data_codec.space if data_codec else dataset.observation_space, "observations", "the dataset")
    elif data_codec is not None:
        raise SpaceMismatchError(
            f"the dataset holds Dict observations (keys {list(data_codec.keys)}), the model reads Box observations; "
            "build the model with the env's Dict observation space"
        )
    elif dataset.observation_space.shape != model.observation_space.shape:
        raise SpaceMismatchError(
            f"the dataset holds observations of shape {dataset.observation_space.shape}, "
            f"the model reads {model.observation_space.shape}"
        )


def split_episodes(dataset: TransitionDataset, horizon: int, val_fraction: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Window starts of training and validation episodes (whole episodes go to one side)."""
    starts = dataset.window_starts(horizon)
    if val_fraction == 0 or len(starts) == 0:
        return starts, starts[:0]
    episodes = np.unique(dataset.episode_of(starts))
    rng = np.random.default_rng(seed)
    n_val = max(1, round(val_fraction * len(episodes))) if len(episodes) > 1 else 0
    val_eps = rng.choice(episodes, size=n_val, replace=False)
    is_val = np.isin(dataset.episode_of(starts), val_eps)
    return starts[~is_val], starts[is_val]


@torch.no_grad()
def open_loop_error(model: MLPDynamics, dataset: TransitionDataset, horizon: int, starts: np.ndarray | None = None) -> np.ndarray:
    """Mean normalised squared error ``‖(s_t − ŝ_t)/σ_s‖²/n`` at each of ``horizon`` open-loop steps, ``(H,)``.

    ``starts`` are window starts of ``context + horizon`` steps for a model with a context.
    """
    span = horizon + context_of(model)
    starts = dataset.window_starts(span) if starts is None else starts
    rollout_errors = getattr(model, "rollout_errors", None)
    if rollout_errors is not None:
        per_step: np.ndarray = rollout_errors(dataset.windows(starts, span)).pow(2).mean(-1).mean(0).cpu().numpy()
        return per_step
    batch = dataset.windows(starts, horizon)
    pred = batch.obs
    errors = []
    for t in range(horizon):
        pred = model(pred, batch.actions[:, t])
        errors.append(model.scaled_error(pred, batch.next_obs[:, t]).pow(2).mean().item())
    return np.array(errors)


def train_dynamics(
    model: MLPDynamics,
    dataset: TransitionDataset,
    config: DynamicsTrainingConfig | None = None,
    focus_episodes: np.ndarray | None = None,
    focus_fraction: float = 0.5,
    *,
    nonfinite: NonFinitePolicy = "raise",
) -> TrainingHistory:
    """Train ``model`` on ``dataset`` with the multi-step loss; keep the best validation weights.

    Example:
        >>> import gymnasium as gym, numpy as np
        >>> space = gym.spaces.Box(-np.inf, np.inf, (1,))
        >>> data = TransitionDataset(space, space)
        >>> x = 0.0
        >>> for t in range(200):  # x' = x + 0.1 u, episodes of 50 steps
        ...     u, end = np.sin(t), t % 50 == 49
        ...     data.add([x], [u], [x + 0.1 * u], 0.0, False, end)
        ...     x = 0.0 if end else x + 0.1 * u
        >>> model = MLPDynamics(space, space, hidden=(16,))
        >>> history = train_dynamics(model, data, DynamicsTrainingConfig(horizon=2, max_steps=50, eval_every=25, progress=False))
        >>> history.steps
        50

    Args:
        model: The model (trained in place; left in eval mode).
        dataset: Transitions; windows of ``config.horizon`` steps are drawn from it.
        config: Training settings.
        focus_episodes: Episode ids to over-sample (fine-tuning: the planner's own episodes).
            ``focus_fraction`` of every batch is drawn from their training windows, the rest
            from all training windows.
        focus_fraction: Share of each batch from ``focus_episodes``, in [0, 1].
        nonfinite: ``"raise"``: refuse a dataset holding a row that is not finite; ``"skip"``:
            train on the other rows (a copy without them; no window spans the gap), counted in
            :attr:`TrainingHistory.skipped_nonfinite`.

    Returns:
        The :class:`TrainingHistory`.

    Raises:
        NonFiniteDataError: (``nonfinite="raise"``) a row of ``dataset`` is not finite: named
            with its episode, step, field and entry.
        NonFiniteModelError: the fitted normalisation or the trained weights are not finite
            (e.g. a learning rate that diverges); the model is given back its weights from before
            the call, and the error's ``history`` attribute holds the run's :class:`TrainingHistory`.
    """
    config = config or DynamicsTrainingConfig()
    check_nonfinite_policy(nonfinite)
    if not (isinstance(model, MLPDynamics) or hasattr(model, "rollout_errors")):
        raise TypeError(f"train_dynamics trains an MLPDynamics or a model with rollout_errors, got {type(model).__name__}")
    check_fits(model, dataset)
    skipped = 0
    if nonfinite == "raise":
        dataset.check_finite("train_dynamics' dataset")
    else:
        skipped = int(dataset.nonfinite_rows().sum())
        dataset = dataset.drop_nonfinite() if skipped else dataset
    name = type(model).__name__
    initial = {k: v.detach().clone() for k, v in model.state_dict().items()}
    if config.fit_normalization:
        model.fit_normalization(dataset)
        _refuse_nonfinite(model, initial, f"the {name}'s normalisation fitted on the data (values too large?)", None)
    span = config.horizon + context_of(model)  # window length: the model's history, then H predicted steps
    train_starts, val_starts = split_episodes(dataset, span, config.val_fraction, config.seed)
    if len(train_starts) == 0:
        raise ValueError(
            f"no training window of {span} consecutive steps in {len(dataset)} transitions; "
            "collect more data or lower the horizon"
        )
    if not 0 <= focus_fraction <= 1:
        raise ValueError(f"focus_fraction must be in [0, 1], got {focus_fraction}")
    focus_starts = train_starts[:0]
    if focus_episodes is not None and len(focus_episodes):
        focus_starts = train_starts[np.isin(dataset.episode_of(train_starts), np.asarray(focus_episodes))]
    n_focus = round(focus_fraction * config.batch_size) if len(focus_starts) else 0
    rng = np.random.default_rng(config.seed)
    val_batch = None
    if len(val_starts):
        chosen = (
            val_starts if len(val_starts) <= config.val_windows else rng.choice(val_starts, config.val_windows, replace=False)
        )
        val_batch = dataset.windows(chosen, span)
    device = next(model.parameters()).device
    optimizer = torch.optim.Adam(model.parameters(), lr=config.learning_rate, weight_decay=config.weight_decay)

    def step() -> float:
        batch = dataset.sample_windows(config.batch_size - n_focus, span, rng, starts=train_starts)
        if n_focus:
            extra = dataset.sample_windows(n_focus, span, rng, starts=focus_starts)
            batch = WindowBatch(*(torch.cat(pair) for pair in zip(batch.__dict__.values(), extra.__dict__.values())))
        batch = WindowBatch(batch.obs.to(device), batch.actions.to(device), batch.next_obs.to(device))
        loss = multi_step_loss(model, batch, config.discount)
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        if config.grad_clip is not None:
            torch.nn.utils.clip_grad_norm_(model.parameters(), config.grad_clip)
        optimizer.step()
        return loss.item()

    validate: Callable[[], float] | None = None
    if val_batch is not None:
        held = WindowBatch(val_batch.obs.to(device), val_batch.actions.to(device), val_batch.next_obs.to(device))

        def validation_loss() -> float:
            model.eval()
            with torch.no_grad():
                val = multi_step_loss(model, held, config.discount).item()
            model.train()
            return val

        validate = validation_loss
    model.train()
    try:
        run = train_with_early_stopping(model, step, validate, desc="dynamics", **config.loop_settings())
    finally:
        model.eval()
    history = run
    history.skipped_nonfinite = skipped
    _refuse_nonfinite(model, initial, f"the trained {name}", history)
    return history
