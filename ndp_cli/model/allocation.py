"""Rotor allocation: per-rotor thrusts in ESC index order <-> collective thrust and body torques.

Body FLU. Rotor ``i`` (the log's ESC index ``i``: ``esc_status[i]``, ``rotor{i+1}_krpm``,
``rotor{i+1}_thrust_n``) sits at ``r_i = (x_i, y_i, z_i)`` m and spins ``s_i``: +1
counter-clockwise seen from above (its drag torque on the body points along -z), -1 clockwise.
Every rotor thrusts along body +z, so a thrust ``f_i`` gives the torque
``r_i x (0, 0, f_i) = (y_i f_i, -x_i f_i, 0)`` plus the drag torque ``-s_i (k_q / k_t) f_i``
about z. Stacked over the rotors::

    [f_c, tau_x, tau_y, tau_z]^T = G f,    G = [1 ... 1; y_i; -x_i; -s_i k_q / k_t]   (4 x n)

This module is the one allocation: the labels, the diagnosis, the SITL's physics and mixer,
the rotor-order check and sysid all take ``G`` from here (through
:attr:`ndp_cli.model.vehicle.Vehicle.allocation_matrix`). PX4's quadrotor X (ESC 1
front-right, 2 rear-left, 3 front-left, 4 rear-right) is the shorthand
:func:`quad_x_positions_m`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

N_ROTORS = 4  # ndp's tables and its SITL are quadrotors: rotor1..rotor4
PX4_QUAD_X_SPIN = (1, 1, -1, -1)
# Sign of (x, y) of each rotor hub in PX4's quad X order: front-right, rear-left, front-left, rear-right.
PX4_QUAD_X_SIGNS = ((+1, -1), (-1, +1), (+1, +1), (-1, -1))
# Smallest singular value of G's torque rows relative to the largest: below it, the rotors cannot produce
# roll, pitch and yaw torque independently of each other and of the collective thrust.
MIN_CONDITION_RATIO = 1e-6


def quad_x_positions_m(arm_length_m: float, arm_angle_deg: float) -> np.ndarray:
    """(4, 3) hub positions, body FLU, of PX4's quad X with arms at ``arm_angle_deg`` from body x."""
    a = math.radians(arm_angle_deg)
    L = arm_length_m
    return np.array([[sx * L * math.cos(a), sy * L * math.sin(a), 0.0] for sx, sy in PX4_QUAD_X_SIGNS])


def allocation_matrix(positions_m: np.ndarray, spin: Sequence[int], yaw_moment_per_thrust_m: float) -> np.ndarray:
    """G (4, n): rotor thrusts (N) -> [f_c (N), tau_x, tau_y, tau_z (N m)], body FLU.

    ``yaw_moment_per_thrust_m`` is k_q / k_t (N m of drag torque per N of thrust).
    """
    pos = np.asarray(positions_m, dtype=float)
    s = np.asarray(spin, dtype=float)
    return np.vstack([np.ones(len(pos)), pos[:, 1], -pos[:, 0], -s * yaw_moment_per_thrust_m])


def layout_problem(positions_m: np.ndarray, spin: Sequence[int], yaw_moment_per_thrust_m: float) -> str | None:
    """Why the layout cannot control the vehicle (one line), or None when G has full rank."""
    G = allocation_matrix(positions_m, spin, yaw_moment_per_thrust_m)
    # Scale each row to unit size so that metres and k_q/k_t compare.
    scale = np.linalg.norm(G, axis=1, keepdims=True)
    if np.any(scale[1:] == 0):
        axis = ("roll", "pitch", "yaw")[int(np.flatnonzero(scale[1:, 0] == 0)[0])]
        return f"the rotors produce no {axis} torque"
    sv = np.linalg.svd(G / scale, compute_uv=False)
    if sv[-1] < MIN_CONDITION_RATIO * sv[0]:
        return "the rotors cannot produce roll, pitch and yaw torque independently (allocation matrix singular)"
    return None


def wrench_from_thrusts(G: np.ndarray, thrusts_n: np.ndarray) -> np.ndarray:
    """[f_c, tau_x, tau_y, tau_z] (..., 4) for rotor thrusts (..., n)."""
    return np.einsum("ij,...j->...i", G, np.asarray(thrusts_n, dtype=float))


def thrusts_from_wrench(G: np.ndarray, wrench: np.ndarray) -> np.ndarray:
    """Rotor thrusts (..., n) that give ``wrench`` (..., 4): the inverse (pseudo-inverse) of G, unsaturated."""
    return np.einsum("ij,...j->...i", np.linalg.pinv(G), np.asarray(wrench, dtype=float))


def mixer_matrix(G: np.ndarray) -> np.ndarray:
    """(n, 3): motor throttle change per normalized [roll, pitch, yaw] torque command, body FLU.

    The columns of G's pseudo-inverse for the three torques (each a change of the rotor thrusts
    with no change of the collective thrust), scaled so that the largest entry of each column is
    0.25 -- PX4's normalization for a quad X, where each rotor takes a quarter. Entries are rounded
    to 1e-12 so that a symmetric frame gets exact quarters.
    """
    P = np.linalg.pinv(G)[:, 1:4]
    P = 0.25 * P / np.max(np.abs(P), axis=0, keepdims=True)
    return np.round(P, 12) + 0.0  # + 0.0: no negative zeros


def pair_spin(spin: Sequence[int], esc_indices: Sequence[int]) -> int:
    """The common spin of the rotors at 1-based ESC indices ``esc_indices`` (ValueError if they differ)."""
    spins = {int(spin[i - 1]) for i in esc_indices}
    if len(spins) != 1:
        listed = [spin[i - 1] for i in esc_indices]
        raise ValueError(f"rotors {list(esc_indices)} do not share a spin direction (spins {listed})")
    return spins.pop()


_SECTORS = ("front", "front-left", "left", "rear-left", "rear", "rear-right", "right", "front-right")


def rotor_place(position_m: Sequence[float]) -> str:
    """Where a hub sits seen from above: front, front-left, left, ... (body FLU: x forward, y left)."""
    x, y = float(position_m[0]), float(position_m[1])
    if math.hypot(x, y) < 1e-9:
        return "centre"
    k = int(round(math.degrees(math.atan2(y, x)) / 45.0)) % 8
    return _SECTORS[k]


def spin_name(spin: int) -> str:
    return "ccw" if spin > 0 else "cw"
