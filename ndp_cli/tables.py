"""Column names of the canonical tables: the one place they are defined.

Flight table: one row per sample of one vehicle, world ENU, body FLU,
``q`` body to world (Hamilton ``[w, x, y, z]``). Label table: one row per
sample of an ordered (ego, neighbour) pair.
"""

from __future__ import annotations

FLIGHT_TABLE_SCHEMA_VERSION = 1
LABEL_TABLE_SCHEMA_VERSION = 1

POSITION = ("px_m", "py_m", "pz_m")
VELOCITY = ("vx_mps", "vy_mps", "vz_mps")
QUATERNION = ("qw", "qx", "qy", "qz")
BODY_RATE = ("wx_radps", "wy_radps", "wz_radps")
ROTOR_SPEED = ("rotor1_krpm", "rotor2_krpm", "rotor3_krpm", "rotor4_krpm")  # ESC index order
ROTOR_THRUST = ("rotor1_thrust_n", "rotor2_thrust_n", "rotor3_thrust_n", "rotor4_thrust_n")  # ESC index order
# The motor command per rotor as logged, normalized to [0, 1] (a PWM duty cycle, PX4's actuator_motors), ESC order.
ROTOR_COMMAND = ("rotor1_cmd", "rotor2_cmd", "rotor3_cmd", "rotor4_cmd")
SPECIFIC_FORCE = ("ax_mps2", "ay_mps2", "az_mps2")  # IMU specific force, body FLU
BATTERY = ("vbat_v",)
# The autopilot's command as logged: normalized collective thrust in [0, 1] and body rates (FLU, rad/s).
SETPOINT = ("cmd_thrust", "cmd_wx_radps", "cmd_wy_radps", "cmd_wz_radps")
FLIGHT = "flight"  # flight index within a dataset of several flights (absent: one flight, index 0)

FLIGHT_KEYS = ("vehicle", "segment", "t_s")
FLIGHT_REQUIRED = FLIGHT_KEYS + POSITION + VELOCITY + QUATERNION + BODY_RATE
FLIGHT_OPTIONAL = ROTOR_SPEED + ROTOR_THRUST + SPECIFIC_FORCE + BATTERY + SETPOINT + ROTOR_COMMAND
FLIGHT_COLUMNS = FLIGHT_REQUIRED + FLIGHT_OPTIONAL

REL_POSITION = ("dpx_m", "dpy_m", "dpz_m")  # neighbour - ego, world ENU
REL_VELOCITY = ("dvx_mps", "dvy_mps", "dvz_mps")  # neighbour - ego, world ENU
DISTURBANCE_FORCE = ("fdx_n", "fdy_n", "fdz_n")  # on the ego vehicle, world ENU
LABEL_FEATURES = REL_POSITION + REL_VELOCITY  # the paper's network inputs
# The network's input sets: the paper's (neighbour - ego position and velocity) and "air", which adds the ego's
# own velocity (world ENU, m/s), so the neighbour's velocity relative to still air (v_own + dv) is an input too, and
# "wake", the same columns as "air" that the network sees as the paper's six with the horizontal dp moved to where
# the neighbour was when its wake left it (ndp_cli.model.wake)
INPUT_SETS = {"paper": LABEL_FEATURES, "air": LABEL_FEATURES + VELOCITY, "wake": LABEL_FEATURES + VELOCITY}
OWN_VELOCITY_INPUT_SETS = ("air", "wake")  # the input sets whose raw inputs hold the ego's velocity
LABEL_TARGETS = DISTURBANCE_FORCE
LABEL_COLUMNS = ("t_s", "vehicle", "neighbor") + LABEL_FEATURES + LABEL_TARGETS + ("split",)  # a pair table
LABEL_EGO_STATE = POSITION + VELOCITY  # the ego's own position and velocity, world ENU
# Besides LABEL_COLUMNS a label table may hold the flight index and the ego's state. A single-vehicle label
# table (no neighbour in any flight) holds no pair features: t_s, vehicle, the ego state, the targets, split.
# The label's quality: whether a motor was at a command limit (kept with motor_limits = "keep") and its
# uncertainty (N, 1 sigma; ndp_cli.labels.uncertainty).
LABEL_QUALITY = ("at_motor_limit", "fd_sigma_n")
LABEL_OPTIONAL = (FLIGHT,) + LABEL_EGO_STATE + LABEL_QUALITY
LABEL_SINGLE_COLUMNS = ("t_s", "vehicle") + LABEL_EGO_STATE + LABEL_TARGETS + ("split",) + LABEL_QUALITY

# Tracking table written by `ndp fly` per round (one row per control step per vehicle) and read by
# `ndp report`: flown position against the reference, in world ENU.
TRACKING_TABLE_SCHEMA_VERSION = 1
REF_POSITION = ("ref_px_m", "ref_py_m", "ref_pz_m")
TRACKING_COLUMNS = (
    ("vehicle", "t_s")
    + POSITION
    + REF_POSITION
    + ("in_downwash_zone", "solve_time_us", "deadline_missed", "solver_status")
)
# Besides TRACKING_COLUMNS `ndp fly` writes, per control step, the disturbance force the NMPC was given at node 0
# (world ENU, N) and the online estimates of nmpc-observer and ndp-nmpc-adaptive (NaN where a controller has none;
# their definitions: ndp_cli.fly.estimation.ESTIMATE_FIELDS).
DISTURBANCE_GIVEN = ("fd_x_n", "fd_y_n", "fd_z_n")
TRACKING_ESTIMATE_COLUMNS = DISTURBANCE_GIVEN + (
    "fd_net_x_n", "fd_net_y_n", "fd_net_z_n",
    "fd_meas_x_n", "fd_meas_y_n", "fd_meas_z_n",
    "adapt_gain_x", "adapt_gain_y", "adapt_gain_z",
    "adapt_offset_x_n", "adapt_offset_y_n", "adapt_offset_z_n",
    "adapt_drag_x_nspm", "adapt_drag_y_nspm", "adapt_drag_z_nspm",
    "adapt_state", "adapt_fallbacks",
)
