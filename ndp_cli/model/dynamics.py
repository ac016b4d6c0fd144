"""The nominal quadrotor model (paper eqs. 1-4), one definition for numpy and CasADi.

World ENU, body FLU, Hamilton ``q = [w, x, y, z]`` body to world.

- ``p' = v``
- ``v' = (R(q) [0, 0, f_c] + f_d) / m - g e_z``   (f_d: disturbance force, world, N)
- ``q' = 1/2 q * [0, omega_B]``
- ``omega_B' = I^-1 (tau_B - omega_B x I omega_B)``

with ``[f_c, tau_B] = G k_t Omega^2``. Every function takes numpy vectors or
CasADi symbols; the NMPC builds its CasADi model from the same code the
simulator and the labels evaluate in numpy.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from ndp_cli.model.frames import _is_casadi, _parts, _stack, quat_multiply
from ndp_cli.model.vehicle import Vehicle

RIGID_BODY_STATE = ("px", "py", "pz", "vx", "vy", "vz", "qw", "qx", "qy", "qz", "wx", "wy", "wz")
NMPC_STATE = RIGID_BODY_STATE[:10]
NMPC_INPUT = ("f_c", "wx", "wy", "wz")


def _slice(x: Any, start: int, stop: int) -> Any:
    return x[start:stop] if _is_casadi(x) else np.asarray(x, dtype=float)[..., start:stop]


def _concat(parts: list[Any]) -> Any:
    if any(_is_casadi(p) for p in parts):
        import casadi as ca

        return ca.vertcat(*parts)
    return np.concatenate([np.asarray(p, dtype=float) for p in parts], axis=-1)


def cross(a: Any, b: Any) -> Any:
    a1, a2, a3 = _parts(a, 3)
    b1, b2, b3 = _parts(b, 3)
    return _stack([a2 * b3 - a3 * b2, a3 * b1 - a1 * b3, a1 * b2 - a2 * b1])


def thrust_axis_world(q: Any) -> Any:
    """Body z axis in the world frame: the third column of R(q)."""
    w, x, y, z = _parts(q, 4)
    return _stack([2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)])


def thrust_axis_up(q: Any) -> Any:
    """The world z (up) component of :func:`thrust_axis_world` alone (the same arithmetic): the tilt's cosine for
    a unit ``q``."""
    x, y = _parts(q, 4)[1:3]
    return 1 - 2 * (x * x + y * y)


def translational_acceleration(q: Any, f_c_n: Any, f_d_W_n: Any, vehicle: Vehicle) -> Any:
    """``v' = (R(q) e_z f_c + f_d) / m - g e_z`` in world ENU (m/s^2)."""
    zb = thrust_axis_world(q)
    ax, ay, az = _parts(zb, 3)
    fx, fy, fz = _parts(f_d_W_n, 3)
    m, g = vehicle.mass_kg, vehicle.gravity_mps2
    return _stack([(ax * f_c_n + fx) / m, (ay * f_c_n + fy) / m, (az * f_c_n + fz) / m - g])


def quaternion_rate(q: Any, omega_B_radps: Any) -> Any:
    """``q' = 1/2 q * [0, omega_B]``."""
    wx, wy, wz = _parts(omega_B_radps, 3)
    zero = 0.0 * wx
    return 0.5 * quat_multiply(q, _stack([zero, wx, wy, wz]))


def angular_acceleration(omega_B_radps: Any, tau_B_nm: Any, vehicle: Vehicle) -> Any:
    """``omega' = I^-1 (tau - omega x I omega)`` in body FLU (rad/s^2)."""
    ixx, iyy, izz = vehicle.inertia_kgm2
    w1, w2, w3 = _parts(omega_B_radps, 3)
    t1, t2, t3 = _parts(tau_B_nm, 3)
    return _stack(
        [
            (t1 + (iyy - izz) * w2 * w3) / ixx,
            (t2 + (izz - ixx) * w3 * w1) / iyy,
            (t3 + (ixx - iyy) * w1 * w2) / izz,
        ]
    )


def wrench_from_rotor_speeds(rotor_speed_krpm: Any, vehicle: Vehicle) -> tuple[Any, Any]:
    """Collective thrust (N) and body torque (N m) from rotor speeds (kRPM)."""
    speeds = _parts(rotor_speed_krpm, 4)
    thrusts = [vehicle.k_t_n_per_krpm2 * s * s for s in speeds]
    G = vehicle.allocation_matrix
    rows = [sum(G[r, i] * thrusts[i] for i in range(4)) for r in range(4)]
    return rows[0], _stack(rows[1:])


def rigid_body_derivative(
    x: Any, rotor_speed_krpm: Any, vehicle: Vehicle, f_d_W_n: Any = None, tau_d_B_nm: Any = None
) -> Any:
    """Time derivative of the 13-state ``[p, v, q, omega_B]`` driven by rotor speeds."""
    q = _slice(x, 6, 10)
    omega = _slice(x, 10, 13)
    f_c, tau = wrench_from_rotor_speeds(rotor_speed_krpm, vehicle)
    f_d = f_d_W_n if f_d_W_n is not None else np.zeros(3)
    if tau_d_B_nm is not None:
        tau = tau + tau_d_B_nm
    return _concat(
        [
            _slice(x, 3, 6),
            translational_acceleration(q, f_c, f_d, vehicle),
            quaternion_rate(q, omega),
            angular_acceleration(omega, tau, vehicle),
        ]
    )


def nmpc_derivative(x: Any, u: Any, vehicle: Vehicle, f_d_W_n: Any = None) -> Any:
    """Time derivative of the NMPC's 10-state ``[p, v, q]`` for ``u = [f_c, omega_B]``."""
    f_c = u[0] if _is_casadi(u) else np.asarray(u, dtype=float)[..., 0]
    f_d = f_d_W_n if f_d_W_n is not None else np.zeros(3)
    q = _slice(x, 6, 10)
    return _concat(
        [_slice(x, 3, 6), translational_acceleration(q, f_c, f_d, vehicle), quaternion_rate(q, _slice(u, 1, 4))]
    )


def rk4_step(f: Callable[..., Any], x: Any, dt_s: float, *args: Any) -> Any:
    """One classical Runge-Kutta step of ``x' = f(x, *args)`` with inputs held constant."""
    k1 = f(x, *args)
    k2 = f(x + 0.5 * dt_s * k1, *args)
    k3 = f(x + 0.5 * dt_s * k2, *args)
    k4 = f(x + dt_s * k3, *args)
    return x + (dt_s / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)


def hover_state(position_m: Any = (0.0, 0.0, 1.0), yaw_rad: float = 0.0) -> np.ndarray:
    """13-state at rest at ``position_m`` with the given yaw."""
    p = np.asarray(position_m, dtype=float)
    q = np.array([np.cos(yaw_rad / 2), 0.0, 0.0, np.sin(yaw_rad / 2)])
    return np.concatenate([p, np.zeros(3), q, np.zeros(3)])

