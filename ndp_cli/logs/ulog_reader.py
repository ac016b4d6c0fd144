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


# pyulog steps over a damaged message one byte at a time, and in the definitions section it can seek
# back before a message whose size runs past the end of the file and parse the same bytes forever. A
# healthy log is read about once; the reader refuses to read more than this many times the file's size.
READ_BUDGET_FILE_SIZES = 16
READ_BUDGET_MIN_BYTES = 16 << 20


class _Stalled(Exception):
    """pyulog read past the budget: the parser is going round a damaged part of the file."""

    def __init__(self, furthest: int):
        super().__init__(furthest)
        self.furthest = furthest


class _BoundedFile:
    """A read-only file that raises :class:`_Stalled` once ``budget`` bytes have been read from it in all."""

    def __init__(self, path: Path, budget: int):
        self._fh = open(path, "rb")  # noqa: SIM115 - pyulog closes it
        self._budget = budget
        self._read = 0
        self._furthest = 0

    def read(self, n: int = -1) -> bytes:
        data = self._fh.read(n)
        self._read += len(data)
        self._furthest = max(self._furthest, self._fh.tell())
        if self._read > self._budget:
            raise _Stalled(self._furthest)
        return data

    def seek(self, offset: int, whence: int = 0) -> int:
        return self._fh.seek(offset, whence)

    def tell(self) -> int:
        return self._fh.tell()

    def close(self) -> None:
        self._fh.close()


def _parse(path: Path) -> tuple[object, list[str]]:
    """The pyulog ``ULog`` of ``path`` (read with a progress bound) and notes on what it skipped."""
    import contextlib
    import io

    from pyulog import ULog

    size = path.stat().st_size
    budget = max(READ_BUDGET_FILE_SIZES * size, READ_BUDGET_MIN_BYTES)
    printed = io.StringIO()  # pyulog prints its corruption warnings; they become a note
    handle = _BoundedFile(path, budget)
    try:
        with contextlib.redirect_stdout(printed):
            ulog = ULog(handle, message_name_filter_list=list(MESSAGES))
    except _Stalled as stall:
        where = f" (it got no further than byte {stall.furthest})" if stall.furthest < size else ""
        raise InputDataError(
            f"damaged ULog: the parser read the {size}-byte file {READ_BUDGET_FILE_SIZES} times over without "
            f"finishing{where}; cut the log before the damage or copy it again",
            path=path,
        ) from None
    finally:
        handle.close()
    notes = []
    if getattr(ulog, "file_corruption", False) or "corruption" in printed.getvalue():
        notes.append("file corruption detected: damaged messages were skipped")
    return ulog, notes


def read_ulog(path: str | Path) -> LogSource:
    path = Path(path)
    try:
        ulog, notes = _parse(path)
    except InputDataError:
        raise
    except OSError as exc:
        raise InputDataError(f"cannot open ULog ({exc.strerror or type(exc).__name__})", path=path) from exc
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
    return LogSource(path, "ulog", streams, tuple(used), tuple(sorted(present)), tuple(notes))
