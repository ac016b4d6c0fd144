"""Frames and Hamilton quaternions: the single source of truth for conventions.

- World frame: ENU (x east, y north, z up); body frame: FLU (forward, left, up).
- Quaternions are Hamilton, ordered ``[w, x, y, z]``, and rotate body to world:
  ``v_W = R(q) v_B``.
- PX4 and MAVLink use NED (world) and FRD (body). Convert only at the MAVLink
  boundary, as MAVROS does: vectors ENU<->NED ``(x, y, z) -> (y, x, -z)``, body
  FLU<->FRD ``(x, y, z) -> (x, -y, -z)``, attitude
  ``q_NED_FRD = q_NED_ENU * q_ENU_FLU * q_FLU_FRD``.

Every quaternion function accepts numpy arrays of shape ``(..., 4)`` and
CasADi column vectors of length 4, so the NMPC and the simulator share them.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

GRAVITY_MPS2 = 9.81  # the paper's g; vehicle files may override it
E_Z = np.array([0.0, 0.0, 1.0])

_SQRT_HALF = math.sqrt(0.5)
# pi about (1, 1, 0)/sqrt(2): maps ENU vectors to NED and back (self-inverse).
Q_NED_ENU = np.array([0.0, _SQRT_HALF, _SQRT_HALF, 0.0])
# pi about x: maps FRD vectors to FLU and back (self-inverse).
Q_FLU_FRD = np.array([0.0, 1.0, 0.0, 0.0])


def _is_casadi(a: Any) -> bool:
    return type(a).__module__.startswith("casadi")


def _parts(q: Any, n: int) -> list[Any]:
    if _is_casadi(q):
        return [q[i] for i in range(n)]
    q = np.asarray(q, dtype=float)
    return [q[..., i] for i in range(n)]


def _stack(parts: list[Any]) -> Any:
    if any(_is_casadi(p) for p in parts):
        import casadi as ca

        return ca.vertcat(*parts)
    if all(getattr(p, "ndim", 1) == 0 for p in parts):  # one quaternion or vector: nothing to broadcast
        return np.array(parts)
    return np.stack(np.broadcast_arrays(*parts), axis=-1)


# Batches (numpy): the Hamilton product's 16 products q1[a] q2[b] with their signs, four per component, summed
# left to right as the formula below writes them (a - b is a + (-b) in IEEE arithmetic: the same bits)
_MUL_A = np.array([0, 1, 2, 3] * 4)
_MUL_B = np.array([0, 1, 2, 3, 1, 0, 3, 2, 2, 3, 0, 1, 3, 2, 1, 0])
_MUL_SIGN = np.array([1, -1, -1, -1, 1, 1, 1, -1, 1, -1, 1, 1, 1, 1, -1, 1], dtype=float)
# ... and R(q)'s nine entries, row by row, as 2 (a b + sign c d), the diagonal's 1 - 2 (a a + c c)
_ROT_A, _ROT_B = np.array([2, 1, 1, 1, 1, 2, 1, 2, 1]), np.array([2, 2, 3, 2, 1, 3, 3, 3, 1])
_ROT_C, _ROT_D = np.array([3, 0, 0, 0, 3, 0, 0, 0, 2]), np.array([3, 3, 2, 3, 3, 1, 2, 1, 2])
_ROT_SIGN = np.array([1, -1, 1, 1, 1, -1, -1, 1, 1], dtype=float)
_ROT_DIAGONAL = [0, 4, 8]


def _hamilton(w1, x1, y1, z1, w2, x2, y2, z2) -> list:
    return [
        w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
        w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
        w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
        w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
    ]


def _rotmat_rows(w, x, y, z) -> list:
    return [
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ]


# One quaternion (numpy): its parts as Python floats, whose arithmetic is numpy's float64 arithmetic, bit for bit.
def quat_multiply(q1: Any, q2: Any) -> Any:
    """Hamilton product ``q1 * q2``."""
    if not (_is_casadi(q1) or _is_casadi(q2)):
        a1, a2 = np.asarray(q1, dtype=float), np.asarray(q2, dtype=float)
        if a1.ndim > 1 or a2.ndim > 1:
            t = np.ascontiguousarray((a1[..., _MUL_A] * a2[..., _MUL_B]) * _MUL_SIGN)
            t = t.reshape(t.shape[:-1] + (4, 4))
            # C order, as np.stack gives it: a later einsum or matmul sums in an order that follows the strides
            return np.ascontiguousarray(((t[..., 0] + t[..., 1]) + t[..., 2]) + t[..., 3])
        if a1.shape == (4,) and a2.shape == (4,):
            return np.array(_hamilton(*a1.tolist(), *a2.tolist()))
    return _stack(_hamilton(*_parts(q1, 4), *_parts(q2, 4)))


def quat_conjugate(q: Any) -> Any:
    if not _is_casadi(q):
        a = np.asarray(q, dtype=float)
        if a.shape == (4,):
            w, x, y, z = a.tolist()
            return np.array([w, -x, -y, -z])
        if a.ndim > 1:
            out = a.copy()  # C order
            np.negative(out[..., 1:], out=out[..., 1:])
            return out
    w, x, y, z = _parts(q, 4)
    return _stack([w, -x, -y, -z])


def quat_normalize(q: Any) -> Any:
    if _is_casadi(q):
        import casadi as ca

        return q / ca.norm_2(q)
    q = np.asarray(q, dtype=float)
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def quat_to_rotmat(q: Any) -> Any:
    """Rotation matrix ``R(q)`` (body to world) of a unit quaternion, the paper's formula."""
    if not _is_casadi(q):
        a = np.asarray(q, dtype=float)
        if a.ndim > 1:
            m = 2 * (a[..., _ROT_A] * a[..., _ROT_B] + (a[..., _ROT_C] * a[..., _ROT_D]) * _ROT_SIGN)
            m[..., _ROT_DIAGONAL] = 1 - m[..., _ROT_DIAGONAL]
            return np.ascontiguousarray(m).reshape(a.shape[:-1] + (3, 3))  # C order (see quat_multiply)
        if a.shape == (4,):
            return np.array(_rotmat_rows(*a.tolist()))
    rows = _rotmat_rows(*_parts(q, 4))
    if _is_casadi(q):
        import casadi as ca

        return ca.vertcat(*[ca.horzcat(*r) for r in rows])
    if all(getattr(e, "ndim", 1) == 0 for r in rows for e in r):  # one attitude
        return np.array(rows)
    return np.stack([np.stack(np.broadcast_arrays(*r), axis=-1) for r in rows], axis=-2)


