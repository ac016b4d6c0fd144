"""PX4 ULog (.ulg) logs through pyulog, converted from NED/FRD to ENU/FLU.

Topic and field names of PX4 v1.13 to v1.15. Odometry from ``vehicle_odometry``
(position NED, q FRD->NED, velocity in NED or body FRD per ``velocity_frame``,
angular velocity FRD; v1.13's ``x, y, z``, ``vx ..``, ``rollspeed ..`` or
v1.14's ``position[3]``, ``velocity[3]``, ``angular_velocity[3]``), or else from
``vehicle_local_position`` + ``vehicle_attitude`` (+ ``vehicle_angular_velocity``
or the gyro of ``sensor_combined`` for the body rates). ESC rpm from
``esc_status``, IMU specific force from ``sensor_combined``, voltage from
``battery_status``, the commanded body rates and collective thrust from
``vehicle_rates_setpoint``. Times: ``timestamp_sample`` where logged, else
``timestamp`` (microseconds). One vehicle per file, named after the file
(``uav0.ulg`` -> ``uav0``).

Without ESC telemetry (most PX4 vehicles), the rotors are known by their commands:
``actuator_motors.control`` (v1.13 and later, PX4's Motor1..4 in the vehicle file's
ESC order: the normalized thrust asked of each motor, which PX4's output driver
turns into the command ``u`` with its ``THR_MDL_FAC`` parameter), or else
``actuator_outputs.output`` (PWM, the motor of each output from ``PWM_MAIN_FUNCn``,
its range from the vehicle file's ``thrust_curve.output_min/max`` or the log's
``PWM_MAIN_MINn/MAXn``). The vehicle file's ``[thrust_curve]``
(:mod:`ndp_cli.model.thrust_curve`) turns ``u`` into thrust per rotor, scaled by the
logged battery voltage when it gives a reference voltage.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ndp_cli.errors import InputDataError
from ndp_cli.logs.source import LogSource, TopicUse
from ndp_cli.logs.streams import (
    AttitudeSetpointStream,
    BatteryStream,
    EscStream,
    ImuStream,
    OdometryStream,
    RotorThrustStream,
    VehicleStreams,
)
from ndp_cli.model.frames import frd_to_flu, ned_to_enu, quat_conjugate, quat_ned_frd_to_enu_flu, quat_rotate

MESSAGES = (
    "vehicle_odometry",
    "vehicle_local_position",
    "vehicle_attitude",
    "vehicle_angular_velocity",
    "esc_status",
    "sensor_combined",
    "battery_status",
    "actuator_motors",
    "actuator_outputs",
    "vehicle_rates_setpoint",
)
VELOCITY_FRAME_BODY_FRD = 3  # v1.14's VELOCITY_FRAME_BODY_FRD and v1.13's BODY_FRAME_FRD alike
MOTOR1_FUNCTION = 101  # PWM_MAIN_FUNCn (v1.13 and later): 101 + k is motor k + 1
N_MOTORS = 4
DEFAULT_PWM_RANGE = (1000.0, 2000.0)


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


def _first(data: dict, *groups: list[str]) -> list[str] | None:
    """The first group of field names that ``data`` has all of."""
    for names in groups:
        if all(n in data for n in names):
            return names
    return None


def _odometry_fields(d: dict, path: Path) -> tuple[list[str], list[str], list[str]]:
    """Position, velocity and angular-velocity field names of ``vehicle_odometry`` (v1.14+ or v1.13)."""
    p = _first(d, [f"position[{i}]" for i in range(3)], ["x", "y", "z"])
    v = _first(d, [f"velocity[{i}]" for i in range(3)], ["vx", "vy", "vz"])
    w = _first(d, [f"angular_velocity[{i}]" for i in range(3)], ["rollspeed", "pitchspeed", "yawspeed"])
    if p is None or v is None or w is None:
        raise InputDataError(
            "ULog message 'vehicle_odometry' has neither PX4 v1.14's position/velocity/angular_velocity nor "
            "v1.13's x/vx/rollspeed fields",
            path=path,
        )
    return p, v, w


def _motor_thrust(present: dict, params: dict, vehicle, battery: BatteryStream | None,
                  path: Path) -> tuple[RotorThrustStream | None, list[str], str | None]:
    """Thrust per rotor from the motor commands through the vehicle's thrust curve; notes; the topic used."""
    from ndp_cli.model.thrust_curve import command_from_output, command_from_px4_control

    topic = next((t for t in ("actuator_motors", "actuator_outputs") if t in present), None)
    if topic is None:
        return None, [], None
    curve = getattr(vehicle, "thrust_curve", None)
    if curve is None:
        return None, [f"no rotor speed in the log; its motor commands ({topic}) need a [thrust_curve] in the "
                      "vehicle file (ndp ingest --vehicle FILE) to become thrust"], None
    d = present[topic]
    t = np.asarray(d["timestamp"], dtype=np.float64) * 1e-6  # when the command was sent
    notes = []
    if topic == "actuator_motors":
        control = np.nan_to_num(_cols(d, [f"control[{i}]" for i in range(N_MOTORS)], topic, path), nan=0.0)
        f_px4 = float(params.get("THR_MDL_FAC", 0.0))
        u = command_from_px4_control(control, f_px4)
        how = f"actuator_motors.control (PX4's THR_MDL_FAC {f_px4:g} undone)"
    else:
        outputs = []
        for m in range(N_MOTORS):
            j = next((n for n in range(1, 17) if int(params.get(f"PWM_MAIN_FUNC{n}", -1)) == MOTOR1_FUNCTION + m),
                     None)
            j = m + 1 if j is None else j
            if curve.output_min is not None:
                lo, hi = curve.output_min, curve.output_max
            elif f"PWM_MAIN_MIN{j}" in params and f"PWM_MAIN_MAX{j}" in params:
                lo, hi = float(params[f"PWM_MAIN_MIN{j}"]), float(params[f"PWM_MAIN_MAX{j}"])
            elif "PWM_MIN" in params and "PWM_MAX" in params:
                lo, hi = float(params["PWM_MIN"]), float(params["PWM_MAX"])
            else:
                lo, hi = DEFAULT_PWM_RANGE
                if m == 0:
                    notes.append("actuator_outputs: no PWM range in the log or the vehicle file; 1000..2000 us")
            outputs.append(command_from_output(_cols(d, [f"output[{j - 1}]"], topic, path)[:, 0], lo, hi))
        u = np.stack(outputs, axis=1)
        how = "actuator_outputs.output (motor of each output from PWM_MAIN_FUNCn)"
    vbat = None
    if curve.reference_voltage_v is not None:
        if battery is not None and len(battery.t_s) > 1:
            ok = np.isfinite(battery.voltage_v) & (battery.voltage_v > 0)
            vbat = np.interp(t, battery.t_s[ok], battery.voltage_v[ok])
            how += f", battery-scaled (battery_status, reference {curve.reference_voltage_v:g} V)"
        else:
            notes.append("no battery_status: the thrust curve is used without battery scaling")
    source = f"{how} through the vehicle file's [thrust_curve] (T_max {curve.max_thrust_n:g} N, " \
             f"THR_MDL_FAC {curve.thr_mdl_fac:g})"
    return RotorThrustStream(t, curve.thrust_n(u, vbat), source), notes, topic


