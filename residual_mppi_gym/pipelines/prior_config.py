"""What a prior's training run is: its config, and the envs, policy and algorithm arguments SB3 gets from it.

:class:`PriorTrainingConfig` says what :func:`~residual_mppi_gym.pipelines.train_prior.train_prior` trains
(env, algorithm, steps, normalization, HER, warm start, flips and tilt), :class:`TrainingHooks` what a trainer
built on it changes (:mod:`~residual_mppi_gym.pipelines.train_rl_baseline`); :func:`env_factory`,
:func:`policy_and_kwargs` and :func:`algo_discount` turn a config into what SB3's ``make_vec_env``, the
algorithm's constructor and ``VecNormalize`` take.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import gymnasium as gym

from residual_mppi_gym.priors.algorithms import ALGOS

if TYPE_CHECKING:
    from stable_baselines3.common.base_class import BaseAlgorithm

#: The algorithms with a replay buffer (HER needs one).
OFF_POLICY = ("SAC", "TQC", "TD3", "DDPG")
#: The HER settings of ``--her``.
HER_KWARGS: dict[str, Any] = {"goal_selection_strategy": "future", "n_sampled_goal": 4}
#: The keys a goal-conditioned (HER) observation space must have.
GOAL_KEYS = ("observation", "achieved_goal", "desired_goal")


@dataclass(frozen=True)
class PriorTrainingConfig:
    """How to train one prior.

    Attributes:
        env_id: Gymnasium id of the environment.
        algo: SB3 (or sb3-contrib) algorithm name, one of SAC, TQC, PPO, A2C, TD3, DDPG.
        total_steps: Environment steps to train for.
        seed: Seed of the algorithm and the environment.
        checkpoint_every: Steps between checkpoints (model and, for off-policy algorithms,
            the replay buffer).
        eval_episodes: Episodes of the deterministic policy for the manifest's return.
        n_envs: Parallel environments (in one process, ``DummyVecEnv``).
        env_kwargs: Keyword arguments of ``gym.make``.
        algo_kwargs: Keyword arguments of the algorithm's constructor.
        torch_threads: ``torch.set_num_threads`` for the training process.
        normalize: Wrap the training envs in SB3's ``VecNormalize`` (observations) and save
            its statistics as ``vecnormalize.npz`` beside the model.
        normalize_reward: With ``normalize``, also scale rewards by a running std of the
            discounted return (training only: it does not change what the policy reads).
        her: Train with SB3's ``HerReplayBuffer`` (:data:`HER_KWARGS`); needs an off-policy
            algorithm and a goal-conditioned ``Dict`` env (:data:`GOAL_KEYS`).
        init_from: A prior to continue from (a warm start, see :mod:`~residual_mppi_gym.pipelines.train_prior`): a
            shipped prior's name (``"hopper_sac"``), or a prior folder or ``model.zip`` (that
            one needs ``trusted``). Its networks (policy, critics and their targets, SAC's
            entropy coefficient) and observation statistics start the fresh model; the replay
            buffer and the optimizers start empty. ``None``: a model from scratch.
        critic_warmup: Env steps from the start during which only the critic learns, the
            actor held (:class:`~residual_mppi_gym.priors.warm_start.CriticWarmup`; off-policy
            algorithms). A warm start needs it: updates on a nearly empty buffer undo the actor.
        terminate_on_flip: End a training episode when the root body turns over
            (:class:`~residual_mppi_gym.wrappers.termination.FlipTermination`; envs whose first
            joint is free, such as Ant). The manifest's evaluation runs on the env as it is.
        flip_up_z: With ``terminate_on_flip``, the z component of the root's up axis below which
            the episode ends: 0 once it is tilted past 90°, 0.5 past 60° (sooner after the
            actions that tipped it over).
        tilt_penalty: Subtract ``tilt_penalty · (1 − up_z)`` from each training step's reward,
            ``up_z`` the root's up-axis z (:class:`~residual_mppi_gym.wrappers.tilt.TiltPenalty`;
            envs whose first joint is free): a cost that grows as the body leans, before a flip.
            0: off. The manifest's evaluation runs on the env as it is.
    """

    env_id: str
    algo: str = "SAC"
    total_steps: int = 100_000
    seed: int = 0
    checkpoint_every: int = 25_000
    eval_episodes: int = 10
    n_envs: int = 1
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    algo_kwargs: dict[str, Any] = field(default_factory=dict)
    torch_threads: int = 1
    normalize: bool = False
    normalize_reward: bool = False
    her: bool = False
    init_from: str | None = None
    critic_warmup: int = 0
    terminate_on_flip: bool = False
    flip_up_z: float = 0.0
    tilt_penalty: float = 0.0

    def __post_init__(self) -> None:
        if self.algo.upper() not in ALGOS:
            raise ValueError(f"algo must be one of {ALGOS}, got {self.algo!r}")
        if self.total_steps <= 0 or self.checkpoint_every <= 0:
            raise ValueError(
                f"total_steps and checkpoint_every must be positive, got {self.total_steps} and {self.checkpoint_every}"
            )
        if self.normalize_reward and not self.normalize:
            raise ValueError("normalize_reward needs normalize=True (both are VecNormalize settings), got normalize=False")
        if self.her and self.algo.upper() not in OFF_POLICY:
            raise ValueError(
                f"her=True needs an off-policy algorithm with a replay buffer (one of {OFF_POLICY}), got {self.algo!r}"
            )
        if self.critic_warmup < 0 or (self.critic_warmup and self.algo.upper() not in OFF_POLICY):
            raise ValueError(
                f"critic_warmup must be 0 or, for an off-policy algorithm with an actor and a critic ({OFF_POLICY}), "
                f"a positive step count; got {self.critic_warmup} with algo={self.algo!r}"
            )
        if not -1.0 < self.flip_up_z < 1.0:
            raise ValueError(f"flip_up_z must lie in (-1, 1) (the z of a unit axis), got {self.flip_up_z}")
        if not (math.isfinite(self.tilt_penalty) and self.tilt_penalty >= 0.0):
            raise ValueError(f"tilt_penalty must be a finite number >= 0 (0: off), got {self.tilt_penalty}")
        if self.her and "replay_buffer_class" in self.algo_kwargs:
            given = self.algo_kwargs["replay_buffer_class"]
            raise ValueError(f"her=True sets the replay buffer itself, got algo_kwargs['replay_buffer_class']={given!r}")


@dataclass(frozen=True)
class TrainingHooks:
    """What another trainer built on :func:`~residual_mppi_gym.pipelines.train_prior.train_prior` changes.

    The RL baselines (:mod:`~residual_mppi_gym.pipelines.train_rl_baseline`) set them.

    Attributes:
        wrap_env: Wraps each training env (SB3's ``make_vec_env(wrapper_class=...)``, outside its
            ``Monitor``) and the evaluation env: a new reward or action space.
        prepare_model: Called on a freshly built model (not on one resumed from a checkpoint),
            e.g. to initialise its networks.
        callbacks: SB3 callbacks run beside the checkpointing one (fresh ones for each call).
        manifest: Entries added to the manifest.
    """

    wrap_env: Callable[[gym.Env], gym.Env] | None = None
    prepare_model: Callable[[Any], None] | None = None
    callbacks: Sequence[Any] = ()
    manifest: Mapping[str, Any] = field(default_factory=dict)


def algo_discount(cls: type[BaseAlgorithm], config: PriorTrainingConfig) -> float:
    """The discount the algorithm will use (``VecNormalize``'s reward scaling tracks that return)."""
    import inspect

    default = inspect.signature(cls.__init__).parameters["gamma"].default
    return float(config.algo_kwargs.get("gamma", default))


def policy_and_kwargs(cls: type[BaseAlgorithm], config: PriorTrainingConfig, venv: Any) -> tuple[str, dict[str, Any]]:
    """The SB3 policy name for the env's observations and the algorithm's keyword arguments (HER's added).

    Raises:
        ValueError: ``her`` on an env whose observations are not a goal-conditioned ``Dict``.
    """
    space = venv.observation_space
    policy = "MultiInputPolicy" if isinstance(space, gym.spaces.Dict) else "MlpPolicy"
    kwargs = copy.deepcopy(dict(config.algo_kwargs))  # SB3 edits policy_kwargs in place (adds use_sde): not the config's
    if not config.her:
        return policy, kwargs
    if not isinstance(space, gym.spaces.Dict) or not set(GOAL_KEYS) <= set(space.spaces):
        got = sorted(space.spaces) if isinstance(space, gym.spaces.Dict) else type(space).__name__
        raise ValueError(f"her=True needs a goal-conditioned Dict observation space with keys {list(GOAL_KEYS)}, got {got}")
    from stable_baselines3 import HerReplayBuffer

    kwargs["replay_buffer_class"] = HerReplayBuffer
    kwargs["replay_buffer_kwargs"] = {**HER_KWARGS, **kwargs.get("replay_buffer_kwargs", {})}
    if "learning_starts" not in kwargs:  # HER samples finished episodes only: wait for the first
        import inspect

        default = int(inspect.signature(cls.__init__).parameters["learning_starts"].default)
        limit = venv.get_attr("spec", [0])[0].max_episode_steps or 0
        kwargs["learning_starts"] = max(default, int(limit) * config.n_envs)
    return policy, kwargs


def env_factory(config: PriorTrainingConfig) -> str | Callable[..., gym.Env]:
    """What ``make_vec_env`` builds each training env from: the id, or with a flip or tilt option a factory.

    The flip and tilt wrappers go inside SB3's ``Monitor``, so an episode the flip ends is one
    the episode statistics count and the returns they log are the penalised training reward.
    """
    if not config.terminate_on_flip and not config.tilt_penalty:
        return config.env_id

    def make(**kwargs: Any) -> gym.Env:
        from residual_mppi_gym.wrappers.termination import FlipTermination
        from residual_mppi_gym.wrappers.tilt import TiltPenalty

        env = gym.make(config.env_id, **kwargs)
        if config.terminate_on_flip:
            env = FlipTermination(env, min_up_z=config.flip_up_z)
        if config.tilt_penalty:
            env = TiltPenalty(env, weight=config.tilt_penalty)
        return env

    return make
