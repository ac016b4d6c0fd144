"""A ULog writer for test fixtures: PX4 logs of the v1.13, v1.14 and v1.15 message sets.

Follows the ULog file format spec (PX4 docs, "ULog File Format"): the 16-byte
header (magic, version 1, start timestamp), a flag-bits message, format
definitions ('F'), parameters ('P'), add-logged-message subscriptions ('A') and
packed data messages ('D'), each message prefixed by ``uint16 size, uint8 type``.

The topics' fields follow PX4's message definitions (``msg/*.msg``) of each
version, in the order PX4's logger writes them (fields sorted by size, padded
to 8 bytes; the logger leaves out a topic's trailing padding): v1.13 logs
``vehicle_odometry`` with ``x, y, z``, ``vx ...``, ``rollspeed ...`` and
``local_frame`` (NED = 0); v1.14 and v1.15 with
``position[3]``, ``velocity[3]``, ``angular_velocity[3]`` and ``pose_frame``
(NED = 1). Motor commands: ``actuator_motors.control`` (v1.13 and later: the
normalized thrust each motor is asked for, before the output driver inverts
``THR_MDL_FAC``) or ``actuator_outputs.output`` (the PWM each output sends, its
motor given by ``PWM_MAIN_FUNCn`` = 101 + motor index).
"""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np

from ndp_cli.logs.streams import VehicleStreams
from ndp_cli.model.frames import enu_to_ned, flu_to_frd, quat_enu_flu_to_ned_frd, quat_rotate

MAGIC = b"ULog\x01\x12\x35"
_TYPES = {"uint64_t": "Q", "int64_t": "q", "double": "d", "float": "f", "uint32_t": "I", "int32_t": "i",
          "uint16_t": "H", "int16_t": "h", "uint8_t": "B", "int8_t": "b", "bool": "?"}

# (type, name, count): PX4's fields in logged order (by size, then as declared), with its padding
_ESC_REPORT = [("uint64_t", "timestamp", 1), ("uint32_t", "esc_errorcount", 1), ("int32_t", "esc_rpm", 1),
               ("float", "esc_voltage", 1), ("float", "esc_current", 1), ("float", "esc_temperature", 1),
               ("uint16_t", "failures", 1), ("uint8_t", "esc_address", 1), ("uint8_t", "esc_cmdcount", 1),
               ("uint8_t", "esc_state", 1), ("uint8_t", "actuator_function", 1), ("int8_t", "esc_power", 1),
               ("uint8_t", "_padding0", 1)]
