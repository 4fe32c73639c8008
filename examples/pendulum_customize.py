"""Customize the shipped Pendulum SAC prior to save torque, and score it with SB3's evaluate_policy.

python examples/pendulum_customize.py
"""

from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.monitor import Monitor

from residual_mppi_gym import AddonRewardWrapper, ResidualMPPIWrapper
from residual_mppi_gym.tasks import get_task

task = get_task("pendulum")
model = task.load_prior()

for name in ("prior", "residual-mppi"):
    env = AddonRewardWrapper(task.make_env(), task.addon_reward, weight=task.basic_weight)  # reward = ω·r + r_R
    if name == "residual-mppi":
        env = ResidualMPPIWrapper(env, model, task.addon_reward, task.dynamics(), config=task.config)
    mean, std = evaluate_policy(model, Monitor(env), n_eval_episodes=5)
    print(f"{name:>14}: total reward {mean:.1f} ± {std:.1f}")
