"""PX4 ULog (.ulg) logs through pyulog, converted from NED/FRD to ENU/FLU.

Odometry from ``vehicle_odometry`` (position NED, q FRD->NED, velocity in NED or
body FRD per ``velocity_frame``, angular velocity FRD), or else from
``vehicle_local_position`` + ``vehicle_attitude`` (+ ``vehicle_angular_velocity``
or the gyro of ``sensor_combined`` for the body rates). ESC rpm from
``esc_status``, IMU specific force from ``sensor_combined``, voltage from
``battery_status``. Times: ``timestamp_sample`` where logged, else ``timestamp``
(microseconds). One vehicle per file, named after the file (``uav0.ulg`` -> ``uav0``).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ndp_cli.errors import InputDataError
from ndp_cli.logs.source import LogSource, TopicUse
from ndp_cli.logs.streams import BatteryStream, EscStream, ImuStream, OdometryStream, VehicleStreams
from ndp_cli.model.frames import frd_to_flu, ned_to_enu, quat_conjugate, quat_ned_frd_to_enu_flu, quat_rotate

MESSAGES = (
    "vehicle_odometry",
    "vehicle_local_position",
    "vehicle_attitude",
    "vehicle_angular_velocity",
    "esc_status",
    "sensor_combined",
    "battery_status",
)
VELOCITY_FRAME_NED, VELOCITY_FRAME_FRD, VELOCITY_FRAME_BODY_FRD = 1, 2, 3


def _cols(data: dict, names: list[str], topic: str, path: Path) -> np.ndarray:
    missing = [n for n in names if n not in data]
    if missing:
        raise InputDataError(f"ULog message '{topic}' lacks fields {missing}", path=path)
    return np.stack([np.asarray(data[n], dtype=np.float64) for n in names], axis=1)


def _time(data: dict) -> np.ndarray:
    key = "timestamp_sample" if "timestamp_sample" in data else "timestamp"
    return np.asarray(data[key], dtype=np.float64) * 1e-6


def read_ulog(path: str | Path) -> LogSource:
    path = Path(path)
    try:
        from pyulog import ULog

        ulog = ULog(str(path), message_name_filter_list=list(MESSAGES))
    except Exception as exc:  # noqa: BLE001 - pyulog raises many kinds on corrupt files
        raise InputDataError(f"cannot read ULog ({type(exc).__name__}: {exc})", path=path) from exc
    present = {}
    for d in ulog.data_list:
        if d.multi_id == 0:
            present[d.name] = d.data
    ns = path.stem
    used = []

    def use(topic: str, stream: str) -> None:
        used.append(TopicUse(topic, f"px4:{topic}", ns, stream, len(present[topic]["timestamp"])))

    if "vehicle_odometry" in present:
        d = present["vehicle_odometry"]
        t = _time(d)
        q = quat_ned_frd_to_enu_flu(_cols(d, [f"q[{i}]" for i in range(4)], "vehicle_odometry", path))
        p = ned_to_enu(_cols(d, [f"position[{i}]" for i in range(3)], "vehicle_odometry", path))
        vel = _cols(d, [f"velocity[{i}]" for i in range(3)], "vehicle_odometry", path)
        frame = np.asarray(d.get("velocity_frame", np.full(len(t), VELOCITY_FRAME_NED)))
        v_B = np.where(
            (frame == VELOCITY_FRAME_BODY_FRD)[:, None],
            frd_to_flu(vel),
            quat_rotate(quat_conjugate(q), ned_to_enu(vel)),
        )
        w = frd_to_flu(_cols(d, [f"angular_velocity[{i}]" for i in range(3)], "vehicle_odometry", path))
        odometry = OdometryStream(t, p, q, v_B, w)
        use("vehicle_odometry", "odometry")
    elif "vehicle_local_position" in present and "vehicle_attitude" in present:
        lp, att = present["vehicle_local_position"], present["vehicle_attitude"]
        t = _time(lp)
        p = ned_to_enu(_cols(lp, ["x", "y", "z"], "vehicle_local_position", path))
        v_W = ned_to_enu(_cols(lp, ["vx", "vy", "vz"], "vehicle_local_position", path))
        t_att = _time(att)
        q_att = quat_ned_frd_to_enu_flu(_cols(att, [f"q[{i}]" for i in range(4)], "vehicle_attitude", path))
        from ndp_cli.model.frames import quat_slerp

        j = np.clip(np.searchsorted(t_att, t) - 1, 0, max(len(t_att) - 2, 0))
        s = np.clip((t - t_att[j]) / np.maximum(t_att[np.minimum(j + 1, len(t_att) - 1)] - t_att[j], 1e-9), 0, 1)
        q = quat_slerp(q_att[j], q_att[np.minimum(j + 1, len(t_att) - 1)], s)
        if "vehicle_angular_velocity" in present:
            av = present["vehicle_angular_velocity"]
            t_w, w_src = _time(av), _cols(av, ["xyz[0]", "xyz[1]", "xyz[2]"], "vehicle_angular_velocity", path)
            use("vehicle_angular_velocity", "odometry")
        elif "sensor_combined" in present:
            sc = present["sensor_combined"]
            t_w, w_src = _time(sc), _cols(sc, [f"gyro_rad[{i}]" for i in range(3)], "sensor_combined", path)
        else:
            raise InputDataError("ULog has no body rates (vehicle_angular_velocity or sensor_combined)", path=path)
        w = frd_to_flu(np.stack([np.interp(t, t_w, w_src[:, i]) for i in range(3)], axis=1))
        odometry = OdometryStream(t, p, q, quat_rotate(quat_conjugate(q), v_W), w)
        use("vehicle_local_position", "odometry")
        use("vehicle_attitude", "odometry")
    else:
        raise InputDataError(
            "ULog has neither vehicle_odometry nor vehicle_local_position + vehicle_attitude; messages present: "
            + (", ".join(sorted(present)) or "none"),
            path=path,
        )
    esc = imu = battery = None
    if "esc_status" in present:
        d = present["esc_status"]
        esc = EscStream(_time(d), _cols(d, [f"esc[{i}].esc_rpm" for i in range(4)], "esc_status", path))
        use("esc_status", "esc")
    if "sensor_combined" in present:
        d = present["sensor_combined"]
        t_i = _time(d)
        f = frd_to_flu(_cols(d, [f"accelerometer_m_s2[{i}]" for i in range(3)], "sensor_combined", path))
        gyro = frd_to_flu(_cols(d, [f"gyro_rad[{i}]" for i in range(3)], "sensor_combined", path))
        q_i = np.tile([1.0, 0.0, 0.0, 0.0], (len(t_i), 1))
        imu = ImuStream(t_i, q_i, gyro, f)
        use("sensor_combined", "imu")
    if "battery_status" in present:
        d = present["battery_status"]
        battery = BatteryStream(_time(d), np.asarray(d["voltage_v"], dtype=np.float64))
        use("battery_status", "battery")
    streams = (VehicleStreams(ns, odometry, esc=esc, imu=imu, battery=battery),)
    return LogSource(path, "ulog", streams, tuple(used), tuple(sorted(present)))
