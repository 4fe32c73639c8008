"""Customize the shipped Pendulum SAC prior to save torque: the prior alone vs the prior under the env wrapper.

python examples/pendulum_customize.py

The README's planning row on the pendulum task (Pendulum-v1, the add-on −2·u², the exact model), five full
episodes each. The prior is run by calling it; the planner is measured through ResidualMPPIWrapper, which
calls the prior itself (the SB3-style alternative, ResidualMPPIPolicy, plugs into evaluate_policy instead).
"""

import numpy as np

from residual_mppi_gym import AddonRewardWrapper, MPPIConfig, ResidualMPPIWrapper
from residual_mppi_gym.eval.episodes import run_episode
from residual_mppi_gym.tasks import get_task

task = get_task("pendulum")
model = task.load_prior()
config = MPPIConfig(horizon=10, samples=256, noise_std=0.5, temperature=1.0, prior_weight=0.5)  # the README's row
SEEDS = range(5)


def prior_episode(seed: int) -> tuple[float, float, float]:
    """The prior alone: (basic return, add-on return, ms per step)."""
    env = AddonRewardWrapper(task.make_env(), task.addon_reward)  # reports the add-on of each step
    result = run_episode(env, lambda obs: model.predict(obs, deterministic=True)[0], task.addon_reward, seed=seed)
    return result.basic, result.addon, 0.0


def planner_episode(seed: int) -> tuple[float, float, float]:
    """The prior under Residual-MPPI: (basic return, add-on return, ms per step)."""
    env = ResidualMPPIWrapper(task.make_env(), model, task.addon_reward, task.dynamics(), config=config)
    result = run_episode(env, None, task.addon_reward, seed=seed)  # None: the wrapper plans (step(None))
    return result.basic, result.addon, result.planning_ms


if __name__ == "__main__":
    print(f"pendulum, seeds {list(SEEDS)}, full episodes; returns as mean ± std over episodes")
    for name, run in (("prior", prior_episode), ("residual-mppi", planner_episode)):
        results = np.array([run(seed) for seed in SEEDS])
        (basic, addon, ms), (basic_sd, addon_sd, _) = results.mean(axis=0), results.std(axis=0)
        print(f"{name:>14}: basic {basic:7.1f} ± {basic_sd:5.1f}   add-on {addon:7.1f} ± {addon_sd:5.1f}   {ms:5.1f} ms/step")
