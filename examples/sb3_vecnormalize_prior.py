"""An SB3 PPO trained the usual way (VecNormalize, gSDE) used as a prior straight away: its statistics come along.

Trains PPO on Pendulum-v1 with RL Zoo's hyperparameters (gSDE, ``use_sde=True``) under
``VecNormalize``, then scores the prior alone (its deterministic action, seeds 0-4):

* as the package reads it — ``as_prior(model)`` normalizes with the frozen statistics of the
  ``VecNormalize`` that ``model.get_env()`` holds;
* as a loader that drops the statistics would — the model's own ``predict`` on raw observations;

and, with ``--customize``, one Residual-MPPI episode (``ResidualMPPIWrapper(env, prior=model, ...)``,
a torque penalty) of each. Usage::

    python examples/sb3_vecnormalize_prior.py [--steps 100000] [--customize]

Measured on the 2-core AMD EPYC (shared, load ~7; training took 1,097 s), ``--customize``:
the prior alone scores −250 with its statistics (seeds 0-4: −270, −1, −130, −385, −462) and −1401
on raw observations (−1407, −1170, −1447, −1482, −1500); the issue's figures, from another PPO,
were −209 and −1187. The Residual-MPPI episode (default ``MPPIConfig()``, seed 0) scored −808.
"""

from __future__ import annotations

import argparse
import time

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import VecNormalize

from residual_mppi_gym import MPPIConfig, ResidualMPPIWrapper
from residual_mppi_gym.dynamics import PendulumDynamics
from residual_mppi_gym.eval.episodes import run_episode
from residual_mppi_gym.priors import as_prior
from residual_mppi_gym.rewards.pendulum import torque_penalty


def train(steps: int, seed: int = 0) -> PPO:
    """PPO with RL Zoo's Pendulum-v1 hyperparameters (gSDE), observations and rewards under VecNormalize."""
    venv = VecNormalize(make_vec_env("Pendulum-v1", n_envs=4, seed=seed), gamma=0.9)
    model = PPO(
        "MlpPolicy", venv, n_steps=1024, gae_lambda=0.95, gamma=0.9, n_epochs=10, ent_coef=0.0,
        learning_rate=1e-3, clip_range=0.2, use_sde=True, sde_sample_freq=4, seed=seed, device="cpu",
    )  # fmt: skip
    return model.learn(steps)


def episode_return(act, seed: int) -> float:
    """One Pendulum-v1 episode (200 steps) of ``act(obs) -> action``: its return."""
    return run_episode(gym.make("Pendulum-v1"), act, torque_penalty(), seed=seed).basic


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=100_000)
    parser.add_argument("--customize", action="store_true", help="also one Residual-MPPI episode, with and without")
    args = parser.parse_args()
    start = time.perf_counter()
    model = train(args.steps)
    print(f"trained {args.steps} steps in {time.perf_counter() - start:.0f} s")
    prior = as_prior(model)
    print(repr(prior))

    def with_statistics(obs: np.ndarray) -> np.ndarray:
        return prior.mode(torch.as_tensor(obs, dtype=torch.float32)[None])[0].numpy()

    def without_statistics(obs: np.ndarray) -> np.ndarray:
        return model.predict(obs, deterministic=True)[0]

    for name, act in (("with its statistics", with_statistics), ("raw observations", without_statistics)):
        returns = [episode_return(act, seed) for seed in range(5)]
        print(f"prior alone, {name}: {np.mean(returns):.0f} (seeds 0-4: {', '.join(f'{r:.0f}' for r in returns)})")
    if args.customize:
        env = ResidualMPPIWrapper(gym.make("Pendulum-v1"), model, torque_penalty(), PendulumDynamics(), config=MPPIConfig())
        total = run_episode(env, None, torque_penalty(), seed=0).basic  # None: the wrapper plans each action itself
        print(f"Residual-MPPI (torque penalty), seed 0, basic return: {total:.0f}")


if __name__ == "__main__":
    main()
