"""Each preset's add-on and basic reward against its env's own reward: the margin of ``rewards.roles``' threshold.

Over the prior's first 200 steps of seeds 0 and 1 (its mode), Pearson's correlation of the add-on with the env's
reward, and of the basic reward with it, as :class:`residual_mppi_gym.rewards.roles.RewardRoles` measures them:

    python results/own_env/reward_roles.py > results/own_env/reward_roles.md
"""

from __future__ import annotations

import torch

from residual_mppi_gym.rewards.roles import ADDON_FOLLOWS, RewardRoles
from residual_mppi_gym.tasks import TASKS
from residual_mppi_gym.tuning.objective import make_problem

STEPS = 200


def main() -> None:
    """Print one table row per preset and seed."""
    torch.set_num_threads(1)
    print(f"| task | seed | steps | corr(add-on, env reward) | corr(basic, env reward) | flagged (≥ {ADDON_FOLLOWS}) |")
    print("|---|---|---|---|---|---|")
    for name, task in TASKS.items():
        problem, _ = make_problem(task, episode_steps=STEPS)
        for seed in (0, 1):
            roles = RewardRoles(steps=STEPS)
            problem.collect_reward_roles(seed, roles)
            addon, basic = roles.correlations()
            flagged = "yes" if roles.advice(name) is not None else "no"
            print(f"| {name} | {seed} | {roles.collected} | {addon:+.3f} | {basic:+.3f} | {flagged} |", flush=True)


if __name__ == "__main__":
    main()
