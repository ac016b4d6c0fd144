"""The vehicle side of MAVLink: one PX4-like endpoint per SITL vehicle.

Vehicle ``i`` is system id ``i + 1`` (component 1, autopilot), binds UDP
``vehicle_port_base + i`` (14580 + i), sends to ``client_host:client_port_base + i``
(127.0.0.1:14540 + i) and reads commands on the port it sends from, as PX4 SITL
does. It answers every command with COMMAND_ACK, handles arming, modes,
SET_ATTITUDE_TARGET (body rates + thrust, or attitude + thrust), message
intervals and message requests, and streams telemetry in NED/FRD. Malformed
packets, unknown message ids, unsupported messages and commands for another
system are ignored and counted.

The endpoint talks to its vehicle through a :class:`VehicleLink` (the world's
commands, ENU/FLU); conversions happen here, at the boundary.
"""

from __future__ import annotations

import math
import socket
from collections import Counter
from typing import Protocol

import numpy as np

from ndp_cli.link import px4
from ndp_cli.link.convert import attitude_q_from_wire, enu_to_ned, frd_to_flu
from ndp_cli.link.datagrams import pack_message, parse_datagram
from ndp_cli.link.dialect import MAV_CMD_NDP_LOCKSTEP_ADVANCE, mavlink

DEFAULT_RATE_HZ = {
    "HEARTBEAT": 1.0,
    "ODOMETRY": 100.0,
    "LOCAL_POSITION_NED": 100.0,
    "ATTITUDE_QUATERNION": 100.0,
    "ATTITUDE": 100.0,
    "ESC_STATUS": 100.0,
    "HIGHRES_IMU": 100.0,
    "SYS_STATUS": 100.0,
    "EXTENDED_SYS_STATE": 100.0,
}
# sent in this order within a frame; ODOMETRY last, so a client that has it has the whole frame
STREAM_ORDER = ("HEARTBEAT", "ESC_STATUS", "SYS_STATUS", "EXTENDED_SYS_STATE", "ATTITUDE", "ATTITUDE_QUATERNION",
                "HIGHRES_IMU", "LOCAL_POSITION_NED", "ODOMETRY")
ON_REQUEST = ("AUTOPILOT_VERSION", "HOME_POSITION")
MAX_DATAGRAM_BYTES = 1400
_POSE_COV = [1e-6 if k in (0, 6, 11) else 1e-5 if k in (15, 18, 20) else 0.0 for k in range(21)]
_VEL_COV = [2.25e-4 if k in (0, 6, 11) else 0.0 for k in range(21)]


class WireState:
    """One vehicle's telemetry already in NED/FRD (computed once per frame for all vehicles)."""

    __slots__ = ("position_ned_m", "velocity_ned_mps", "velocity_frd_mps", "omega_frd_radps",
                 "specific_force_frd_mps2")

    def __init__(self, position_ned_m, velocity_ned_mps, velocity_frd_mps, omega_frd_radps, specific_force_frd_mps2):
        self.position_ned_m = position_ned_m
        self.velocity_ned_mps = velocity_ned_mps
        self.velocity_frd_mps = velocity_frd_mps
        self.omega_frd_radps = omega_frd_radps
        self.specific_force_frd_mps2 = specific_force_frd_mps2


# The five vectors side by side, (n, 15), to NED / FRD at once: ENU -> NED swaps x and y and negates z
# (frames.enu_to_ned), FLU -> FRD negates y and z (frames.flu_to_frd)
_WIRE_ORDER = [1, 0, 2, 4, 3, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14]
_WIRE_NEGATED = [2, 5, 7, 8, 10, 11, 13, 14]


def wire_states(position_W_m, velocity_W_mps, velocity_B_mps, omega_B_radps, specific_force_B_mps2) -> list[WireState]:
    """ENU/FLU arrays of shape (n, 3) -> a :class:`WireState` per vehicle (the MAVROS conversions)."""
    x = np.concatenate([position_W_m, velocity_W_mps, velocity_B_mps, omega_B_radps, specific_force_B_mps2],
                       axis=1, dtype=float)[:, _WIRE_ORDER]
    x[:, _WIRE_NEGATED] = np.negative(x[:, _WIRE_NEGATED])
    return [WireState(r[0:3], r[3:6], r[6:9], r[9:12], r[12:15]) for r in x.tolist()]