def quat_rotate(q: Any, v: Any) -> Any:
    """Rotate vector(s) ``v`` by ``q``: ``R(q) v``."""
    if _is_casadi(q) or _is_casadi(v):
        return quat_to_rotmat(q) @ v
    return np.einsum("...ij,...j->...i", quat_to_rotmat(q), np.asarray(v, dtype=float))


def quat_error(q: Any, q_ref: Any) -> Any:
    """Attitude error ``q_e = q * q_ref^-1`` with ``w_e >= 0`` (q and -q give the same error)."""
    q_e = quat_multiply(q, quat_conjugate(q_ref))
    w = _parts(q_e, 4)[0]
    if _is_casadi(q_e):
        import casadi as ca

        return q_e * ca.if_else(w >= 0, 1.0, -1.0)
    sign = np.where(np.asarray(w) >= 0, 1.0, -1.0)
    return q_e * sign[..., None]


def quat_error_vector(q: Any, q_ref: Any) -> Any:
    """``V(q_e)``: the vector part of :func:`quat_error`, the quantity the NMPC cost penalizes."""
    q_e = quat_error(q, q_ref)
    if _is_casadi(q_e):
        return q_e[1:4]
    return q_e[..., 1:4]


def quat_from_axis_angle(axis: Any, angle_rad: Any) -> np.ndarray:
    axis = np.asarray(axis, dtype=float)
    axis = axis / np.linalg.norm(axis, axis=-1, keepdims=True)
    half = 0.5 * np.asarray(angle_rad, dtype=float)
    return np.concatenate([np.cos(half)[..., None], np.sin(half)[..., None] * axis], axis=-1)


def quat_from_euler(roll_rad: Any, pitch_rad: Any, yaw_rad: Any) -> np.ndarray:
    """Quaternion of intrinsic Z-Y-X (yaw, pitch, roll) angles."""
    cr, sr = np.cos(0.5 * np.asarray(roll_rad)), np.sin(0.5 * np.asarray(roll_rad))
    cp, sp = np.cos(0.5 * np.asarray(pitch_rad)), np.sin(0.5 * np.asarray(pitch_rad))
    cy, sy = np.cos(0.5 * np.asarray(yaw_rad)), np.sin(0.5 * np.asarray(yaw_rad))
    return _stack(
        [
            cr * cp * cy + sr * sp * sy,
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
        ]
    )


