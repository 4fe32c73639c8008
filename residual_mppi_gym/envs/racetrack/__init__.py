"""A racing task on highway-env's racetrack: env, known map, observation layout, lap metrics.

``layout`` is imported eagerly (it is tiny and rewards read its column indices); the rest loads
highway-env on first use.
"""

from __future__ import annotations

import importlib
from typing import Any

from residual_mppi_gym.envs.racetrack import layout

_LAZY = {
    "RacetrackConfig": "residual_mppi_gym.envs.racetrack.config",
    "RacetrackEnv": "residual_mppi_gym.envs.racetrack.env",
    "Track": "residual_mppi_gym.envs.racetrack.track",
    "get_track": "residual_mppi_gym.envs.racetrack.env",
    "LapStats": "residual_mppi_gym.envs.racetrack.metrics",
    "lap_stats": "residual_mppi_gym.envs.racetrack.metrics",
}

__all__ = ["LapStats", "RacetrackConfig", "RacetrackEnv", "Track", "get_track", "lap_stats", "layout"]


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
