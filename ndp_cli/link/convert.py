"""Conversions at the MAVLink boundary, as MAVROS makes them (ENU/FLU inside, NED/FRD on the wire)."""

from __future__ import annotations

import numpy as np

from ndp_cli.model.frames import (
    enu_to_ned,
    flu_to_frd,
    frd_to_flu,
    ned_to_enu,
    quat_enu_flu_to_ned_frd,
    quat_ned_frd_to_enu_flu,
)

__all__ = [
    "enu_to_ned",
    "ned_to_enu",
    "flu_to_frd",
    "frd_to_flu",
    "quat_enu_flu_to_ned_frd",
    "quat_ned_frd_to_enu_flu",
    "attitude_q_to_wire",
    "attitude_q_from_wire",
]


def attitude_q_to_wire(q_enu_flu: np.ndarray) -> list[float]:
    """ENU/FLU attitude -> MAVLink q [w, x, y, z] (FRD body to NED world), w >= 0."""
    q = quat_enu_flu_to_ned_frd(np.asarray(q_enu_flu, dtype=float))
    if q[0] < 0:
        q = -q
    return [float(v) for v in q]


def attitude_q_from_wire(q_ned_frd) -> np.ndarray:
    """MAVLink q (FRD body to NED world) -> ENU/FLU attitude, w >= 0."""
    q = quat_ned_frd_to_enu_flu(np.asarray(q_ned_frd, dtype=float))
    return -q if q[0] < 0 else q