def quat_to_euler(q: Any) -> np.ndarray:
    """Roll, pitch, yaw (Z-Y-X) in rad, shape ``(..., 3)``."""
    w, x, y, z = _parts(q, 4)
    roll = np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2 * (w * y - z * x), -1.0, 1.0))
    yaw = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return np.stack([roll, pitch, yaw], axis=-1)


def quat_from_rotmat(R: Any) -> np.ndarray:
    """Unit quaternion (w >= 0) of rotation matrices of shape ``(..., 3, 3)``."""
    R = np.asarray(R, dtype=float)
    flat = R.reshape(-1, 3, 3)
    out = np.empty((flat.shape[0], 4))
    for i, m in enumerate(flat):
        tr = m[0, 0] + m[1, 1] + m[2, 2]
        if tr > 0:
            s = 2.0 * math.sqrt(tr + 1.0)
            out[i] = [0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s]
        elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
            s = 2.0 * math.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
            out[i] = [(m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s]
        elif m[1, 1] > m[2, 2]:
            s = 2.0 * math.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
            out[i] = [(m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s]
        else:
            s = 2.0 * math.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
            out[i] = [(m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s]
    out *= np.where(out[:, :1] < 0, -1.0, 1.0)
    return out.reshape(R.shape[:-2] + (4,))


def quat_slerp(q0: np.ndarray, q1: np.ndarray, s: Any) -> np.ndarray:
    """Spherical linear interpolation between unit quaternions, ``s`` in [0, 1] (broadcasts)."""
    q0 = np.asarray(q0, dtype=float)
    q1 = np.asarray(q1, dtype=float)
    s = np.asarray(s, dtype=float)[..., None]
    dot = np.sum(q0 * q1, axis=-1, keepdims=True)
    q1 = np.where(dot < 0, -q1, q1)
    dot = np.abs(dot)
    theta = np.arccos(np.clip(dot, -1.0, 1.0))
    sin_theta = np.sin(theta)
    small = sin_theta < 1e-9
    safe = np.where(small, 1.0, sin_theta)
    w0 = np.where(small, 1.0 - s, np.sin((1.0 - s) * theta) / safe)
    w1 = np.where(small, s, np.sin(s * theta) / safe)
    return quat_normalize(w0 * q0 + w1 * q1)


def quat_integrate(q: np.ndarray, omega_B_radps: np.ndarray, dt_s: float) -> np.ndarray:
    """Exact update of ``q`` for a constant body rate over ``dt_s`` (right multiplication)."""
    omega = np.asarray(omega_B_radps, dtype=float)
    angle = np.linalg.norm(omega) * dt_s
    if angle < 1e-12:
        dq = np.array([1.0, *(0.5 * dt_s * omega)])
    else:
        dq = quat_from_axis_angle(omega, angle)
    return quat_normalize(quat_multiply(q, dq))


# --- ENU/NED and FLU/FRD, as MAVROS converts them -------------------------------------------


def enu_to_ned(v: Any) -> np.ndarray:
    """World vector(s) ENU -> NED: ``(x, y, z) -> (y, x, -z)``. Self-inverse."""
    out = np.asarray(v, dtype=float)[..., [1, 0, 2]]
    np.negative(out[..., 2], out=out[..., 2])
    return out


ned_to_enu = enu_to_ned


def flu_to_frd(v: Any) -> np.ndarray:
    """Body vector(s) FLU -> FRD: ``(x, y, z) -> (x, -y, -z)``. Self-inverse."""
    out = np.array(v, dtype=float)
    np.negative(out[..., 1:], out=out[..., 1:])
    return out


frd_to_flu = flu_to_frd


def quat_enu_flu_to_ned_frd(q_enu_flu: Any) -> np.ndarray:
    """Attitude body(FLU)->world(ENU) to body(FRD)->world(NED)."""
    return quat_multiply(quat_multiply(Q_NED_ENU, q_enu_flu), Q_FLU_FRD)


def quat_ned_frd_to_enu_flu(q_ned_frd: Any) -> np.ndarray:
    """Attitude body(FRD)->world(NED) to body(FLU)->world(ENU) (the same two pi rotations)."""
    return quat_multiply(quat_multiply(Q_NED_ENU, q_ned_frd), Q_FLU_FRD)
