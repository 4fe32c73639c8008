"""Gymnasium envs of this package, registered on import.

``gym.make("residual_mppi_gym.envs:Racetrack-v0", **kwargs)`` imports this module and builds
:class:`~residual_mppi_gym.racing.env.RacetrackEnv` (kwargs: the fields of
:class:`~residual_mppi_gym.racing.config.RacetrackConfig`). ``max_episode_steps`` is
1,000 policy steps (200 s at the default 5 Hz); pass ``max_episode_steps=`` to ``gym.make``
to change it, e.g. when raising ``policy_frequency``.
"""

from gymnasium.envs.registration import register, registry

RACETRACK_ID = "Racetrack-v0"

if RACETRACK_ID not in registry:
    register(
        id=RACETRACK_ID,
        entry_point="residual_mppi_gym.racing.env:RacetrackEnv",
        max_episode_steps=1000,
    )

__all__ = ["RACETRACK_ID"]
