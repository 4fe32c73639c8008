"""The racing case study in one package: the paper's GTS task (Sec. 5, Appendix E) on highway-env's racetrack.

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
``build_split``    the builder of the shipped ``racetrack_split`` model (pipelines layer)
``report``         the task's report hooks: trace, Table 2, per-lap metrics, figures (eval layer)
=================  ===========================================================================

The task preset that puts these together, ``get_task("racetrack")``, is
:mod:`residual_mppi_gym.tasks.racetrack`, beside the other presets: ``tasks/__init__`` builds
its table of every task when imported, so a preset outside the package would import the
package back mid-import.

Each module sits in the layer its role gives it (``docs/architecture.md``): the env, map, model,
rewards and split-state model are core code, so this package's own names are only those
(``layout`` eagerly, it is tiny; the rest load highway-env on first use). Import the builder
and the report from their modules.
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