def read_ulog(path: str | Path, vehicle=None) -> LogSource:
    """Read one PX4 ULog; ``vehicle`` (a :class:`~ndp_cli.model.vehicle.Vehicle`) gives the thrust curve for
    motor commands when the log has no rotor speeds."""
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
        p_names, v_names, w_names = _odometry_fields(d, path)
        q = quat_ned_frd_to_enu_flu(_cols(d, [f"q[{i}]" for i in range(4)], "vehicle_odometry", path))
        p = ned_to_enu(_cols(d, p_names, "vehicle_odometry", path))
        vel = _cols(d, v_names, "vehicle_odometry", path)
        frame = np.asarray(d.get("velocity_frame", np.zeros(len(t))))
        v_B = np.where(
            (frame == VELOCITY_FRAME_BODY_FRD)[:, None],
            frd_to_flu(vel),
            quat_rotate(quat_conjugate(q), ned_to_enu(vel)),
        )
        w = frd_to_flu(_cols(d, w_names, "vehicle_odometry", path))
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
    esc = imu = battery = setpoint = thrust = None
    if "esc_status" in present:
        d = present["esc_status"]
        rpm = _cols(d, [f"esc[{i}].esc_rpm" for i in range(4)], "esc_status", path)
        if np.any(rpm != 0):
            esc = EscStream(_time(d), rpm)
            use("esc_status", "esc")
        else:
            notes.append("esc_status reports no rotor speed (every rpm 0): not used")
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
    if "vehicle_rates_setpoint" in present:
        d = present["vehicle_rates_setpoint"]
        rates = frd_to_flu(_cols(d, ["roll", "pitch", "yaw"], "vehicle_rates_setpoint", path))
        thrust_z = _cols(d, ["thrust_body[2]"], "vehicle_rates_setpoint", path)[:, 0]
        setpoint = AttitudeSetpointStream(np.asarray(d["timestamp"], dtype=np.float64) * 1e-6, rates, -thrust_z)
        use("vehicle_rates_setpoint", "setpoint")
    if esc is None:
        params = dict(getattr(ulog, "initial_parameters", {}) or {})
        thrust, more, topic = _motor_thrust(present, params, vehicle, battery, path)
        notes += more
        if topic is not None and thrust is not None:
            use(topic, "thrust")
    streams = (VehicleStreams(ns, odometry, esc=esc, imu=imu, battery=battery, setpoint=setpoint, thrust=thrust),)
    return LogSource(path, "ulog", streams, tuple(used), tuple(sorted(present)), tuple(notes))