class VehicleLink(Protocol):
    """What an endpoint needs from its vehicles (ENU/FLU; the SITL's ``WorldPort``)."""

    lockstep: bool

    def arm(self, i: int) -> int: ...

    def disarm(self, i: int, force: bool = False) -> int: ...

    def set_mode(self, i: int, main_mode: int, sub_mode: int) -> int: ...

    def set_attitude_target(self, i: int, type_mask: int, q_WB, body_rate_B_radps, thrust: float) -> bool: ...

    def current_telemetry(self, i: int): ...


class VehicleEndpoint:
    def __init__(self, index: int, world_port: VehicleLink, *, vehicle_port_base: int = 14580,
                 client_port_base: int = 14540, client_host: str = "127.0.0.1", bind_host: str = "127.0.0.1"):
        self.index = index
        self.system_id = index + 1
        self.world = world_port
        self.address = (client_host, client_port_base + index)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        self.sock.bind((bind_host, vehicle_port_base + index))
        self.sock.setblocking(False)
        self.port = self.sock.getsockname()[1]
        self.mav = mavlink.MAVLink(None, srcSystem=self.system_id, srcComponent=mavlink.MAV_COMP_ID_AUTOPILOT1)
        self.mav.robust_parsing = True
        self._parser = mavlink.MAVLink(None, srcSystem=self.system_id, srcComponent=1)
        self._parser.robust_parsing = True
        self.intervals_s = {name: 1.0 / hz for name, hz in DEFAULT_RATE_HZ.items()}
        self._next_due_s: dict[str, float] = {name: 0.0 for name in self.intervals_s}
        self._requested: list[str] = []
        self.counters: Counter[str] = Counter()
        self.lockstep_grant: int | None = None
        self._pending_advance_ack = False
        self.client_seen = False
        self._out: list[bytes] = []
        self._out_bytes = 0

    def close(self) -> None:
        self.sock.close()

    def endpoint_text(self) -> str:
        return (f"vehicle {self.index}: system id {self.system_id}, UDP {self.sock.getsockname()[0]}:{self.port} "
                f"-> {self.address[0]}:{self.address[1]} (client: udpin:0.0.0.0:{self.address[1]})")

    # --- receiving ------------------------------------------------------------------------------
    def poll(self) -> int:
        """Read and handle every datagram waiting; returns how many were read."""
        count = 0
        while True:
            try:
                data = self.sock.recv(65535)
            except (BlockingIOError, InterruptedError):
                return count
            except OSError:
                self.counters["socket_errors"] += 1
                return count
            count += 1
            try:
                msgs = parse_datagram(self._parser, data)
                if msgs is None:
                    msgs = self._parser.parse_buffer(data) or []
            except Exception:  # noqa: BLE001 - a hostile packet must never stop the world
                msgs = None
            if msgs is None or self._parser.buf_len() > 0:
                # a datagram holds whole packets: drop a torn tail rather than let it swallow the next datagram
                self.counters["malformed"] += 1
                self._reset_parser()
                if msgs is None:
                    continue
            for msg in msgs:
                try:
                    self._handle(msg)
                except Exception:  # noqa: BLE001
                    self.counters["malformed"] += 1
            self.flush()

    def _reset_parser(self) -> None:
        p = self._parser
        p.buf = bytearray()
        p.buf_index = 0
        p.expected_length = mavlink.HEADER_LEN_V1 + 2
        p.have_prefix_error = False

    def _handle(self, msg) -> None:
        name = msg.get_type()
        if name == "BAD_DATA":
            reason = getattr(msg, "reason", "")
            self.counters["unknown_id" if "unknown MAVLink message ID" in reason else "malformed"] += 1
            return
        if name.startswith("UNKNOWN_"):
            self.counters["unknown_id"] += 1
            return
        self.counters["received"] += 1
        target = getattr(msg, "target_system", None)
        if target is not None and target not in (0, self.system_id):
            self.counters["other_system"] += 1
            return
        self.client_seen = True
        if name == "HEARTBEAT":
            pass
        elif name == "COMMAND_LONG":
            self._command(msg.command, [msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6,
                                        msg.param7])
        elif name == "COMMAND_INT":
            self._command(msg.command, [msg.param1, msg.param2, msg.param3, msg.param4, float(msg.x), float(msg.y),
                                        msg.z])
        elif name == "SET_ATTITUDE_TARGET":
            self._attitude_target(msg)
        else:
            self.counters["unsupported"] += 1
            self.counters[f"unsupported:{name}"] += 1

    def _attitude_target(self, msg) -> None:
        mask = int(msg.type_mask)
        q = np.zeros(4)
        if not mask & px4.IGNORE_ATTITUDE:
            q_wire = np.asarray(msg.q, dtype=float)
            norm = float(np.linalg.norm(q_wire))
            if not math.isfinite(norm) or norm < 0.5:
                q = np.full(4, math.nan)  # the autopilot counts it and refuses it
            else:
                q = attitude_q_from_wire(q_wire / norm)
        rates = frd_to_flu(np.array([msg.body_roll_rate, msg.body_pitch_rate, msg.body_yaw_rate], dtype=float))
        if self.world.set_attitude_target(self.index, mask, q, rates, float(msg.thrust)) is False:
            self.counters["rejected_setpoints"] += 1
        self.counters["setpoints"] += 1

    def _ack(self, command: int, result: int, progress: int = 0, result_param2: int = 0) -> None:
        self._send(self.mav.command_ack_encode(command, result, progress, result_param2, 0, 0))

    def _command(self, command: int, p: list[float]) -> None:
        self.counters["commands"] += 1
        w = self.world
        i = self.index
        result = int(mavlink.MAV_RESULT_UNSUPPORTED)
        if command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            if p[0] == 1.0:
                result = int(w.arm(i))
            elif p[0] == 0.0:
                result = int(w.disarm(i, force=p[1] == px4.FORCE_DISARM_MAGIC))
            else:
                result = int(mavlink.MAV_RESULT_DENIED)
        elif command == mavlink.MAV_CMD_DO_SET_MODE:
            if math.isfinite(p[0]) and int(p[0]) & px4.MODE_FLAG_CUSTOM_MODE_ENABLED:
                main = int(p[1]) if math.isfinite(p[1]) else 0
                sub = int(p[2]) if math.isfinite(p[2]) else 0
                result = int(w.set_mode(i, main, sub))
            else:
                result = int(mavlink.MAV_RESULT_DENIED)
        elif command == mavlink.MAV_CMD_NAV_LAND:
            result = int(w.set_mode(i, px4.MAIN_AUTO, px4.SUB_AUTO_LAND))
        elif command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            result = self._set_interval(p[0], p[1])
        elif command == mavlink.MAV_CMD_REQUEST_MESSAGE:
            result = self._request(p[0])
        elif command == mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            result = self._request(float(mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION))
        elif command == MAV_CMD_NDP_LOCKSTEP_ADVANCE:
            if not w.lockstep or not math.isfinite(p[0]):
                result = int(mavlink.MAV_RESULT_DENIED)
            else:
                self.lockstep_grant = max(int(p[0]), self.lockstep_grant or 0)
                self._pending_advance_ack = True
                return  # acknowledged by the world once it has reached the granted frame
        self._ack(command, result)
        if self._requested:  # answered at once, after the ACK, as PX4 does
            tel = self.world.current_telemetry(self.index)
            for name in self._requested:
                self._send(self._encode(name, tel))
            self._requested.clear()

    def ack_advance_if_reached(self, frame: int) -> None:
        if self._pending_advance_ack and self.lockstep_grant is not None and frame >= self.lockstep_grant:
            self._pending_advance_ack = False
            self._ack(MAV_CMD_NDP_LOCKSTEP_ADVANCE, int(mavlink.MAV_RESULT_ACCEPTED), 100, int(frame))
        self.flush()

    def _set_interval(self, msg_id: float, interval_us: float) -> int:
        name = _name_of(msg_id)
        if name is None or name not in DEFAULT_RATE_HZ and name not in ON_REQUEST:
            return int(mavlink.MAV_RESULT_DENIED)
        if interval_us == -1:
            self.intervals_s[name] = math.inf
        elif interval_us == 0 or not math.isfinite(interval_us):
            self.intervals_s[name] = 1.0 / DEFAULT_RATE_HZ.get(name, 1.0)
        elif interval_us > 0:
            self.intervals_s[name] = interval_us * 1e-6
        else:
            return int(mavlink.MAV_RESULT_DENIED)
        self._next_due_s[name] = 0.0
        return int(mavlink.MAV_RESULT_ACCEPTED)

    def _request(self, msg_id: float) -> int:
        name = _name_of(msg_id)
        if name is None or name not in DEFAULT_RATE_HZ and name not in ON_REQUEST:
            return int(mavlink.MAV_RESULT_DENIED)
        self._requested.append(name)
        return int(mavlink.MAV_RESULT_ACCEPTED)

    # --- sending --------------------------------------------------------------------------------
    def _send(self, msg) -> None:
        """Queue a packet; :meth:`flush` sends the queue as one datagram (whole packets, as PX4 batches them)."""
        packet = pack_message(self.mav, msg)
        self._out.append(packet)
        self._out_bytes += len(packet)
        self.counters["sent"] += 1
        if self._out_bytes > MAX_DATAGRAM_BYTES - 300:
            self.flush()

    def flush(self) -> None:
        if not self._out:
            return
        try:
            self.sock.sendto(b"".join(self._out), self.address)
        except OSError:
            self.counters["send_errors"] += 1
        self._out.clear()
        self._out_bytes = 0

    def send_due(self, t_s: float, tel, only: tuple[str, ...] | None = None) -> None:
        """Send the streams due at ``t_s`` (and any requested message), in :data:`STREAM_ORDER`."""
        for name in self._requested:
            self._send(self._encode(name, tel))
        self._requested.clear()
        for name in STREAM_ORDER:
            if only is not None and name not in only:
                continue
            interval = self.intervals_s[name]
            if interval == math.inf or t_s + 1e-9 < self._next_due_s[name]:
                continue
            due = self._next_due_s[name] + interval
            self._next_due_s[name] = due if due > t_s - interval else t_s + interval
            self._send(self._encode(name, tel))

    def resend(self, tel, names: tuple[str, ...]) -> None:
        for name in names:
            self._send(self._encode(name, tel))
        self.flush()

    def _encode(self, name: str, tel):
        m = self.mav
        t_us = int(round(tel.t_s * 1e6))
        t_ms = int(round(tel.t_s * 1e3))
        if name == "HEARTBEAT":
            base = px4.MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
            if tel.armed:
                base |= px4.MODE_FLAG_SAFETY_ARMED
            state = mavlink.MAV_STATE_ACTIVE if tel.armed else mavlink.MAV_STATE_STANDBY
            return m.heartbeat_encode(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, base, tel.custom_mode,
                                      state)
        if name == "ODOMETRY":
            return m.odometry_encode(
                t_us, mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_BODY_FRD, *tel.wire.position_ned_m,
                tel.q_wire, *tel.wire.velocity_frd_mps, *tel.wire.omega_frd_radps, _POSE_COV,
                _VEL_COV, 0, mavlink.MAV_ESTIMATOR_TYPE_VIO, 100)
        if name == "LOCAL_POSITION_NED":
            return m.local_position_ned_encode(t_ms, *tel.wire.position_ned_m, *tel.wire.velocity_ned_mps)
        if name == "ATTITUDE_QUATERNION":
            return m.attitude_quaternion_encode(t_ms, *tel.q_wire, *tel.wire.omega_frd_radps,
                                                [0.0, 0.0, 0.0, 0.0])
        if name == "ATTITUDE":
            return m.attitude_encode(t_ms, *tel.rpy_wire_rad, *tel.wire.omega_frd_radps)
        if name == "ESC_STATUS":
            v = float(tel.battery_v)
            return m.esc_status_encode(0, t_us, [int(r) for r in tel.rpm], [v] * 4, [0.0] * 4)
        if name == "HIGHRES_IMU":
            acc = tel.wire.specific_force_frd_mps2  # at rest (0, 0, -g) in FRD, as PX4 reports
            gyro = tel.wire.omega_frd_radps
            return m.highres_imu_encode(t_us, *acc, *gyro, 0.0, 0.0, 0.0, 1013.25, 0.0, 0.0, 20.0, 0x1FFF, 0)
        if name == "SYS_STATUS":
            sensors = (mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
                       | mavlink.MAV_SYS_STATUS_SENSOR_BATTERY)
            full, empty = tel.battery_full_v, tel.battery_empty_v
            remaining = int(np.clip(100 * (tel.battery_v - empty) / (full - empty), 0, 100))
            return m.sys_status_encode(sensors, sensors, sensors, 0, int(round(tel.battery_v * 1000)), -1, remaining,
                                       0, 0, 0, 0, 0, 0)
        if name == "EXTENDED_SYS_STATE":
            return m.extended_sys_state_encode(mavlink.MAV_VTOL_STATE_UNDEFINED, int(tel.landed_state))
        if name == "AUTOPILOT_VERSION":
            caps = (mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                    | mavlink.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET)
            return m.autopilot_version_encode(caps, (1 << 24) | (15 << 16), 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0,
                                              self.system_id, [0] * 18)
        if name == "HOME_POSITION":
            x, y, z = enu_to_ned(tel.home_W_m)
            return m.home_position_encode(0, 0, 0, float(x), float(y), float(z), [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0,
                                          t_us)
        raise KeyError(name)


def _name_of(msg_id: float) -> str | None:
    if not math.isfinite(msg_id):
        return None
    cls = mavlink.mavlink_map.get(int(msg_id))
    return None if cls is None else cls.msgname
