"""The racing case study's problem code: the paper's GTS task (Sec. 5, Appendix E) on highway-env's racetrack.

=================  ===========================================================================
``layout``         the observation's columns (19: the car's state, the known map's features)
``config``         :class:`RacetrackConfig`, the env's settings; the known tracks
``track``          :class:`Track`, the known map: projection, features, stations
``vehicles``       the kinematic and dynamical cars, the opponent
``env``            :class:`RacetrackEnv` (``gym.make("residual_mppi_gym.envs:Racetrack-v0")``)
``model``          :class:`~residual_mppi_gym.racing.model.KinematicCarModel`, the exact simulator
``metrics``        :func:`lap_stats`: lap times and off-course steps from step infos
``rewards``        the off-course add-on and the env's progress reward, batched torch
``split``          :class:`~residual_mppi_gym.racing.split.SplitStateDynamics`, the learned model
=================  ===========================================================================

What builds on it sits in the folder of its layer (``docs/architecture.md``: no folder imports one
above it): the env's registration in :mod:`residual_mppi_gym.envs` (the env id names that module),
the task preset ``get_task("racetrack")`` in :mod:`residual_mppi_gym.tasks.racetrack`, the
shipped split-state model's builder in :mod:`residual_mppi_gym.pipelines.build_split`, and the
task's report hooks (trace, Table 2, per-lap metrics, figures) in
:mod:`residual_mppi_gym.eval.racetrack`. Nothing here imports them. The split-state model's
file format is read through :func:`residual_mppi_gym.trust.model_class`'s open table
(``split`` registers its class there), so the core's model-file reader does not import this package.

This package's own names load lazily (``layout`` eagerly, it is tiny; the rest load highway-env on
first use).
"""

from __future__ import annotations

import importlib
from typing import Any

from residual_mppi_gym.racing import layout

_LAZY = {
    "RacetrackConfig": "residual_mppi_gym.racing.config",
    "RacetrackEnv": "residual_mppi_gym.racing.env",
    "Track": "residual_mppi_gym.racing.track",
    "get_track": "residual_mppi_gym.racing.env",
    "LapStats": "residual_mppi_gym.racing.metrics",
    "lap_stats": "residual_mppi_gym.racing.metrics",
}

__all__ = ["LapStats", "RacetrackConfig", "RacetrackEnv", "Track", "get_track", "lap_stats", "layout"]


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
