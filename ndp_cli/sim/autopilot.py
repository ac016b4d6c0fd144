"""The PX4-like commander and outer loops inside each SITL vehicle (frame rate).

The commander holds arming, the flight mode and the offboard setpoint, applies
PX4's rules (OFFBOARD only while a setpoint arrived within the offboard-loss
timeout; offboard-loss failsafe: hold, then land; no arming beyond the tilt
limit; disarm in the air only when forced; disarm after landing), and turns
the active mode into a body-rate setpoint and a normalized thrust for the
inner rate loop in :mod:`ndp_cli.sim.physics`. Hold and Land fly a cascaded
position -> velocity -> attitude controller on the vehicle's own estimate.

Setpoints: every SET_ATTITUDE_TARGET with a non-finite used field, a thrust
outside [0, 1] or an attitude that is not a unit quaternion is counted
(:attr:`Commander.bad_setpoints`). By default it is then cleaned as PX4 does
(NaN rates read as 0, thrust clamped, NaN thrust ignored); with
``strict_setpoints`` (or ``NDP_SITL_STRICT=1`` in the environment, as the tests
set it) it is refused outright and also counted in
:attr:`Commander.refused_setpoints`, so that a test sees any that reach a vehicle.

Everything here is in ENU / FLU; the MAVLink boundary converts.
"""

from __future__ import annotations

import dataclasses
import enum
import math
import os

import numpy as np

from ndp_cli.link import px4
from ndp_cli.model.dynamics import thrust_axis_up, thrust_axis_world
from ndp_cli.model.frames import quat_conjugate, quat_from_rotmat, quat_multiply, quat_to_euler
from ndp_cli.model.vehicle import Vehicle
from ndp_cli.sim.scenario import AutopilotOptions


class Result(enum.IntEnum):
    """Outcome of a command, numbered as MAV_RESULT."""

    ACCEPTED = 0
    TEMPORARILY_REJECTED = 1
    DENIED = 2
    UNSUPPORTED = 3
    FAILED = 4


class LandedState(enum.IntEnum):
    """Numbered as MAV_LANDED_STATE."""

    ON_GROUND = 1
    IN_AIR = 2
    TAKEOFF = 3
    LANDING = 4


@dataclasses.dataclass
class Estimate:
    """The vehicle's own state estimate (what its EKF gives), ENU / FLU."""

    position_W_m: np.ndarray
    velocity_W_mps: np.ndarray
    q_WB: np.ndarray
    omega_B_radps: np.ndarray


@dataclasses.dataclass
class Setpoint:
    t_s: float
    type_mask: int
    q_WB: np.ndarray  # ENU/FLU, ignored when IGNORE_ATTITUDE
    body_rate_B_radps: np.ndarray  # FLU
    thrust_normalized: float


@dataclasses.dataclass(frozen=True)
class InnerCommand:
    body_rate_B_radps: np.ndarray
    thrust_normalized: float
    armed: bool
    integrate: bool


def tilt_rad(q_WB: np.ndarray) -> float:
    """Angle between body z and world z."""
    return float(math.acos(float(np.clip(thrust_axis_up(q_WB), -1.0, 1.0))))


def attitude_rate_setpoint(q_WB: np.ndarray, q_sp: np.ndarray, gains: tuple[float, float, float],
                           limits: tuple[float, float, float]) -> np.ndarray:
    """P attitude control on the quaternion error, body rates (FLU, rad/s) within ``limits``."""
    q_e = quat_multiply(quat_conjugate(q_WB), q_sp)
    sign = 1.0 if q_e[0] >= 0 else -1.0
    rate = 2.0 * sign * np.asarray(gains) * q_e[1:4]
    return np.clip(rate, -np.asarray(limits), np.asarray(limits))


def attitude_from_thrust_direction(z_W: np.ndarray, yaw_rad: float) -> np.ndarray:
    """Unit quaternion whose body z is ``z_W`` and whose heading is ``yaw_rad``."""
    zx, zy, zz = (float(c) for c in z_W / math.sqrt(float(np.dot(z_W, z_W))))
    cx, cy = math.cos(yaw_rad), math.sin(yaw_rad)
    yx, yy, yz = -zz * cy, zz * cx, zx * cy - zy * cx  # z x (cos, sin, 0)
    ny = math.sqrt(yx * yx + yy * yy + yz * yz)
    yx, yy, yz = yx / ny, yy / ny, yz / ny
    xx, xy, xz = yy * zz - yz * zy, yz * zx - yx * zz, yx * zy - yy * zx  # y x z
    return quat_from_rotmat(np.array([[xx, yx, zx], [xy, yy, zy], [xz, yz, zz]]))