_COMMON = {
    "vehicle_local_position": [
        ("uint64_t", "timestamp", 1), ("uint64_t", "timestamp_sample", 1), ("uint64_t", "ref_timestamp", 1),
        ("double", "ref_lat", 1), ("double", "ref_lon", 1), ("float", "x", 1), ("float", "y", 1), ("float", "z", 1),
        ("float", "delta_xy", 2), ("float", "delta_z", 1), ("float", "vx", 1), ("float", "vy", 1), ("float", "vz", 1),
        ("float", "z_deriv", 1), ("float", "delta_vxy", 2), ("float", "delta_vz", 1), ("float", "ax", 1),
        ("float", "ay", 1), ("float", "az", 1), ("float", "heading", 1), ("float", "delta_heading", 1),
        ("float", "ref_alt", 1), ("float", "dist_bottom", 1), ("float", "eph", 1), ("float", "epv", 1),
        ("float", "evh", 1), ("float", "evv", 1), ("float", "vxy_max", 1), ("float", "vz_max", 1),
        ("float", "hagl_min", 1), ("float", "hagl_max", 1), ("bool", "xy_valid", 1), ("bool", "z_valid", 1),
        ("bool", "v_xy_valid", 1), ("bool", "v_z_valid", 1), ("uint8_t", "xy_reset_counter", 1),
        ("uint8_t", "z_reset_counter", 1), ("uint8_t", "vxy_reset_counter", 1), ("uint8_t", "vz_reset_counter", 1),
        ("uint8_t", "heading_reset_counter", 1), ("bool", "xy_global", 1), ("bool", "z_global", 1),
        ("bool", "dist_bottom_valid", 1), ("uint8_t", "dist_bottom_sensor_bitfield", 1),
        ("uint8_t", "_padding0", 3)],
    "vehicle_attitude": [
        ("uint64_t", "timestamp", 1), ("uint64_t", "timestamp_sample", 1), ("float", "q", 4),
        ("float", "delta_q_reset", 4), ("uint8_t", "quat_reset_counter", 1), ("uint8_t", "_padding0", 7)],
    "vehicle_angular_velocity": [
        ("uint64_t", "timestamp", 1), ("uint64_t", "timestamp_sample", 1), ("float", "xyz", 3),
        ("float", "xyz_derivative", 3)],
    "sensor_combined": [
        ("uint64_t", "timestamp", 1), ("float", "gyro_rad", 3), ("uint32_t", "gyro_integral_dt", 1),
        ("int32_t", "accelerometer_timestamp_relative", 1), ("float", "accelerometer_m_s2", 3),
        ("uint32_t", "accelerometer_integral_dt", 1), ("uint8_t", "accelerometer_clipping", 1),
        ("uint8_t", "gyro_clipping", 1), ("uint8_t", "accel_calibration_count", 1),
        ("uint8_t", "gyro_calibration_count", 1), ("uint8_t", "_padding0", 4)],
    "battery_status": [
        ("uint64_t", "timestamp", 1), ("float", "voltage_v", 1), ("float", "current_a", 1),
        ("float", "current_average_a", 1), ("float", "discharged_mah", 1), ("float", "remaining", 1),
        ("float", "scale", 1), ("float", "time_remaining_s", 1), ("float", "temperature", 1),
        ("uint16_t", "capacity", 1), ("uint8_t", "cell_count", 1), ("bool", "connected", 1),
        ("uint8_t", "source", 1), ("uint8_t", "priority", 1), ("uint8_t", "id", 1), ("uint8_t", "_padding0", 5)],
    "esc_report": _ESC_REPORT,
    "esc_status": [
        ("uint64_t", "timestamp", 1), ("uint16_t", "counter", 1), ("uint8_t", "esc_count", 1),
        ("uint8_t", "esc_connectiontype", 1), ("uint8_t", "esc_online_flags", 1), ("uint8_t", "esc_armed_flags", 1),
        ("uint8_t", "_padding0", 2), ("esc_report", "esc", 8)],
    "actuator_motors": [
        ("uint64_t", "timestamp", 1), ("uint64_t", "timestamp_sample", 1), ("float", "control", 12),
        ("uint16_t", "reversible_flags", 1), ("uint8_t", "_padding0", 6)],
    "actuator_outputs": [
        ("uint64_t", "timestamp", 1), ("float", "output", 16), ("uint32_t", "noutputs", 1),
        ("uint8_t", "_padding0", 4)],
    "vehicle_rates_setpoint": [
        ("uint64_t", "timestamp", 1), ("float", "roll", 1), ("float", "pitch", 1), ("float", "yaw", 1),
        ("float", "thrust_body", 3), ("bool", "reset_integral", 1), ("uint8_t", "_padding0", 3)],
}
_ODOMETRY = {
    "1.13": [
        ("uint64_t", "timestamp", 1), ("uint64_t", "timestamp_sample", 1), ("float", "x", 1), ("float", "y", 1),
        ("float", "z", 1), ("float", "q", 4), ("float", "q_offset", 4), ("float", "pose_covariance", 21),
        ("float", "vx", 1), ("float", "vy", 1), ("float", "vz", 1), ("float", "rollspeed", 1),
        ("float", "pitchspeed", 1), ("float", "yawspeed", 1), ("float", "velocity_covariance", 21),
        ("uint8_t", "local_frame", 1), ("uint8_t", "velocity_frame", 1), ("uint8_t", "reset_counter", 1),
        ("uint8_t", "_padding0", 5)],
    "1.14": [
        ("uint64_t", "timestamp", 1), ("uint64_t", "timestamp_sample", 1), ("float", "position", 3),
        ("float", "q", 4), ("float", "velocity", 3), ("float", "angular_velocity", 3),
        ("float", "position_variance", 3), ("float", "orientation_variance", 3), ("float", "velocity_variance", 3),
        ("uint8_t", "pose_frame", 1), ("uint8_t", "velocity_frame", 1), ("uint8_t", "reset_counter", 1),
        ("int8_t", "quality", 1), ("uint8_t", "_padding0", 4)],
}
_ODOMETRY["1.15"] = _ODOMETRY["1.14"]
VERSIONS = ("1.13", "1.14", "1.15")


