"""Differential flatness of the nominal model: (p, v, a, jerk, yaw, yaw rate) -> (q, f_c, omega_B).

With ``t = a + g e_z - f_d / m`` (world ENU, f_d a disturbance force held
constant), the body z axis is ``z_b = t / |t|`` and ``f_c = m |t|``. The body x
axis is ``x_b = (y_c x z_b) / |y_c x z_b|`` with ``y_c = [-sin yaw, cos yaw, 0]``,
``y_b = z_b x x_b``: the attitude is the Z-Y-X Euler rotation (yaw, pitch, roll)
whose yaw is the reference yaw. Body rates (exact, Faessler et al. 2018 without
drag): ``omega_x = -y_b . j / c``, ``omega_y = x_b . j / c``,
``omega_z = (yaw' x_c . x_b + omega_y y_c . z_b) / |y_c x z_b|`` with ``c = |t|``.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ndp_cli.control.trajectory import FlatOutputs
from ndp_cli.model.frames import quat_from_euler
from ndp_cli.model.vehicle import Vehicle


@dataclasses.dataclass(frozen=True)
class FlatState:
    """Reference state and input at each sample: ``state`` (n, 10) = [p, v, q], ``input`` (n, 4) = [f_c, omega_B]."""

    t_s: np.ndarray
    state: np.ndarray
    input: np.ndarray


def flat_to_state(flat: FlatOutputs, vehicle: Vehicle, f_d_W_n: np.ndarray | None = None) -> FlatState:
    m, g = vehicle.mass_kg, vehicle.gravity_mps2
    t = np.array(flat.acceleration_mps2, dtype=float, copy=True)
    t[:, 2] += g
    if f_d_W_n is not None:
        t -= np.asarray(f_d_W_n, dtype=float) / m
    c = np.linalg.norm(t, axis=1)
    z_b = t / c[:, None]
    yaw = np.asarray(flat.yaw_rad, dtype=float)
    cy, sy = np.cos(yaw), np.sin(yaw)
    zx, zy, zz = z_b[:, 0], z_b[:, 1], z_b[:, 2]
    # x_b = (y_c x z_b) / |.| with y_c = [-sy, cy, 0]
    xb = np.empty_like(z_b)
    xb[:, 0] = cy * zz
    xb[:, 1] = sy * zz
    xb[:, 2] = -sy * zy - cy * zx
    n_x = np.sqrt(np.einsum("ij,ij->i", xb, xb))
    xb /= n_x[:, None]
    # y_b = z_b x x_b
    yb = np.empty_like(z_b)
    yb[:, 0] = zy * xb[:, 2] - zz * xb[:, 1]
    yb[:, 1] = zz * xb[:, 0] - zx * xb[:, 2]
    yb[:, 2] = zx * xb[:, 1] - zy * xb[:, 0]
    j = np.asarray(flat.jerk_mps3, dtype=float)
    wx = -np.einsum("ij,ij->i", yb, j) / c
    wy = np.einsum("ij,ij->i", xb, j) / c
    yaw_rate = np.asarray(flat.yaw_rate_radps, dtype=float)
    xc_dot_xb = cy * xb[:, 0] + sy * xb[:, 1]
    yc_dot_zb = -sy * zx + cy * zy
    wz = (yaw_rate * xc_dot_xb + wy * yc_dot_zb) / n_x
    # z_b in the yaw-aligned frame gives pitch and roll of the Z-Y-X rotation.
    z_fwd = cy * zx + sy * zy
    pitch = np.arctan2(z_fwd, zz)
    roll = np.arctan2(-yc_dot_zb, np.hypot(z_fwd, zz))
    q = quat_from_euler(roll, pitch, yaw)
    state = np.concatenate([flat.position_m, flat.velocity_mps, q], axis=1)
    u = np.empty((len(c), 4))
    u[:, 0] = m * c
    u[:, 1] = wx
    u[:, 2] = wy
    u[:, 3] = wz
    return FlatState(np.asarray(flat.t_s, dtype=float), state, u)
