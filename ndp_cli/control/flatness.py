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
    zero = np.zeros_like(yaw)
    x_c = np.stack([cy, sy, zero], axis=-1)
    y_c = np.stack([-sy, cy, zero], axis=-1)
    xb_raw = np.cross(y_c, z_b)
    n_x = np.linalg.norm(xb_raw, axis=1)
    x_b = xb_raw / n_x[:, None]
    y_b = np.cross(z_b, x_b)
    j = np.asarray(flat.jerk_mps3, dtype=float)
    wx = -np.einsum("ij,ij->i", y_b, j) / c
    wy = np.einsum("ij,ij->i", x_b, j) / c
    yaw_rate = np.asarray(flat.yaw_rate_radps, dtype=float)
    wz = (yaw_rate * np.einsum("ij,ij->i", x_c, x_b) + wy * np.einsum("ij,ij->i", y_c, z_b)) / n_x
    # z_b in the yaw-aligned frame gives pitch and roll of the Z-Y-X rotation.
    zx = cy * z_b[:, 0] + sy * z_b[:, 1]
    zy = -sy * z_b[:, 0] + cy * z_b[:, 1]
    pitch = np.arctan2(zx, z_b[:, 2])
    roll = np.arctan2(-zy, np.hypot(zx, z_b[:, 2]))
    q = quat_from_euler(roll, pitch, yaw)
    state = np.concatenate([flat.position_m, flat.velocity_mps, q], axis=1)
    u = np.stack([m * c, wx, wy, wz], axis=-1)
    return FlatState(np.asarray(flat.t_s, dtype=float), state, u)
