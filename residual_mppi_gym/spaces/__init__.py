"""Dict observation spaces: the codec between goal-conditioned dicts and the planner's flat tensors."""

from residual_mppi_gym.spaces.codec import (
    DEFAULT_STATIC_KEYS,
    DictObservationReward,
    ObservationCodec,
    check_stored_observations,
    observation_codec,
)

__all__ = [
    "DEFAULT_STATIC_KEYS",
    "DictObservationReward",
    "ObservationCodec",
    "check_stored_observations",
    "observation_codec",
]
