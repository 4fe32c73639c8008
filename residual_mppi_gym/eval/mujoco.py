"""The MuJoCo tasks' report hooks: the paper's Table 1 rows and its visualisation figure's trace.

For :mod:`residual_mppi_gym.tasks.mujoco`'s ``halfcheetah``, ``hopper``, ``swimmer``, ``ant``
and ``halfcheetah-bc`` (the paper's IL table, a GAIL prior there; no critic: no valued row),
in the form of :class:`~residual_mppi_gym.eval.hooks.TaskReport`.

Example:
    >>> REPORTS["hopper"].trace.y, REPORTS["hopper"].paper["residual"]["metric"]
    ('z', (1.38, 0.01))
"""

from __future__ import annotations

import functools
from typing import Any

from residual_mppi_gym.eval.hooks import TaskReport, Trace
from residual_mppi_gym.tasks.mujoco import FIRST_ROTOR, HIND_LEG, HOPPER_ANGLE, HOPPER_Z
from residual_mppi_gym.wrappers.termination import quaternion_up_z


def _angle_trace(index: int, key: str) -> Any:
    return functools.partial(_angle_values, index=index, key=key)


def _angle_values(next_obs: Any, info: dict[str, Any], *, index: int, key: str) -> dict[str, float]:
    return {key: float(next_obs[index])}


def _hopper_values(next_obs: Any, info: dict[str, Any]) -> dict[str, float]:
    """The torso's x, height and pitch (``angle``: a fall by angle is ``|angle| > 0.2`` at its last step)."""
    return {"x": float(info["x_position"]), "z": float(next_obs[HOPPER_Z]), "angle": float(next_obs[HOPPER_ANGLE])}


#: Ant-v5 obs indices of the torso quaternion's x and y (``obs[1:5] = qpos[3:7] = (w, x, y, z)``).
ANT_QUAT_XY = (2, 3)


def ant_up_z(obs: Any) -> float:
    """The torso's up axis, world z component, from an Ant-v5 observation ``(27,)``: 1 upright, < 0 on its back.

    What :func:`~residual_mppi_gym.wrappers.termination.root_up_z` reads from the simulator's ``qpos``.
    """
    return quaternion_up_z(float(obs[ANT_QUAT_XY[0]]), float(obs[ANT_QUAT_XY[1]]))


def _ant_values(next_obs: Any, info: dict[str, Any]) -> dict[str, float]:
    """The torso's x, y and up axis (``up_z``: a flip is ``up_z < 0`` at some step of the episode file)."""
    return {"x": float(info["x_position"]), "y": float(info["y_position"]), "up_z": ant_up_z(next_obs)}


def _row(total: tuple, basic: tuple, metric: tuple, addon: tuple) -> dict[str, tuple[float, float]]:
    return {"total": total, "basic": basic, "metric": metric, "addon": addon}


HALFCHEETAH_TRACE = Trace("step", "hind_leg_angle", "step", "hind-leg angle (rad)", _angle_trace(HIND_LEG, "hind_leg_angle"))