def _msg(kind: str, payload: bytes) -> bytes:
    return struct.pack("<HB", len(payload), ord(kind)) + payload


def _us(t_s: np.ndarray) -> np.ndarray:
    return np.round(np.asarray(t_s) * 1e6).astype(np.uint64)


def _format(name: str, fields: list) -> bytes:
    parts = [f"{t}[{n}] {f}" if n > 1 else f"{t} {f}" for t, f, n in fields]
    return f"{name}:{';'.join(parts)};".encode()


_NP = {"uint64_t": "<u8", "int64_t": "<i8", "double": "<f8", "float": "<f4", "uint32_t": "<u4", "int32_t": "<i4",
       "uint16_t": "<u2", "int16_t": "<i2", "uint8_t": "u1", "int8_t": "i1", "bool": "u1"}


def _flat(fields: list, formats: dict, prefix: str = "") -> list[tuple[str, str]]:
    """(name, numpy dtype) of every scalar in the packed layout, nested types and arrays flattened."""
    out = []
    for t, f, n in fields:
        for j in range(n):
            name = f"{prefix}{f}[{j}]" if n > 1 else f"{prefix}{f}"
            if t in formats:
                out += _flat(formats[t], formats, name + ".")
            else:
                out.append((name, _NP[t]))
    return out


def _rows(fields: list, values: dict, n: int, formats: dict) -> np.ndarray:
    """``n`` packed samples, (n, size) bytes; ``values[name]`` is (n,) or (n, count); missing fields are zero."""
    flat = _flat(fields, formats)
    arr = np.zeros(n, dtype=np.dtype([(f"f{k}", d) for k, (_, d) in enumerate(flat)]))
    index = {name: k for k, (name, _) in enumerate(flat)}
    for name, v in values.items():
        v = np.asarray(v)
        if v.ndim == 1 and name in index:
            arr[f"f{index[name]}"] = v
        elif v.ndim == 2:
            for j in range(v.shape[1]):
                if f"{name}[{j}]" in index:
                    arr[f"f{index[f'{name}[{j}]']}"] = v[:, j]
    return arr.view(np.uint8).reshape(n, -1)


def _param(name: str, value: float | int) -> bytes:
    kind = "float" if isinstance(value, float) else "int32_t"
    key = f"{kind} {name}".encode()
    return bytes([len(key)]) + key + struct.pack("<f" if kind == "float" else "<i", value)


