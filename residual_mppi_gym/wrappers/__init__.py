"""Gymnasium wrappers: customize at execution time, score the full task."""

from residual_mppi_gym.wrappers.addon import AddonRewardWrapper
from residual_mppi_gym.wrappers.collect import ExplorationNoiseCollector, collect
from residual_mppi_gym.wrappers.finetune import OnlineDynamicsFinetuner
from residual_mppi_gym.wrappers.plan_logger import PlanLogCallback, PlanLogger
from residual_mppi_gym.wrappers.residual_mppi import ResidualMPPIWrapper
from residual_mppi_gym.wrappers.termination import FlipTermination
from residual_mppi_gym.wrappers.tilt import TiltPenalty

__all__ = [
    "AddonRewardWrapper",
    "ExplorationNoiseCollector",
    "FlipTermination",
    "OnlineDynamicsFinetuner",
    "PlanLogCallback",
    "PlanLogger",
    "ResidualMPPIWrapper",
    "TiltPenalty",
    "collect",
]
