"""Add-on and basic rewards as batched torch callables."""

from residual_mppi_gym.rewards.base import WeightedSum, transition_reward

__all__ = ["WeightedSum", "transition_reward"]