#: The paper's Table 1, by task and method key (mean, std over 500 episodes), its RL rows included
#: (Residual-SAC at 200K and 4M steps, Fulltask-SAC).
PAPER_TABLE1: dict[str, dict[str, dict[str, tuple[float, float]]]] = {
    "halfcheetah": {
        "prior": _row((1000.7, 88.8), (2449.8, 52.3), (0.14, 0.00), (-1449.1, 45.3)),
        "greedy": _row((1939.9, 134.7), (2180.9, 87.3), (0.02, 0.01), (-241.0, 50.3)),
        "full": _row((-3595.1, 322.7), (-1167.3, 144.0), (0.24, 0.03), (-2427.7, 320.3)),
        "guided": _row((1849.6, 151.0), (2154.6, 95.7), (0.03, 0.01), (-305.0, 58.7)),
        "valued": _row((1760.7, 478.8), (2201.8, 258.3), (0.04, 0.02), (-441.0, 222.5)),
        "residual": _row((1936.2, 109.3), (2178.6, 71.9), (0.02, 0.00), (-242.3, 40.5)),
        # The paper prints the add-on as +720.4: a sign typo (an |θ| penalty is never positive; total = basic − 720.4).
        "residual_sac_200k": _row((-265.0, 919.0), (455.4, 678.6), (0.07, 0.03), (-720.4, 251.8)),
        "residual_sac_4m": _row((2184.5, 29.7), (2233.7, 29.3), (0.00, 0.00), (-49.2, 1.7)),
        "fulltask_sac": _row((2149.9, 28.6), (2214.5, 27.2), (0.01, 0.00), (-64.5, 2.4)),
    },
    "hopper": {
        "prior": _row((7252.7, 49.2), (3574.5, 9.7), (1.37, 0.00), (3678.2, 48.3)),
        "greedy": _row((7367.0, 199.4), (3553.0, 58.4), (1.38, 0.01), (3814.0, 156.8)),
        "full": _row((20.5, 3.0), (3.6, 0.7), (1.24, 0.00), (16.9, 2.4)),
        "guided": _row((6121.3, 1590.1), (3067.8, 679.0), (1.35, 0.03), (3053.4, 917.7)),
        "valued": _row((7243.9, 75.7), (3562.7, 14.5), (1.37, 0.01), (3681.2, 74.6)),
        "residual": _row((7363.0, 254.9), (3547.6, 78.0), (1.38, 0.01), (3815.4, 186.4)),
        "residual_sac_200k": _row((3543.1, 478.9), (1019.8, 94.3), (1.27, 0.01), (2523.2, 405.5)),
        "residual_sac_4m": _row((7682.5, 178.2), (2310.4, 106.8), (1.54, 0.01), (5372.0, 75.8)),
        "fulltask_sac": _row((7825.3, 36.9), (2934.5, 27.6), (1.49, 0.00), (4890.8, 39.6)),
    },
    "swimmer": {
        "prior": _row((-245.2, 5.6), (345.8, 3.2), (0.59, 0.01), (-591.0, 5.8)),
        "greedy": _row((-58.9, 5.4), (275.8, 3.1), (0.33, 0.01), (-334.7, 7.4)),
        "full": _row((-1686.6, 106.7), (14.1, 6.3), (1.70, 0.11), (-1700.7, 106.2)),
        "guided": _row((-149.0, 5.6), (292.9, 3.8), (0.44, 0.01), (-441.9, 7.2)),
        "valued": _row((-205.8, 6.3), (335.1, 1.6), (0.54, 0.01), (-540.9, 6.3)),
        "residual": _row((-60.0, 5.2), (275.8, 3.4), (0.34, 0.01), (-335.9, 7.6)),
        # As printed; basic + add-on is −219.0, not the printed total −209.0 (which one is off is unknown).
        "residual_sac_200k": _row((-209.0, 67.6), (2.1, 15.5), (0.21, 0.07), (-221.1, 72.7)),
        "residual_sac_4m": _row((-10.5, 24.1), (-1.5, 16.9), (0.01, 0.02), (-9.0, 16.6)),
        "fulltask_sac": _row((-4.2, 17.1), (2.1, 17.6), (0.01, 0.00), (-6.3, 3.0)),
    },
    "ant": {
        "prior": _row((6333.7, 753.9), (6177.1, 703.7), (0.16, 0.22), (156.6, 200.5)),
        "greedy": _row((6104.2, 1532.0), (5092.8, 1305.2), (1.01, 0.27), (1011.3, 277.7)),
        "full": _row((-2767.7, 154.0), (-2764.4, 114.2), (-0.00, 0.11), (-3.3, 108.0)),
        "guided": _row((5160.9, 1963.0), (4999.8, 1887.9), (0.16, 0.22), (161.2, 217.7)),
        "valued": _row((6437.0, 1021.9), (6230.7, 959.0), (0.21, 0.20), (206.3, 196.3)),
        "residual": _row((6846.7, 647.8), (5984.8, 541.5), (0.86, 0.19), (861.8, 189.8)),
        "residual_sac_200k": _row((-1175.5, 157.3), (-1178.3, 156.4), (0.00, 0.00), (2.7, 3.9)),
        "residual_sac_4m": _row((6962.9, 342.9), (5710.2, 252.0), (1.25, 0.13), (1252.7, 127.3)),
        "fulltask_sac": _row((7408.6, 312.0), (3100.3, 184.4), (4.31, 0.21), (4308.3, 209.2)),
    },
}

#: The paper's IL table (HalfCheetah customizing a GAIL prior; here a behaviour clone, ``halfcheetah-bc``).
IL_TABLE: dict[str, dict[str, tuple[float, float]]] = {
    "prior": _row((-971.3, 689.1), (2288.9, 725.5), (0.33, 0.01), (-3260.3, 93.5)),
    "greedy": _row((-408.5, 247.4), (2397.9, 285.3), (0.28, 0.01), (-2806.4, 141.3)),
    "full": _row((-3569.7, 353.9), (-1164.4, 152.0), (0.24, 0.03), (-2415.2, 341.3)),
    "guided": _row((-620.3, 217.6), (2236.3, 219.2), (0.29, 0.01), (-2856.6, 93.6)),
    "valued": _row((-643.7, 224.3), (2231.7, 202.9), (0.29, 0.01), (-2875.5, 79.9)),
    "residual": _row((-415.2, 265.5), (2383.7, 303.6), (0.28, 0.01), (-2798.9, 145.1)),
}

REPORTS: dict[str, TaskReport] = {
    "halfcheetah": TaskReport(trace=HALFCHEETAH_TRACE, paper=PAPER_TABLE1["halfcheetah"]),
    "hopper": TaskReport(trace=Trace("x", "z", "x (m)", "z (m)", _hopper_values), paper=PAPER_TABLE1["hopper"]),
    "swimmer": TaskReport(
        trace=Trace("step", "rotor_angle", "step", "first rotor angle (rad)", _angle_trace(FIRST_ROTOR, "rotor_angle")),
        paper=PAPER_TABLE1["swimmer"],
    ),
    "ant": TaskReport(trace=Trace("x", "y", "x (m)", "y (m)", _ant_values), paper=PAPER_TABLE1["ant"]),
    "halfcheetah-bc": TaskReport(trace=HALFCHEETAH_TRACE, paper=IL_TABLE),
}
