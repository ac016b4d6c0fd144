"""A simple, stable position controller that flies a vehicle through its MAVLink client.

Cascaded: position/velocity PID in world ENU -> desired thrust vector ->
attitude (thrust direction + yaw) -> body-rate setpoint by P control on the
attitude error on SO(3), plus a normalized thrust. It knows nothing of the
throttle -> thrust mapping: it starts from a guess of the hover throttle and
lets the vertical integrator find the rest. Used by ``ndp sitl collect`` (the
paper's pilots, in effect) and usable for take-off and positioning elsewhere.

A disturbance observer per axis (``observer_bandwidth_radps``, 0: off) holds the
vehicle where a downwash pushes it, so a campaign's labels sit at the planned
spacing rather than wherever the push left the vehicle. It is a Luenberger
observer of velocity and an unknown acceleration ``d`` from the measured
velocity and the commanded acceleration, with a double pole at ``-ω``::

    v̂' = a_cmd + d̂ + 2ω (v - v̂),    d̂' = ω² (v - v̂)

and ``d̂`` (clamped) is taken off the next command; it rests while the vehicle is on the
ground. It sees only the vehicle's own telemetry and commands; it also absorbs the
error of the hover-throttle guess.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from ndp_cli.model.frames import GRAVITY_MPS2, quat_to_rotmat


@dataclasses.dataclass(frozen=True)
class PilotOptions:
    kp: tuple[float, float, float] = (2.2, 2.2, 3.0)  # 1/s^2
    kd: tuple[float, float, float] = (2.6, 2.6, 3.2)  # 1/s
    ki: tuple[float, float, float] = (0.3, 0.3, 1.2)  # 1/s^3
    integral_limit_mps2: float = 3.0
    attitude_gain_radps_per_rad: tuple[float, float, float] = (5.0, 5.0, 2.0)
    max_rate_radps: float = 4.0
    max_tilt_deg: float = 30.0
    hover_throttle_guess: float = 0.3
    min_throttle: float = 0.05
    max_throttle: float = 0.9
    observer_bandwidth_radps: tuple[float, float, float] = (0.0, 0.0, 14.0)  # world x, y, z; 0: no observer
    observer_limit_mps2: float = 6.0


@dataclasses.dataclass(frozen=True)
class Reference:
    """Where the vehicle should be: ENU position (m), velocity (m/s), acceleration (m/s^2), yaw (rad)."""

    position_W_m: np.ndarray
    velocity_W_mps: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(3))
    acceleration_W_mps2: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(3))
    yaw_rad: float = 0.0


def lissajous(center, amplitude_m=(1.0, 0.8, 0.3), period_s=(7.0, 5.0, 9.0), start_s=4.0, yaw_rad=0.0,
              yaw_period_s=6.0):
    """Take off to ``center`` over ``start_s``, then a Lissajous figure around it (ramped in), yawing
    by ``yaw_rad`` (amplitude) with period ``yaw_period_s``."""
    c = np.asarray(center, float)
    a = np.asarray(amplitude_m, float)
    w = 2 * math.pi / np.asarray(period_s, float)

    def ref(t: float) -> Reference:
        if t < start_s:
            s = t / start_s
            blend = 10 * s**3 - 15 * s**4 + 6 * s**5
            return Reference(np.array([c[0], c[1], c[2] * blend]))
        tt = t - start_s
        ramp = min(tt / 3.0, 1.0)
        yaw = ramp * yaw_rad * math.sin(2 * math.pi * tt / yaw_period_s)
        return Reference(c + ramp * a * np.sin(w * tt), ramp * a * w * np.cos(w * tt), yaw_rad=yaw)

    return ref


class PositionPilot:
    """The cascade above for one vehicle. Its arithmetic is on floats, axis by axis, in the order of the
    array formulas it replaces (the same numbers to the last bit: ``tests/speed/test_pilot_bits.py``); the
    3 x 3 product of the attitude error stays numpy's."""

    def __init__(self, options: PilotOptions = PilotOptions()):
        self.o = options
        self._integral = [0.0, 0.0, 0.0]
        self._disturbance = [0.0, 0.0, 0.0]  # the observer's d̂ (world ENU)
        self._v_hat: list[float] | None = None
        self._a_cmd = [0.0, 0.0, 0.0]
        self._kp, self._kd, self._ki = (tuple(float(k) for k in g) for g in (options.kp, options.kd, options.ki))
        self._gain = tuple(float(k) for k in options.attitude_gain_radps_per_rad)
        self._bandwidth = tuple(float(k) for k in options.observer_bandwidth_radps)
        self._a_max_h = GRAVITY_MPS2 * math.tan(math.radians(options.max_tilt_deg))

    @property
    def integral(self) -> np.ndarray:
        """The position loop's integral (m/s^2, world ENU)."""
        return np.array(self._integral)

    @property
    def disturbance_mps2(self) -> np.ndarray:
        """The observer's disturbance estimate d̂ (m/s^2, world ENU)."""
        return np.array(self._disturbance)

    def reset(self) -> None:
        self._integral = [0.0, 0.0, 0.0]
        self._disturbance = [0.0, 0.0, 0.0]
        self._v_hat = None

    def _observe(self, velocity_W_mps, dt_s: float) -> None:
        v = [float(c) for c in velocity_W_mps]
        finite = all(math.isfinite(c) for c in v)
        if self._v_hat is None or not finite:
            self._v_hat = v if finite else None
            return
        lim = self.o.observer_limit_mps2
        v_hat, d, a_cmd = self._v_hat, self._disturbance, self._a_cmd
        new_v_hat, new_d = [0.0] * 3, [0.0] * 3
        for k, w in enumerate(self._bandwidth):
            err = v[k] - v_hat[k]
            new_v_hat[k] = v_hat[k] + dt_s * ((a_cmd[k] + d[k]) + 2.0 * w * err)
            new_d[k] = min(max(d[k] + dt_s * w * w * err, -lim), lim)
        self._v_hat, self._disturbance = new_v_hat, new_d

    def command(self, state, ref: Reference, dt_s: float) -> tuple[np.ndarray, float]:
        """Body rates (FLU, rad/s) and normalized thrust for the vehicle state (ENU/FLU)."""
        o = self.o
        if getattr(state, "on_ground", False):  # resting on the floor: nothing to observe (the floor holds it)
            self._disturbance = [0.0, 0.0, 0.0]
            self._v_hat = None
        else:
            self._observe(state.velocity_W_mps, dt_s)
        p_ref, v_ref, a_ref = (np.asarray(x, dtype=float).tolist() for x in (
            ref.position_W_m, ref.velocity_W_mps, ref.acceleration_W_mps2))
        p, v = np.asarray(state.position_W_m, dtype=float).tolist(), np.asarray(state.velocity_W_mps, float).tolist()
        lim_i = o.integral_limit_mps2
        a = [0.0] * 3
        for k in range(3):
            e_p = p_ref[k] - p[k]
            e_v = v_ref[k] - v[k]
            integral = min(max(self._integral[k] + self._ki[k] * e_p * dt_s, -lim_i), lim_i)
            self._integral[k] = integral
            a[k] = (((a_ref[k] + self._kp[k] * e_p) + self._kd[k] * e_v) + integral) - self._disturbance[k]
        h = float(np.hypot(a[0], a[1]))
        if h > self._a_max_h:
            scale = self._a_max_h / h
            a[0] *= scale
            a[1] *= scale
        a[2] = max(a[2], -0.6 * GRAVITY_MPS2)
        self._a_cmd = list(a)  # the acceleration commanded (the observer's model input)
        f0, f1, f2 = a[0] + 0.0, a[1] + 0.0, a[2] + GRAVITY_MPS2
        norm = math.sqrt(f0 * f0 + f1 * f1 + f2 * f2)
        z0, z1, z2 = f0 / norm, f1 / norm, f2 / norm
        x0, x1, x2 = math.cos(ref.yaw_rad), math.sin(ref.yaw_rad), 0.0
        y0, y1, y2 = z1 * x2 - z2 * x1, z2 * x0 - z0 * x2, z0 * x1 - z1 * x0
        norm = math.sqrt(y0 * y0 + y1 * y1 + y2 * y2)
        y0, y1, y2 = y0 / norm, y1 / norm, y2 / norm
        c0, c1, c2 = y1 * z2 - y2 * z1, y2 * z0 - y0 * z2, y0 * z1 - y1 * z0
        R_des = np.array([[c0, y0, z0], [c1, y1, z1], [c2, y2, z2]])
        R = quat_to_rotmat(state.q_WB)
        R_rows = R.tolist()
        # attitude error on SO(3): e = 1/2 vee(R_des^T R - R^T R_des), body frame; rates = -K e
        E_arr = R_des.T @ R
        E = E_arr.tolist()
        e = [0.5 * (E[2][1] - E[1][2]), 0.5 * (E[0][2] - E[2][0]), 0.5 * (E[1][0] - E[0][1])]
        if float(np.trace(E_arr)) < -0.5:  # far from the target: saturate towards it
            n_e = max(float(np.linalg.norm(np.array(e))), 1e-9)
            e = [c / n_e for c in e]
        m = o.max_rate_radps
        rates = np.array([min(max(-g * c, -m), m) for g, c in zip(self._gain, e, strict=True)])
        thrust = o.hover_throttle_guess * (f0 * R_rows[0][2] + f1 * R_rows[1][2] + f2 * R_rows[2][2]) / GRAVITY_MPS2
        return rates, float(min(max(thrust, o.min_throttle), o.max_throttle))