def setpoint_problem(type_mask: int, q_WB, body_rate_B_radps, thrust_normalized) -> str:
    """Why a strict autopilot refuses this SET_ATTITUDE_TARGET ("" when it is well formed); fields by type_mask."""
    if not type_mask & px4.IGNORE_THRUST:
        t = float(thrust_normalized)
        if not math.isfinite(t):
            return "non-finite thrust"
        if not 0.0 <= t <= 1.0:
            return f"thrust {t:g} outside [0, 1]"
    rates = np.asarray(body_rate_B_radps, dtype=float).tolist()
    for axis, bit in enumerate((px4.IGNORE_ROLL_RATE, px4.IGNORE_PITCH_RATE, px4.IGNORE_YAW_RATE)):
        if not type_mask & bit and not math.isfinite(rates[axis]):
            return "non-finite body rate"
    if not type_mask & px4.IGNORE_ATTITUDE:
        q = np.asarray(q_WB, dtype=float)
        if not np.all(np.isfinite(q)):
            return "non-finite attitude"
        if abs(float(np.linalg.norm(q)) - 1.0) > 1e-3:
            return "attitude not a unit quaternion"
    return ""


class Commander:
    """One vehicle's arming, mode logic and outer loops."""

    def __init__(self, options: AutopilotOptions, nominal: Vehicle):
        self.o = options
        self.nominal = nominal
        self.hover_throttle = (nominal.weight_n / 4.0 - options.thrust_curve_offset_n) / options.thrust_curve_slope_n
        self.armed = False
        self.main_mode = px4.MAIN_AUTO
        self.sub_mode = px4.SUB_AUTO_LOITER
        self.setpoint: Setpoint | None = None  # the latest to arrive (the link is alive while it is recent)
        self._pending: list[Setpoint] = []  # arrived, not yet in effect (setpoint_latency_s)
        self._acting: Setpoint | None = None
        self.contact = True
        self.has_flown = False
        self.failsafe = False
        self.failsafe_t_s = 0.0
        self.landed_since_s = 0.0
        self.armed_since_s = 0.0
        self.flight_time_s = 0.0
        self.hold_position_W_m = np.zeros(3)
        self.hold_yaw_rad = 0.0
        self._vel_integral = np.zeros(3)
        self.hard_landings = 0
        self.max_impact_mps = 0.0
        self._last_estimate: Estimate | None = None
        self._t_s = 0.0
        self.strict = bool(options.strict_setpoints) or os.environ.get("NDP_SITL_STRICT", "") == "1"
        self.bad_setpoints = 0  # setpoints a client should never have sent
        self.refused_setpoints = 0  # of those, refused (strict)
        self.last_bad_setpoint = ""

    # --- commands -------------------------------------------------------------------------------
    def arm(self, t_s: float, q_WB: np.ndarray) -> Result:
        if self.armed:
            return Result.ACCEPTED
        if math.degrees(tilt_rad(q_WB)) > self.o.max_arm_tilt_deg:
            return Result.DENIED
        if self.main_mode == px4.MAIN_OFFBOARD and not self._offboard_valid(t_s):
            return Result.DENIED
        self.armed = True
        self.armed_since_s = t_s
        self.has_flown = False
        self._vel_integral[:] = 0.0
        if self._last_estimate is not None:
            self._enter_hold(self._last_estimate)
        return Result.ACCEPTED

    def disarm(self, t_s: float, force: bool = False) -> Result:
        if not self.armed:
            return Result.ACCEPTED
        if not self.contact and not force:
            return Result.DENIED
        self.armed = False
        return Result.ACCEPTED

    def set_mode(self, t_s: float, main_mode: int, sub_mode: int) -> Result:
        if main_mode == px4.MAIN_OFFBOARD:
            if not self._offboard_valid(t_s):
                return Result.DENIED
            self.failsafe = False
            self.main_mode, self.sub_mode = px4.MAIN_OFFBOARD, 0
            return Result.ACCEPTED
        if main_mode == px4.MAIN_AUTO and sub_mode in (px4.SUB_AUTO_LOITER, px4.SUB_AUTO_LAND):
            if self._last_estimate is not None and not (
                self.main_mode == main_mode and self.sub_mode == sub_mode
            ):
                self._enter_hold(self._last_estimate)
            self.main_mode, self.sub_mode = main_mode, sub_mode
            self.failsafe = False
            return Result.ACCEPTED
        return Result.UNSUPPORTED

    def land(self, t_s: float) -> Result:
        return self.set_mode(t_s, px4.MAIN_AUTO, px4.SUB_AUTO_LAND)

    def set_attitude_target(self, t_s: float, type_mask: int, q_WB: np.ndarray, body_rate_B_radps: np.ndarray,
                            thrust_normalized: float) -> bool:
        """Take an offboard setpoint; False when it was refused (strict) or ignored (NaN thrust)."""
        problem = setpoint_problem(type_mask, q_WB, body_rate_B_radps, thrust_normalized)
        if problem:
            self.bad_setpoints += 1
            self.last_bad_setpoint = problem
            if self.strict:
                self.refused_setpoints += 1
                return False
        thrust = float(thrust_normalized)
        if type_mask & px4.IGNORE_THRUST and self.setpoint is not None:
            thrust = self.setpoint.thrust_normalized
        if not math.isfinite(thrust):
            return False
        if not type_mask & px4.IGNORE_ATTITUDE and not np.all(np.isfinite(q_WB)):
            return False
        rates = np.where(np.isfinite(body_rate_B_radps), body_rate_B_radps, 0.0)
        thrust = thrust if 0.0 <= thrust <= 1.0 else (0.0 if thrust < 0.0 else 1.0)  # np.clip's, for a finite one
        self.setpoint = Setpoint(t_s, int(type_mask), np.asarray(q_WB, float), rates, thrust)
        self._pending.append(self.setpoint)
        self._in_effect(t_s)  # those already due leave the queue
        return True

    def _in_effect(self, t_s: float) -> Setpoint | None:
        """The setpoint acting at ``t_s``: the latest that arrived at least ``setpoint_latency_s`` ago."""
        delay = self.o.setpoint_latency_s
        while self._pending and self._pending[0].t_s + delay <= t_s + 1e-9:
            self._acting = self._pending.pop(0)
        return self._acting if self._acting is not None else self.setpoint

    # --- state ----------------------------------------------------------------------------------
    def _offboard_valid(self, t_s: float) -> bool:
        return self.setpoint is not None and t_s - self.setpoint.t_s <= self.o.offboard_loss_timeout_s

    def _enter_hold(self, est: Estimate) -> None:
        self.hold_position_W_m = est.position_W_m.copy()
        self.hold_yaw_rad = float(quat_to_euler(est.q_WB)[2])
        self._vel_integral[:] = 0.0

    @property
    def mode_name(self) -> str:
        return px4.mode_name(self.main_mode, self.sub_mode)

    @property
    def custom_mode(self) -> int:
        return px4.encode_custom_mode(self.main_mode, self.sub_mode)

    @property
    def landed_state(self) -> LandedState:
        if self.contact:
            return LandedState.ON_GROUND
        if self.main_mode == px4.MAIN_AUTO and self.sub_mode == px4.SUB_AUTO_LAND:
            return LandedState.LANDING
        return LandedState.IN_AIR

    def on_physics(self, t_s: float, contact: bool, impact_speed_mps: float, dt_s: float) -> None:
        """Told by the world after each frame: floor contact and the impact speed, if any."""
        if contact and not self.contact:
            self.landed_since_s = t_s
        if not contact:
            self.has_flown = True
        self.contact = bool(contact)
        if impact_speed_mps > 0:
            self.max_impact_mps = max(self.max_impact_mps, impact_speed_mps)
            if impact_speed_mps > 1.0:
                self.hard_landings += 1
        if self.armed:
            self.flight_time_s += dt_s
            landed_for = t_s - self.landed_since_s
            if self.contact and self.has_flown and landed_for >= self.o.disarm_after_landing_s:
                self.armed = False
            elif self.contact and not self.has_flown and t_s - self.armed_since_s >= 10.0 and (
                self.setpoint is None or t_s - self.setpoint.t_s > self.o.offboard_loss_timeout_s
            ):
                self.armed = False  # PX4 COM_DISARM_PRFLT: armed but never took off

    def thrust_scale(self) -> float:
        """Battery sag: thrust at a given throttle, relative to a fresh battery."""
        frac = min(self.flight_time_s / self.o.battery_flight_time_s, 1.0)
        return 1.0 - self.o.battery_sag_fraction * frac

    def battery_voltage_v(self) -> float:
        frac = min(self.flight_time_s / self.o.battery_flight_time_s, 1.0)
        return self.o.battery_full_v - (self.o.battery_full_v - self.o.battery_empty_v) * frac

    # --- outer loops ----------------------------------------------------------------------------
    def update(self, t_s: float, est: Estimate, dt_s: float) -> InnerCommand:
        """Mode logic and outer loops for one frame: the command for the inner rate loop."""
        self._last_estimate = est
        self._t_s = t_s
        if self.main_mode == px4.MAIN_OFFBOARD and not self._offboard_valid(t_s):
            self.failsafe = True
            self.failsafe_t_s = t_s
            self._enter_hold(est)
            if self.o.failsafe_action == "land":
                self.main_mode, self.sub_mode = px4.MAIN_AUTO, px4.SUB_AUTO_LAND
            else:
                self.main_mode, self.sub_mode = px4.MAIN_AUTO, px4.SUB_AUTO_LOITER
        if (self.failsafe and self.o.failsafe_action == "hold_then_land" and self.sub_mode == px4.SUB_AUTO_LOITER
                and self.main_mode == px4.MAIN_AUTO and t_s - self.failsafe_t_s >= self.o.failsafe_hold_s):
            self.main_mode, self.sub_mode = px4.MAIN_AUTO, px4.SUB_AUTO_LAND
        if not self.armed:
            return InnerCommand(np.zeros(3), 0.0, False, False)
        if self.main_mode == px4.MAIN_OFFBOARD:
            sp = self._in_effect(t_s)
            assert sp is not None
            if sp.type_mask & px4.IGNORE_ATTITUDE:
                rates = sp.body_rate_B_radps
            else:
                rates = attitude_rate_setpoint(est.q_WB, sp.q_WB, self.o.attitude_p, self.o.max_rate_radps)
                ff = np.array([0.0 if sp.type_mask & b else 1.0 for b in (1, 2, 4)]) * sp.body_rate_B_radps
                rates = rates + ff
            return InnerCommand(rates, sp.thrust_normalized, True, not self.contact)
        landing = self.sub_mode == px4.SUB_AUTO_LAND
        if self.contact and (landing or self.hold_position_W_m[2] < 0.05):
            self._vel_integral[:] = 0.0
            return InnerCommand(np.zeros(3), 0.0, True, False)
        return self._position_control(est, dt_s, landing)

    def _position_control(self, est: Estimate, dt_s: float, landing: bool) -> InnerCommand:
        g = self.nominal.gravity_mps2
        err = self.hold_position_W_m - est.position_W_m
        v_sp = np.array([1.0, 1.0, 1.2]) * err
        v_sp[:2] = _limit_norm(v_sp[:2], 2.0)
        v_sp[2] = float(np.clip(v_sp[2], -1.0, 1.5))
        if landing:
            v_sp[2] = -self.o.land_speed_mps
        v_err = v_sp - est.velocity_W_mps
        self._vel_integral = np.clip(self._vel_integral + np.array([0.4, 0.4, 1.5]) * v_err * dt_s, -3.0, 3.0)
        a_sp = np.array([3.0, 3.0, 4.0]) * v_err + self._vel_integral
        a_sp[:2] = _limit_norm(a_sp[:2], g * math.tan(math.radians(30.0)))
        a_sp[2] = max(a_sp[2], -0.7 * g)
        thrust_W = a_sp + np.array([0.0, 0.0, g])
        q_sp = attitude_from_thrust_direction(thrust_W, self.hold_yaw_rad)
        body_z = thrust_axis_world(est.q_WB)
        thrust = self.hover_throttle * float(np.dot(thrust_W, body_z)) / g
        rates = attitude_rate_setpoint(est.q_WB, q_sp, self.o.attitude_p, self.o.max_rate_radps)
        return InnerCommand(rates, float(np.clip(thrust, 0.05, 0.95)), True, not self.contact)


def _limit_norm(v: np.ndarray, limit: float) -> np.ndarray:
    n = float(np.linalg.norm(v))
    return v * (limit / n) if n > limit else v
