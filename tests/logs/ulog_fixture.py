"""A minimal ULog writer for test fixtures (pyulog has no writer).

Follows the ULog file format spec (PX4 docs, "ULog File Format"): the 16-byte
header (magic, version 1, start timestamp), a flag-bits message, format
definitions ('F'), add-logged-message subscriptions ('A') and packed data
messages ('D'), each message prefixed by ``uint16 size, uint8 type``.
"""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np

from ndp_cli.logs.streams import VehicleStreams
from ndp_cli.model.frames import enu_to_ned, flu_to_frd, quat_enu_flu_to_ned_frd, quat_rotate

MAGIC = b"ULog\x01\x12\x35"

FORMATS = {
    "vehicle_odometry": "uint64_t timestamp;uint64_t timestamp_sample;uint8_t pose_frame;float[3] position;"
    "float[4] q;uint8_t velocity_frame;float[3] velocity;float[3] angular_velocity;",
    "esc_report": "uint64_t timestamp;int32_t esc_rpm;float esc_voltage;",
    "esc_status": "uint64_t timestamp;uint8_t esc_count;esc_report[4] esc;",
    "sensor_combined": "uint64_t timestamp;float[3] gyro_rad;float[3] accelerometer_m_s2;",
    "battery_status": "uint64_t timestamp;float voltage_v;",
}


def _msg(kind: str, payload: bytes) -> bytes:
    return struct.pack("<HB", len(payload), ord(kind)) + payload


def _us(t_s: np.ndarray) -> np.ndarray:
    return np.round(np.asarray(t_s) * 1e6).astype(np.uint64)


def write_ulog(path: Path, vs: VehicleStreams) -> Path:
    """Write one vehicle's streams as PX4 topics (NED / FRD), as PX4 logs them."""
    out = bytearray(MAGIC + bytes([1]) + struct.pack("<Q", 0))
    out += _msg("B", bytes(8) + bytes(8) + bytes(24))
    for name, fmt in FORMATS.items():
        out += _msg("F", f"{name}:{fmt}".encode())
    topics = ["vehicle_odometry"]
    if vs.esc is not None:
        topics.append("esc_status")
    if vs.imu is not None:
        topics.append("sensor_combined")
    if vs.battery is not None:
        topics.append("battery_status")
    for msg_id, name in enumerate(topics):
        out += _msg("A", struct.pack("<BH", 0, msg_id) + name.encode())

    records: list[tuple[int, int, bytes]] = []
    o = vs.odometry
    q_ned = quat_enu_flu_to_ned_frd(o.q_WB)
    p_ned = enu_to_ned(o.position_W_m)
    v_ned = enu_to_ned(quat_rotate(o.q_WB, o.velocity_B_mps))
    w_frd = flu_to_frd(o.omega_B_radps)
    for k, t in enumerate(_us(o.t_s)):
        body = struct.pack("<QQB", t, t, 1) + struct.pack("<3f", *p_ned[k]) + struct.pack("<4f", *q_ned[k])
        body += struct.pack("<B", 1) + struct.pack("<3f", *v_ned[k]) + struct.pack("<3f", *w_frd[k])
        records.append((int(t), 0, body))
    if vs.esc is not None:
        mid = topics.index("esc_status")
        for k, t in enumerate(_us(vs.esc.t_s)):
            body = struct.pack("<QB", t, 4)
            for i in range(4):
                body += struct.pack("<Qif", t, int(vs.esc.rpm[k, i]), 15.0)
            records.append((int(t), mid, body))
    if vs.imu is not None:
        mid = topics.index("sensor_combined")
        gyro, acc = flu_to_frd(vs.imu.omega_B_radps), flu_to_frd(vs.imu.specific_force_B_mps2)
        for k, t in enumerate(_us(vs.imu.t_s)):
            records.append((int(t), mid, struct.pack("<Q3f3f", t, *gyro[k], *acc[k])))
    if vs.battery is not None:
        mid = topics.index("battery_status")
        for k, t in enumerate(_us(vs.battery.t_s)):
            records.append((int(t), mid, struct.pack("<Qf", t, vs.battery.voltage_v[k])))
    records.sort(key=lambda r: (r[0], r[1]))
    for _, mid, body in records:
        out += _msg("D", struct.pack("<H", mid) + body)
    path.write_bytes(bytes(out))
    return path
