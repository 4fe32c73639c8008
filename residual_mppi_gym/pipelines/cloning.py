"""Behaviour cloning: an SB3 SAC actor fitted by maximum likelihood to an expert's demonstrations.

A fresh SB3 ``SAC`` with the expert's ``policy_kwargs`` (:func:`make_clone`: same squashed Gaussian actor)
maximises ``(1/N) Σ log π_θ(a_i|x_i)`` over the demonstrations (:func:`behaviour_cloning`), with SB3's own
``SquashedDiagGaussianDistribution`` on ``actor.get_action_dist_params`` (:func:`clone_log_prob`; targets
clamped to ``±(1 − boundary_eps)``, as :class:`~residual_mppi_gym.priors.SB3Prior` scores them). Whole
episodes are held out for validation; the best validation weights are kept and training stops early when
they stop improving (:func:`~residual_mppi_gym.utils.early_stopping.train_with_early_stopping`). Only the
actor is trained. The pipeline around it (the expert, its demonstrations, the files) is
:mod:`~residual_mppi_gym.pipelines.imitation`.

**Observation statistics.** An expert trained under SB3's ``VecNormalize`` reads its observations through
them; its clone must too, or it is fitted and later run on inputs of another scale. :func:`make_clone` gives the
clone the expert's statistics (``vec_normalize=``, else those of the expert's ``get_env()``): the clone's env is
then a frozen ``VecNormalize`` of them, so ``as_prior(clone)``, the wrapper and the policy read them from
``clone.get_env()`` as from any SB3 model trained under them, and :func:`clone_pairs` (the fit, its validation)
normalizes the demonstrations' raw observations with them. The demonstrations keep raw observations.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import gymnasium as gym
import numpy as np
import torch

from residual_mppi_gym.errors import NonFiniteModelError
from residual_mppi_gym.priors.base import check_same_box, require_box
from residual_mppi_gym.utils.early_stopping import SupervisedTrainingConfig, TrainingHistory, train_with_early_stopping
from residual_mppi_gym.utils.finite import require_finite_model

if TYPE_CHECKING:  # the dynamics package imports priors.base: import it lazily, not at module load
    from residual_mppi_gym.dynamics.dataset import TransitionDataset

Tensor = torch.Tensor


@dataclass(frozen=True)
class BehaviourCloningConfig(SupervisedTrainingConfig):
    """How to fit the clone's actor to the demonstrations: the early-stopping loop's settings and the clamp.

    The loop's settings (batch size, learning rate, steps, evaluations, patience, held-out share,
    gradient clip, seed, progress) are :class:`~residual_mppi_gym.utils.early_stopping.SupervisedTrainingConfig`'s,
    the dynamics trainer's too; its defaults are that class's, the pipeline's are :data:`CLONING_TRAINING`.

    Attributes:
        batch_size: Demonstration pairs ``(x, a)`` per gradient step.
        learning_rate: Adam's learning rate.
        max_steps: Gradient steps at most.
        eval_every: Gradient steps between validation evaluations.
        patience: Evaluations without a better validation log-likelihood before stopping.
        val_fraction: Share of demonstration *episodes* held out for validation (> 0: early
            stopping and the choice of weights need it).
        grad_clip: Max gradient norm (``None``: no clipping).
        seed: Seed of the split and the batch sampling.
        progress: Show a tqdm progress bar.
        boundary_eps: Target actions are clamped to ``±(1 − boundary_eps)`` (SB3 scale) before
            their log-prob: SAC's density at exactly ±1 is degenerate.
    """

    boundary_eps: float = 1e-3

    def __post_init__(self) -> None:
        if not 0 < self.val_fraction < 1:
            raise ValueError(f"BehaviourCloningConfig.val_fraction must be in (0, 1), got {self.val_fraction}")
        super().__post_init__()
        if not 0 < self.boundary_eps < 1:
            raise ValueError(f"BehaviourCloningConfig.boundary_eps must be in (0, 1), got {self.boundary_eps}")


#: The pipeline's cloning (:class:`~residual_mppi_gym.pipelines.imitation.ImitationConfig`'s default, and
#: :func:`behaviour_cloning`'s): the shared loop's settings but 20,000 gradient steps at most, an evaluation every
#: 500 and a patience of 8. The shipped ``halfcheetah_bc`` was made with them (its manifest's ``"training"``):
#: 45,000 demonstration pairs, stopped early at step 17,000 (best 13,000), 102 s on a 2-core x86_64 CPU.
CLONING_TRAINING = BehaviourCloningConfig(max_steps=20_000, eval_every=500, patience=8)


def check_sac(model: Any, what: str) -> None:
    """Raise unless ``model`` is an SB3 SAC without gSDE (what behaviour cloning fits); ``what`` names it."""
    from stable_baselines3 import SAC

    if not isinstance(model, SAC):
        raise TypeError(
            f"behaviour cloning here fits an SB3 SAC actor (a squashed Gaussian); the {what} must be a SAC model, "
            f"got {type(model).__name__}"
        )
    if model.policy.actor.use_sde:
        raise NotImplementedError(f"the {what} uses gSDE (use_sde=True), which behaviour cloning does not support")


def make_clone(expert: Any, env: gym.Env, seed: int = 0, *, vec_normalize: Any | None = None) -> Any:
    """A fresh, untrained SB3 SAC with the expert's ``policy_kwargs`` (same actor architecture) and statistics.

    Args:
        expert: The SB3 SAC expert.
        env: The env the clone will act in (must have the expert's spaces).
        seed: Seed of the clone's initial weights.
        vec_normalize: The ``VecNormalize`` the expert was trained under (``None``: the one its ``get_env()`` is
            or wraps, if any). With statistics, the clone's env is ``env`` under a frozen ``VecNormalize`` of a
            copy of them (``training=False``, no reward normalization): ``clone.get_env()`` carries them.

    Raises:
        TypeError: the expert is no SAC, or ``vec_normalize`` is no ``VecNormalize``.
        SpaceMismatchError: the env's actions are not the expert's, or ``vec_normalize`` normalizes other
            observations than the expert's.
    """
    from stable_baselines3 import SAC

    from residual_mppi_gym.priors.statistics import resolve_statistics

    check_sac(expert, "expert")
    check_same_box(expert.action_space, require_box(env.action_space, "env action space"), "clone vs expert actions")
    if env.observation_space.shape != expert.observation_space.shape:
        raise ValueError(
            f"the env's observations have shape {env.observation_space.shape}, the expert's {expert.observation_space.shape}"
        )
    statistics = resolve_statistics(expert, vec_normalize)[0]
    acting: Any = env if statistics is None else _under_statistics(env, statistics)
    return SAC("MlpPolicy", acting, policy_kwargs=dict(expert.policy_kwargs), seed=seed, device="cpu", verbose=0)


def _under_statistics(env: gym.Env, statistics: Any) -> Any:
    """``env`` in a ``DummyVecEnv`` under a frozen ``VecNormalize`` holding a copy of ``statistics``' observation ones."""
    import copy

    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    frozen = VecNormalize(DummyVecEnv([lambda: env]), training=False, norm_obs=True, norm_reward=False,
                          clip_obs=float(statistics.clip_obs), epsilon=float(statistics.epsilon),
                          norm_obs_keys=statistics.norm_obs_keys)  # fmt: skip
    frozen.obs_rms = copy.deepcopy(statistics.obs_rms)
    return frozen


def clone_statistics(clone: Any) -> Any | None:
    """The frozen ``VecNormalize`` an SB3 ``clone`` reads its observations through (its ``get_env()``'s), or ``None``."""
    from residual_mppi_gym.priors.statistics import resolve_statistics

    return resolve_statistics(clone, None)[0]


def clone_log_prob(actor: Any, obs: Tensor, actions: Tensor) -> Tensor:
    """``log π_θ(a|x)`` of an SB3 SAC actor, differentiable in its weights.

    Args:
        actor: ``model.policy.actor`` of a SAC model.
        obs: ``(N, n)`` observations.
        actions: ``(N, m)`` actions in SB3's ``[-1, 1]`` scale, strictly inside it.

    Returns:
        ``(N,)`` log-densities (SB3's squashed-Gaussian log-prob, tanh correction included).
    """
    from stable_baselines3.common.distributions import SquashedDiagGaussianDistribution

    mean, log_std, _ = actor.get_action_dist_params(obs)
    return SquashedDiagGaussianDistribution(actions.shape[-1]).proba_distribution(mean, log_std).log_prob(actions)


def clone_pairs(clone: Any, data: TransitionDataset, starts: np.ndarray, boundary_eps: float) -> tuple[Tensor, Tensor]:
    """``(N, n)`` observations as the clone reads them and ``(N, m)`` clamped SB3-scale actions of the slots ``starts``.

    The observations are the demonstrations' raw ones normalized by the clone's statistics (:func:`clone_statistics`),
    where it has any.
    """
    batch = data.windows(starts, 1)
    actions = clone.policy.scale_action(batch.actions[:, 0].numpy())
    bound = 1.0 - boundary_eps
    obs = batch.obs.float()
    statistics = clone_statistics(clone)
    if statistics is not None:
        obs = torch.as_tensor(statistics.normalize_obs(obs.numpy()), dtype=torch.float32)
    return obs, torch.as_tensor(np.clip(actions, -bound, bound), dtype=torch.float32)


@torch.no_grad()
def mean_log_prob(actor: Any, obs: Tensor, actions: Tensor, chunk: int = 65_536) -> float:
    """Mean ``log π(a|x)`` of an SB3 SAC actor over ``(N, n)`` observations and ``(N, m)`` SB3-scale actions."""
    total = sum(clone_log_prob(actor, obs[i : i + chunk], actions[i : i + chunk]).sum().item() for i in range(0, len(obs), chunk))
    return total / len(obs)


def behaviour_cloning(clone: Any, data: TransitionDataset, config: BehaviourCloningConfig | None = None) -> TrainingHistory:
    """Fit ``clone``'s actor to ``data`` by maximum likelihood; keep the best validation weights.

    Example:
        >>> import gymnasium as gym, numpy as np
        >>> from stable_baselines3 import SAC
        >>> from residual_mppi_gym.dynamics import TransitionDataset
        >>> env = gym.make("Pendulum-v1")
        >>> data = TransitionDataset(env.observation_space, env.action_space)
        >>> rng = np.random.default_rng(0)
        >>> for t in range(400):  # the expert: a = 2·tanh(x₀ + 0.3ε), episodes of 100 steps
        ...     x = rng.normal(size=3).astype(np.float32)
        ...     a = 2 * np.tanh([x[0] + 0.3 * rng.normal()])
        ...     data.add(x, a, x, 0.0, False, t % 100 == 99)
        >>> clone = SAC("MlpPolicy", env, seed=0)
        >>> history = behaviour_cloning(clone, data, BehaviourCloningConfig(max_steps=20, eval_every=10, progress=False))
        >>> history.steps, history.best_step > 0  # step 0 is the untrained clone: the kept weights are better
        (20, True)

    Args:
        clone: An SB3 SAC model (its actor is trained in place; the critic is left alone). Where its
            ``get_env()`` is a ``VecNormalize`` (:func:`make_clone` of an expert trained under one), the actor is
            fitted on the observations normalized by those statistics (:func:`clone_pairs`).
        data: Demonstrations (``obs`` raw, ``action`` in the env's units, episode ids); at least
            two episodes, so that one can be held out.
        config: Training settings (default :data:`CLONING_TRAINING`).

    Returns:
        The :class:`~residual_mppi_gym.utils.early_stopping.TrainingHistory`: its scores are the mean
        log-likelihood ``log π(a|x)`` (``val``'s step 0 is the untrained clone), ``train_size`` and ``val_size``
        the demonstration pairs on each side.

    Raises:
        ValueError: fewer than two demonstration episodes, or no pair left on a side.
        SpaceMismatchError: the demonstrations were made for other spaces than the clone's.
        NonFiniteDataError: a demonstration row is not finite (named with its episode, step and field).
        NonFiniteModelError: the trained actor's weights are not finite; it is given back its
            weights from before the call.
    """
    from residual_mppi_gym.dynamics.training import split_episodes

    config = config or CLONING_TRAINING
    check_sac(clone, "clone")
    check_same_box(clone.action_space, data.action_space, "demonstration actions vs the clone's")
    if data.observation_space.shape != clone.observation_space.shape:
        raise ValueError(
            f"demonstration observations have shape {data.observation_space.shape}, the clone's {clone.observation_space.shape}"
        )
    data.check_finite("the demonstrations")
    n_episodes = len(data.episode_ids())
    if n_episodes < 2:
        raise ValueError(f"behaviour cloning holds out whole episodes: give at least 2 demonstration episodes, got {n_episodes}")
    train_starts, val_starts = split_episodes(data, 1, config.val_fraction, config.seed)
    if len(train_starts) == 0 or len(val_starts) == 0:
        raise ValueError(f"the split left {len(train_starts)} training and {len(val_starts)} held-out pairs; give more episodes")
    train_obs, train_act = clone_pairs(clone, data, train_starts, config.boundary_eps)
    val_obs, val_act = clone_pairs(clone, data, val_starts, config.boundary_eps)
    actor = clone.policy.actor
    initial = {k: v.detach().clone() for k, v in actor.state_dict().items()}
    optimizer = torch.optim.Adam(actor.parameters(), lr=config.learning_rate)
    rng = np.random.default_rng(config.seed)
    actor.set_training_mode(False)
    untrained = mean_log_prob(actor, val_obs, val_act)  # the untrained clone: step 0, what later weights must beat
    actor.set_training_mode(True)

    def step() -> float:
        idx = torch.as_tensor(rng.integers(0, len(train_obs), config.batch_size))
        loss = -clone_log_prob(actor, train_obs[idx], train_act[idx]).mean()
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        if config.grad_clip is not None:
            torch.nn.utils.clip_grad_norm_(actor.parameters(), config.grad_clip)
        optimizer.step()
        return -loss.item()

    try:
        validate = lambda: mean_log_prob(actor, val_obs, val_act)  # noqa: E731
        run = train_with_early_stopping(
            actor, step, validate, maximize=True, initial=untrained, desc="behaviour cloning", **config.loop_settings()
        )
    finally:
        actor.set_training_mode(False)
    try:
        require_finite_model(actor, "the behaviour-cloned actor")
    except NonFiniteModelError as exc:
        actor.load_state_dict(initial)
        raise NonFiniteModelError(f"{exc}; the clone was given back its weights from before training") from None
    run.train_size, run.val_size = len(train_obs), len(val_obs)
    return run
