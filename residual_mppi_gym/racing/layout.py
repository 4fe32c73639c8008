"""Column layout of the racetrack observation, shared by the env, the map and the rewards.

The observation is the car's *dynamic state* (what a learned model predicts) followed by
*map features* (what the known track computes from that state), as in the paper's split
state space (Appendix E, "Splitting State Space"):

=====  ==================  =====================================================================
col    name                meaning
=====  ==================  =====================================================================
0      ``x``               world position [m]
1      ``y``               world position [m]
2      ``cos_heading``     cos of the car's heading (world frame)
3      ``sin_heading``     sin of the car's heading
4      ``speed``           longitudinal speed [m/s] (negative when reversing)
5      ``lateral_speed``   body-frame lateral speed [m/s] (kinematic model: ``v·sin β``)
6      ``yaw_rate``        [rad/s] (kinematic model: ``v·sin β / (L/2)``)
7      ``prev_throttle``   last action's throttle in [-1, 1] (0 after reset)
8      ``prev_steering``   last action's steering in [-1, 1] (0 after reset)
9      ``d_center``        signed distance from the track centre line [m], + to the left
                           of the driving direction (highway-env's lateral sign)
10     ``half_width``      track half-width at the car's station [m] (``d_map``)
11     ``sin_heading_err`` sin(heading − track heading)
12     ``cos_heading_err`` cos(heading − track heading)
13     ``curvature``       track curvature at the car's station [1/m], + turning left
14-18  ``turn_ahead_*``     track heading change from the car's station to 10, 20, 30, 45, 60 m
                           ahead along the centre line [rad]
19     ``opponent_gap``    (``opponent=True`` only) opponent's station minus the car's, wrapped
                           to [−L/2, L/2) [m]
20     ``opponent_d_center`` (``opponent=True`` only) the opponent's ``d_center`` [m]
21     ``opponent_speed``  (``opponent=True`` only) the opponent's speed [m/s]
=====  ==================  =====================================================================

The car is *off course* when ``|d_center| > half_width`` (its centre leaves the tarmac).
"Left" and "+ turning left" are in the world frame (x right, y up, headings counter-clockwise),
highway-env's own convention; its renderer draws y downwards, so on screen they are mirrored.
"""

from __future__ import annotations

#: Names of the dynamic-state columns (``Track.observe`` input, ``RacetrackEnv.car_state`` output).
STATE_COLUMNS: tuple[str, ...] = (
    "x",
    "y",
    "cos_heading",
    "sin_heading",
    "speed",
    "lateral_speed",
    "yaw_rate",
    "prev_throttle",
    "prev_steering",
)
#: Distances ahead [m] of the ``turn_ahead_*`` features.
LOOKAHEAD: tuple[float, ...] = (10.0, 20.0, 30.0, 45.0, 60.0)
#: Names of the map-feature columns (``Track.features`` output).
FEATURE_COLUMNS: tuple[str, ...] = (
    "d_center",
    "half_width",
    "sin_heading_err",
    "cos_heading_err",
    "curvature",
    *(f"turn_ahead_{int(d)}" for d in LOOKAHEAD),
)
#: All observation columns, in order (without an opponent).
OBS_COLUMNS: tuple[str, ...] = STATE_COLUMNS + FEATURE_COLUMNS
#: Columns appended when the env has an opponent.
OPPONENT_COLUMNS: tuple[str, ...] = ("opponent_gap", "opponent_d_center", "opponent_speed")

STATE_DIM = len(STATE_COLUMNS)
FEATURE_DIM = len(FEATURE_COLUMNS)
OBS_DIM = len(OBS_COLUMNS)

X, Y, COS_HEADING, SIN_HEADING, SPEED, LATERAL_SPEED, YAW_RATE, PREV_THROTTLE, PREV_STEERING = range(STATE_DIM)
#: Observation column of the signed distance from the track centre.
D_CENTER = OBS_COLUMNS.index("d_center")
#: Observation column of the track half-width ``d_map``.
HALF_WIDTH = OBS_COLUMNS.index("half_width")
