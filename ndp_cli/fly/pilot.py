"""A simple, stable position controller that flies a vehicle through its MAVLink client.

Cascaded: position/velocity PID in world ENU -> desired thrust vector ->
attitude (thrust direction + yaw) -> body-rate setpoint by P control on the
attitude error on SO(3), plus a normalized thrust. It knows nothing of the
throttle -> thrust mapping: it starts from a guess of the hover throttle and
lets the vertical integrator find the rest. Used by ``ndp sitl collect`` (the
paper's pilots, in effect) and usable for take-off and positioning elsewhere.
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


@dataclasses.dataclass(frozen=True)
class Reference:
    """Where the vehicle should be: ENU position (m), velocity (m/s), acceleration (m/s^2), yaw (rad)."""

    position_W_m: np.ndarray
    velocity_W_mps: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(3))
    acceleration_W_mps2: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(3))
    yaw_rad: float = 0.0


class PositionPilot:
    def __init__(self, options: PilotOptions = PilotOptions()):
        self.o = options
        self.integral = np.zeros(3)

    def reset(self) -> None:
        self.integral[:] = 0.0

    def command(self, state, ref: Reference, dt_s: float) -> tuple[np.ndarray, float]:
        """Body rates (FLU, rad/s) and normalized thrust for the vehicle state (ENU/FLU)."""
        o = self.o
        e_p = ref.position_W_m - state.position_W_m
        e_v = ref.velocity_W_mps - state.velocity_W_mps
        self.integral = np.clip(self.integral + np.asarray(o.ki) * e_p * dt_s, -o.integral_limit_mps2,
                                o.integral_limit_mps2)
        a = ref.acceleration_W_mps2 + np.asarray(o.kp) * e_p + np.asarray(o.kd) * e_v + self.integral
        a_max_h = GRAVITY_MPS2 * math.tan(math.radians(o.max_tilt_deg))
        h = float(np.hypot(a[0], a[1]))
        if h > a_max_h:
            a[:2] *= a_max_h / h
        a[2] = max(a[2], -0.6 * GRAVITY_MPS2)
        f = a + np.array([0.0, 0.0, GRAVITY_MPS2])
        z_b = f / math.sqrt(float(f @ f))
        x_c = np.array([math.cos(ref.yaw_rad), math.sin(ref.yaw_rad), 0.0])
        y_b = _cross(z_b, x_c)
        y_b /= math.sqrt(float(y_b @ y_b))
        R_des = np.column_stack([_cross(y_b, z_b), y_b, z_b])
        R = quat_to_rotmat(state.q_WB)
        # attitude error on SO(3): e = 1/2 vee(R_des^T R - R^T R_des), body frame; rates = -K e
        E = R_des.T @ R
        e = 0.5 * np.array([E[2, 1] - E[1, 2], E[0, 2] - E[2, 0], E[1, 0] - E[0, 1]])
        if float(np.trace(E)) < -0.5:  # far from the target: saturate towards it
            e = e / max(float(np.linalg.norm(e)), 1e-9)
        rates = np.clip(-np.asarray(o.attitude_gain_radps_per_rad) * e, -o.max_rate_radps, o.max_rate_radps)
        thrust = o.hover_throttle_guess * float(f @ R[:, 2]) / GRAVITY_MPS2
        return rates, float(np.clip(thrust, o.min_throttle, o.max_throttle))


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])