def write_ulog(
    path: Path,
    vs: VehicleStreams,
    version: str = "1.14",
    *,
    odometry: bool = True,
    motors: str | None = None,
    motor_t_s: np.ndarray | None = None,
    motor_values: np.ndarray | None = None,
    params: dict | None = None,
) -> Path:
    """Write one vehicle's streams as PX4 of ``version`` logs them (NED / FRD).

    ``odometry``: ``vehicle_odometry``, else ``vehicle_local_position`` + ``vehicle_attitude`` +
    ``vehicle_angular_velocity``. ``motors``: ``"actuator_motors"`` or ``"actuator_outputs"`` with
    ``motor_values`` (n, k) at ``motor_t_s`` (controls in [0, 1], or output values).
    """
    if version not in VERSIONS:
        raise ValueError(version)
    formats = dict(_COMMON) | {"vehicle_odometry": _ODOMETRY[version]}
    for name, fields in formats.items():  # a topic's trailing padding is not logged (a nested type's is)
        if name != "esc_report":
            while fields[-1][1].startswith("_padding"):
                fields = fields[:-1]
            formats[name] = fields
    o = vs.odometry
    q_ned = quat_enu_flu_to_ned_frd(o.q_WB)
    p_ned = enu_to_ned(o.position_W_m)
    v_ned = enu_to_ned(quat_rotate(o.q_WB, o.velocity_B_mps))
    w_frd = flu_to_frd(o.omega_B_radps)
    data: dict[str, tuple[np.ndarray, dict]] = {}
    if odometry:
        if version == "1.13":
            vals = {"x": p_ned[:, 0], "y": p_ned[:, 1], "z": p_ned[:, 2], "q": q_ned, "vx": v_ned[:, 0],
                    "vy": v_ned[:, 1], "vz": v_ned[:, 2], "rollspeed": w_frd[:, 0], "pitchspeed": w_frd[:, 1],
                    "yawspeed": w_frd[:, 2], "local_frame": np.zeros(len(o.t_s)),
                    "velocity_frame": np.zeros(len(o.t_s))}
        else:
            vals = {"position": p_ned, "q": q_ned, "velocity": v_ned, "angular_velocity": w_frd,
                    "pose_frame": np.ones(len(o.t_s)), "velocity_frame": np.ones(len(o.t_s))}
        data["vehicle_odometry"] = (o.t_s, vals)
    else:
        data["vehicle_local_position"] = (o.t_s, {"x": p_ned[:, 0], "y": p_ned[:, 1], "z": p_ned[:, 2],
                                                  "vx": v_ned[:, 0], "vy": v_ned[:, 1], "vz": v_ned[:, 2],
                                                  "xy_valid": np.ones(len(o.t_s)), "z_valid": np.ones(len(o.t_s))})
        data["vehicle_attitude"] = (o.t_s, {"q": q_ned})
        data["vehicle_angular_velocity"] = (o.t_s, {"xyz": w_frd})
    if vs.esc is not None:
        rpm = {f"esc[{i}].esc_rpm": vs.esc.rpm[:, i] for i in range(4)}
        rpm |= {f"esc[{i}].esc_voltage": np.full(len(vs.esc.t_s), 15.0) for i in range(4)}
        data["esc_status"] = (vs.esc.t_s, rpm | {"esc_count": np.full(len(vs.esc.t_s), 4)})
    if vs.imu is not None:
        data["sensor_combined"] = (vs.imu.t_s, {"gyro_rad": flu_to_frd(vs.imu.omega_B_radps),
                                                "accelerometer_m_s2": flu_to_frd(vs.imu.specific_force_B_mps2)})
    if vs.battery is not None:
        data["battery_status"] = (vs.battery.t_s, {"voltage_v": vs.battery.voltage_v,
                                                   "connected": np.ones(len(vs.battery.t_s))})
    if vs.setpoint is not None:
        r = flu_to_frd(vs.setpoint.body_rate_B_radps)
        thrust = np.zeros((len(vs.setpoint.t_s), 3))
        thrust[:, 2] = -np.asarray(vs.setpoint.thrust_normalized)
        data["vehicle_rates_setpoint"] = (vs.setpoint.t_s, {"roll": r[:, 0], "pitch": r[:, 1], "yaw": r[:, 2],
                                                            "thrust_body": thrust})
    if motors == "actuator_motors":
        data["actuator_motors"] = (motor_t_s, {"control": motor_values})
    elif motors == "actuator_outputs":
        n = motor_values.shape[1]
        data["actuator_outputs"] = (motor_t_s, {"output": motor_values, "noutputs": np.full(len(motor_t_s), n)})
    elif motors is not None:
        raise ValueError(motors)

    out = bytearray(MAGIC + bytes([1]) + struct.pack("<Q", 0))
    out += _msg("B", bytes(8) + bytes(8) + bytes(24))
    for name in ["esc_report", *data]:
        out += _msg("F", _format(name, formats[name]))
    for name, value in (params or {}).items():
        out += _msg("P", _param(name, value))
    topics = list(data)
    for msg_id, name in enumerate(topics):
        out += _msg("A", struct.pack("<BH", 0, msg_id) + name.encode())
    records: list[tuple[int, int, bytes]] = []
    for mid, name in enumerate(topics):
        t_s, vals = data[name]
        stamps = _us(t_s)
        rows = _rows(formats[name], {"timestamp": stamps, "timestamp_sample": stamps} | vals, len(stamps), formats)
        head = struct.pack("<HBH", rows.shape[1] + 2, ord("D"), mid)
        records += [(int(t), mid, head + row.tobytes()) for t, row in zip(stamps, rows, strict=True)]
    records.sort(key=lambda r: (r[0], r[1]))
    out += b"".join(body for _, _, body in records)
    path.write_bytes(bytes(out))
    return path
