"""A PX4 offboard client: what ``ndp fly`` and ``ndp sitl collect`` use to fly a vehicle.

Works against PX4 (real or SITL) and against ndp's SITL, over any pymavlink
URL (default ``udpin:0.0.0.0:14540``, vehicle 0). It behaves as PX4 clients
do: waits for the autopilot's HEARTBEAT and a position estimate, sets message
rates with MAV_CMD_SET_MESSAGE_INTERVAL, streams SET_ATTITUDE_TARGET with
body rates + normalized thrust (type_mask 128, q = [0, 0, 0, 0]) or attitude
+ thrust, arms with MAV_CMD_COMPONENT_ARM_DISARM, enters OFFBOARD with
MAV_CMD_DO_SET_MODE (param1 = custom-mode flag | armed flag, main mode 6)
after a first setpoint, leaves it for Hold (AUTO.LOITER), lands with
MAV_CMD_NAV_LAND (NaN parameters), disarms with param1 = 0, param2 = NaN, and
retries commands that get no COMMAND_ACK, streaming its last setpoint meanwhile
(PX4 leaves OFFBOARD when setpoints stop for COM_OF_LOSS_T). Every setpoint passes its
:class:`~ndp_cli.link.guard.SetpointGuard`: nothing non-finite or out of range
is sent (a level hold goes out instead, counted and logged). A refused command
is reported with the autopilot's own words (its STATUSTEXT warnings and errors, and its
events, PX4's arming and preflight checks, in the text of the event metadata it serves:
:mod:`ndp_cli.link.events`).
``target_system=None`` takes the system id of the first autopilot heard on the link.

Everything it returns is in ENU / FLU; conversions happen at this boundary.
Positions are in the plan's frame: the vehicle's local position plus
:attr:`Px4Client.origin_W_m` (where its local frame's origin lies in the plan's
frame; zero when they are one, as with motion capture), and position setpoints
go out less it.
Lockstep (ndp's SITL only): send the frame's setpoint and :meth:`Px4Client.grant`
(in one datagram with :meth:`Px4Client.batch`), then :func:`lockstep_wait`; or
:func:`lockstep_advance` to grant and wait.
"""

from __future__ import annotations

import collections
import contextlib
import dataclasses
import lzma
import math
import select
import struct
import time
from collections.abc import Callable

import numpy as np

from ndp_cli.errors import NdpError
from ndp_cli.link import px4
from ndp_cli.link.convert import (
    attitude_q_from_wire,
    attitude_q_to_wire,
    enu_to_ned,
    flu_to_frd,
    frd_to_flu,
    ned_to_enu,
)
from ndp_cli.link.datagrams import pack_message, parse_datagram
from ndp_cli.link.dialect import DIALECT_NAME, MAV_CMD_NDP_LOCKSTEP_ADVANCE, mavlink, mavutil
from ndp_cli.link.events import event_severity, unpack_arguments
from ndp_cli.link.guard import DEFAULT_MAX_BODY_RATE_RADPS, Screened, SetpointGuard

NAN = float("nan")
SETPOINT_KEEPALIVE_S = 0.05  # while a command waits for its ACK, the last setpoint is sent again this often
STATUSTEXT_WAIT_S = 0.3  # after a refusal, how long the autopilot's STATUSTEXT is waited for
STATUSTEXT_KEPT = 50
CLOCK_WINDOW_S = 1.0  # the vehicle's clock: the least delayed stamp of this long (its rate may differ from ours)


class LinkError(NdpError):
    """The vehicle did not answer, refused a command, or the link is unusable."""


@dataclasses.dataclass
class VehicleState:
    """The latest telemetry of one vehicle, ENU / FLU, times in s on the vehicle's clock."""

    t_s: float = math.nan
    position_W_m: np.ndarray = dataclasses.field(default_factory=lambda: np.full(3, np.nan))
    position_sigma_W_m: np.ndarray = dataclasses.field(default_factory=lambda: np.full(3, np.nan))  # reported
    velocity_W_mps: np.ndarray = dataclasses.field(default_factory=lambda: np.full(3, np.nan))
    velocity_B_mps: np.ndarray = dataclasses.field(default_factory=lambda: np.full(3, np.nan))
    q_WB: np.ndarray = dataclasses.field(default_factory=lambda: np.array([1.0, 0, 0, 0]))
    omega_B_radps: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(3))
    specific_force_B_mps2: np.ndarray = dataclasses.field(default_factory=lambda: np.full(3, np.nan))
    rpm: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(4, dtype=int))
    battery_v: float = math.nan
    armed: bool = False
    main_mode: int = 0
    sub_mode: int = 0
    landed_state: int = 0
    has_estimate: bool = False

    @property
    def mode_name(self) -> str:
        return px4.mode_name(self.main_mode, self.sub_mode)

    @property
    def in_offboard(self) -> bool:
        return self.main_mode == px4.MAIN_OFFBOARD

    @property
    def on_ground(self) -> bool:
        return self.landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND


class Px4Client:
    def __init__(self, url: str = "udpin:0.0.0.0:14540", *, target_system: int | None = 1, target_component: int = 1,
                 source_system: int = 245, source_component: int = 190, command_timeout_s: float = 0.5,
                 command_retries: int = 5, clock: Callable[[], float] = time.monotonic,
                 max_body_rate_radps: float = DEFAULT_MAX_BODY_RATE_RADPS):
        self.url = url
        self.target_system = target_system
        self.target_component = target_component
        self.conn = mavutil.mavlink_connection(url, source_system=source_system, source_component=source_component,
                                               dialect=DIALECT_NAME, autoreconnect=True)
        self.conn.mav.robust_parsing = True
        self.state = VehicleState()
        self.command_timeout_s = command_timeout_s
        self.command_retries = command_retries
        self._clock = clock
        self._acks: dict[int, object] = {}
        self.listeners: list[Callable[[object], None]] = []
        self.setpoint_listeners: list[Callable[[float, np.ndarray, float], None]] = []
        self.lockstep_frame: int | None = None
        self.counters = {"received": 0, "ignored": 0}
        self._last_heartbeat_sent = -math.inf
        self._batch: list[bytes] | None = None
        self.guard = SetpointGuard(max_body_rate_radps, name=url)  # every setpoint passes it
        self.origin_W_m = np.zeros(3)  # the local frame's origin in the plan's frame (ENU, m)
        self.wanted_streams_hz: dict[str, float] = {}  # further streams asked for with the flight's (a recording)
        self.has_rotor_telemetry = False  # an ESC_STATUS has come (PX4 SIH sends none)
        self.status_texts: list[tuple[float, int, str]] = []  # (host clock s, MAV_SEVERITY, text), the latest
        self.events: list[tuple[float, int, int, bytes]] = []  # EVENT: (host clock s, severity, id, arguments)
        self._event_texts = None  # EventTexts once read from the vehicle (False: it could not be read)
        self._last_setpoint = None  # the last setpoint message, resent while a command waits (None: not streaming)
        self._last_setpoint_sent = -math.inf
        self._params: dict[str, float] = {}
        self._clock_offsets: collections.deque = collections.deque()  # (host s, vehicle - host s), falling offsets
        self.on_wait: Callable[[], None] | None = None  # called before each wait for messages (an in-process SITL
        # serves there)

    def close(self) -> None:
        self.conn.close()

    # --- receiving ------------------------------------------------------------------------------
    def poll(self, timeout_s: float = 0.0) -> int:
        """Handle every waiting message (waiting up to ``timeout_s`` for the first); returns the count."""
        count = 0
        if timeout_s > 0 and self.on_wait is not None:
            self.on_wait()
        fd = self.conn.port.fileno() if hasattr(self.conn, "port") else None
        if timeout_s > 0 and fd is not None:
            select.select([fd], [], [], timeout_s)
        if isinstance(self.conn, mavutil.mavudp):
            # UDP: parse whole datagrams (PX4 batches several packets into one)
            while True:
                data = self.conn.recv()
                if not data:
                    return count
                try:
                    msgs = parse_datagram(self.conn.mav, data)
                    if msgs is None:
                        msgs = self.conn.mav.parse_buffer(data) or []
                except mavlink.MAVError:
                    self.counters["ignored"] += 1
                    continue
                for msg in msgs:
                    count += 1
                    self._handle(msg)
        while True:
            msg = self.conn.recv_msg()
            if msg is None:
                return count
            count += 1
            self._handle(msg)

    def _handle(self, msg) -> None:
        name = msg.get_type()
        if self.target_system is None and name == "HEARTBEAT" and _is_autopilot(msg, self.target_component):
            self.target_system = msg.get_srcSystem()  # the first autopilot heard on this link
        if name == "BAD_DATA" or msg.get_srcSystem() != self.target_system:
            self.counters["ignored"] += 1
            return
        self.counters["received"] += 1
        s = self.state
        if name == "HEARTBEAT":
            if msg.get_srcComponent() != self.target_component:
                return
            s.armed = bool(msg.base_mode & px4.MODE_FLAG_SAFETY_ARMED)
            if msg.base_mode & px4.MODE_FLAG_CUSTOM_MODE_ENABLED:
                s.main_mode, s.sub_mode = px4.decode_custom_mode(msg.custom_mode)
        elif name == "ODOMETRY":
            s.t_s = msg.time_usec * 1e-6
            self._stamp(s.t_s)
            s.position_W_m = ned_to_enu(np.array([msg.x, msg.y, msg.z])) + self.origin_W_m
            var = np.array([msg.pose_covariance[k] for k in (6, 0, 11)], dtype=float)  # NED x, y, z -> ENU
            s.position_sigma_W_m = np.sqrt(np.where(np.isfinite(var) & (var >= 0), var, np.nan))
            s.q_WB = attitude_q_from_wire(msg.q)
            v = np.array([msg.vx, msg.vy, msg.vz])
            if msg.child_frame_id == mavlink.MAV_FRAME_BODY_FRD:
                s.velocity_B_mps = frd_to_flu(v)
                from ndp_cli.model.frames import quat_rotate

                s.velocity_W_mps = quat_rotate(s.q_WB, s.velocity_B_mps)
            else:
                s.velocity_W_mps = ned_to_enu(v)
                from ndp_cli.model.frames import quat_conjugate, quat_rotate

                s.velocity_B_mps = quat_rotate(quat_conjugate(s.q_WB), s.velocity_W_mps)
            s.omega_B_radps = frd_to_flu(np.array([msg.rollspeed, msg.pitchspeed, msg.yawspeed]))
            s.has_estimate = True
        elif name == "LOCAL_POSITION_NED":
            s.position_W_m = ned_to_enu(np.array([msg.x, msg.y, msg.z])) + self.origin_W_m
            s.velocity_W_mps = ned_to_enu(np.array([msg.vx, msg.vy, msg.vz]))
            s.has_estimate = True
        elif name == "ATTITUDE_QUATERNION":
            s.q_WB = attitude_q_from_wire([msg.q1, msg.q2, msg.q3, msg.q4])
            s.omega_B_radps = frd_to_flu(np.array([msg.rollspeed, msg.pitchspeed, msg.yawspeed]))
        elif name == "ESC_STATUS":
            s.rpm = np.asarray(msg.rpm[:4], dtype=int)
            self.has_rotor_telemetry = True
        elif name == "HIGHRES_IMU":
            s.specific_force_B_mps2 = frd_to_flu(np.array([msg.xacc, msg.yacc, msg.zacc]))
        elif name == "SYS_STATUS":
            s.battery_v = msg.voltage_battery * 1e-3 if msg.voltage_battery != 65535 else math.nan
        elif name == "EXTENDED_SYS_STATE":
            s.landed_state = int(msg.landed_state)
        elif name == "STATUSTEXT":
            self.status_texts = self.status_texts[-STATUSTEXT_KEPT + 1:] + [
                (self._clock(), int(msg.severity), str(msg.text).rstrip("\x00").strip())]
        elif name == "EVENT" and msg.destination_system in (0, self.conn.mav.srcSystem):
            self.events = self.events[-STATUSTEXT_KEPT + 1:] + [
                (self._clock(), event_severity(msg.log_levels), int(msg.id), unpack_arguments(msg.arguments))]
        elif name == "PARAM_VALUE":
            pid = msg.param_id.rstrip("\x00") if isinstance(msg.param_id, str) else str(msg.param_id)
            value = float(msg.param_value)
            if msg.param_type in (mavlink.MAV_PARAM_TYPE_INT32, mavlink.MAV_PARAM_TYPE_UINT32):
                value = float(struct.unpack("<i", struct.pack("<f", msg.param_value))[0])  # PX4: the int's bytes
            self._params[pid] = value
        elif name == "COMMAND_ACK":
            if msg.command == MAV_CMD_NDP_LOCKSTEP_ADVANCE:
                self.lockstep_frame = max(self.lockstep_frame or 0, int(msg.result_param2))
            else:
                self._acks[int(msg.command)] = msg
        for listener in self.listeners:
            listener(msg)

    def _stamp(self, vehicle_t_s: float) -> None:
        """A stamped sample's time against the host clock: the vehicle clock's estimate (least delay wins)."""
        now = self._clock()
        offset, window = vehicle_t_s - now, self._clock_offsets
        while window and window[-1][1] <= offset:  # a sliding maximum: no later sample is more delayed
            window.pop()
        window.append((now, offset))
        while window[0][0] < now - CLOCK_WINDOW_S:
            window.popleft()

    def vehicle_time_s(self) -> float:
        """Now on the vehicle's clock (s), from its telemetry stamps (NaN before the first)."""
        return self._clock() + self._clock_offsets[0][1] if self._clock_offsets else math.nan

    def status_text(self, since_s: float | None = None, max_severity: int = mavlink.MAV_SEVERITY_WARNING) -> str:
        """The autopilot's STATUSTEXT warnings and errors since ``since_s`` (host clock; default: the last 5 s)."""
        since = self._clock() - 5.0 if since_s is None else since_s
        said = [(t, s, text) for t, s, text in self.status_texts]
        events = [e for e in self.events if e[0] >= since and e[1] <= max_severity]
        if events:
            texts = self._load_event_texts()
            for t, severity, event_id, args in events:
                text = texts.text(event_id, args) if texts else None
                said.append((t, severity, text or f"event {event_id >> 24}:{event_id & 0xFFFFFF}"))
        words: list[str] = []
        for t, severity, text in sorted(said, key=lambda x: x[0]):
            if t >= since and severity <= max_severity and text and text not in words:
                words.append(text)
        return "; ".join(words)

    def _load_event_texts(self):
        """The vehicle's event metadata over MAVLink FTP, read once (None where it cannot be read)."""
        if self._event_texts is None:
            from ndp_cli.link.events import EventTexts
            from ndp_cli.link.ftp import FtpReader

            try:
                self._event_texts = EventTexts.from_vehicle(FtpReader(self))
            except (NdpError, ValueError, OSError, lzma.LZMAError):
                self._event_texts = False
        return self._event_texts or None

    # --- sending --------------------------------------------------------------------------------
    def _send(self, msg) -> None:
        if self._batch is not None:
            self._batch.append(pack_message(self.conn.mav, msg))
        else:
            self.conn.mav.send(msg)

    @contextlib.contextmanager
    def batch(self):
        """Send everything sent inside the block as one UDP datagram (whole packets, in order)."""
        self._batch = []
        try:
            yield self
        finally:
            data, self._batch = b"".join(self._batch), None
            if data:
                self.conn.write(data)

    def send_heartbeat(self) -> None:
        self._send(self.conn.mav.heartbeat_encode(mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_AUTOPILOT_INVALID,
                                                  0, 0, mavlink.MAV_STATE_ACTIVE))
        self._last_heartbeat_sent = self._clock()

    def connect(self, timeout_s: float = 10.0) -> VehicleState:
        """Wait for the autopilot's HEARTBEAT and a position estimate."""
        deadline = self._clock() + timeout_s
        got_heartbeat = False

        def on(msg) -> None:
            nonlocal got_heartbeat
            if msg.get_type() == "HEARTBEAT" and msg.get_srcComponent() == self.target_component:
                got_heartbeat = True

        self.listeners.append(on)
        try:
            while not (got_heartbeat and self.state.has_estimate):
                if self._clock() > deadline:
                    who = "an autopilot" if self.target_system is None else f"system {self.target_system}"
                    raise LinkError(f"no HEARTBEAT and position estimate from {who} within {timeout_s} s",
                                    path=self.url)
                self.send_heartbeat()
                self.poll(0.1)
        finally:
            self.listeners.remove(on)
        return self.state

    def command_long(self, command: int, params: list[float], *, timeout_s: float | None = None,
                     retries: int | None = None) -> int:
        """Send a command, resend it while unanswered; returns MAV_RESULT (raises when never answered)."""
        params = (list(params) + [0.0] * 7)[:7]
        timeout_s = self.command_timeout_s if timeout_s is None else timeout_s
        retries = self.command_retries if retries is None else retries
        self._acks.pop(command, None)
        for confirmation in range(retries + 1):
            self._send(self.conn.mav.command_long_encode(self.target_system, self.target_component, command,
                                                         min(confirmation, 255), *params))
            deadline = self._clock() + timeout_s
            while self._clock() < deadline:
                self.poll(min(0.02, max(deadline - self._clock(), 0.0)))
                self._keep_streaming()
                ack = self._acks.pop(command, None)
                if ack is not None and ack.result != mavlink.MAV_RESULT_IN_PROGRESS:
                    return int(ack.result)
        raise LinkError(f"command {command} not acknowledged after {retries + 1} tries", path=self.url)

    def _keep_streaming(self) -> None:
        if self._last_setpoint is not None and self._clock() - self._last_setpoint_sent >= SETPOINT_KEEPALIVE_S:
            self._send(self._last_setpoint)
            self._last_setpoint_sent = self._clock()

    def _expect(self, command: int, params: list[float], what: str) -> None:
        sent = self._clock()
        try:
            result = self.command_long(command, params)
        except LinkError:
            said = self.status_text(sent)
            if not said:
                raise
            raise LinkError(f"{what}: command {command} not acknowledged (autopilot: {said})", path=self.url) from None
        if result != mavlink.MAV_RESULT_ACCEPTED:
            name = mavlink.enums["MAV_RESULT"][result].name if result in mavlink.enums["MAV_RESULT"] else result
            until = self._clock() + STATUSTEXT_WAIT_S  # PX4 says why just after its ACK
            while not self.status_text(sent) and self._clock() < until:
                self.poll(0.02)
                self._keep_streaming()
            said = self.status_text(sent)
            raise LinkError(f"{what} refused by system {self.target_system}: {name}"
                            + (f" (autopilot: {said})" if said else ""), path=self.url)

    def read_param(self, name: str, timeout_s: float = 1.0) -> float | None:
        """A parameter's value (PARAM_REQUEST_READ, resent while unanswered); None when the vehicle has none."""
        self._params.pop(name, None)
        for _ in range(3):
            self._send(self.conn.mav.param_request_read_encode(self.target_system, self.target_component,
                                                               name.encode(), -1))
            deadline = self._clock() + timeout_s / 3
            while self._clock() < deadline:
                self.poll(0.02)
                self._keep_streaming()
                if name in self._params:
                    return self._params[name]
        return None

    def set_message_interval(self, msg_id: int, rate_hz: float | None) -> int:
        """Stream ``msg_id`` at ``rate_hz`` (None: stop it)."""
        interval_us = -1.0 if rate_hz is None else 1e6 / rate_hz
        return self.command_long(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, [msg_id, interval_us, NAN, NAN, NAN, NAN, 0])

    def request_message(self, msg_id: int) -> int:
        return self.command_long(mavlink.MAV_CMD_REQUEST_MESSAGE, [msg_id, NAN, NAN, NAN, NAN, NAN, 0])

    def set_body_rates(self, body_rate_B_radps, thrust_normalized: float) -> bool:
        """SET_ATTITUDE_TARGET, type_mask 128: body rates (FLU, rad/s) and normalized thrust in [0, 1].

        Through the :class:`~ndp_cli.link.guard.SetpointGuard`: a non-finite or out-of-range setpoint is not
        sent; its safe hold is. Returns False when the setpoint was replaced.
        """
        screened = self.guard.screen(body_rate_B_radps, thrust_normalized, self.state.q_WB)
        self._send_setpoint(screened)
        return not screened.refused

    def set_attitude(self, q_WB, thrust_normalized: float) -> bool:
        """SET_ATTITUDE_TARGET, type_mask 7: attitude (ENU/FLU) and normalized thrust, through the guard."""
        screened = self.guard.screen(None, thrust_normalized, self.state.q_WB, q_target_WB=q_WB)
        self._send_setpoint(screened)
        return not screened.refused

    def set_position_target(self, position_W_m, velocity_W_mps, accel_W_mps2, yaw_rad: float) -> bool:
        """SET_POSITION_TARGET_LOCAL_NED: position, velocity and acceleration (world ENU, the plan's frame) and yaw
        (ENU, rad), yaw rate ignored (type_mask 2048), through the guard; False when its hold went instead."""
        sp = self.guard.screen_position(position_W_m, velocity_W_mps, accel_W_mps2, yaw_rad, self.state.position_W_m)
        t_ms = int(max(self.state.t_s, 0.0) * 1e3) if math.isfinite(self.state.t_s) else 0
        p = enu_to_ned(sp.position_W_m - self.origin_W_m)
        v, a = enu_to_ned(sp.velocity_W_mps), enu_to_ned(sp.accel_W_mps2)
        yaw_ned = math.remainder(math.pi / 2 - sp.yaw_rad, 2 * math.pi)
        msg = self.conn.mav.set_position_target_local_ned_encode(
            t_ms, self.target_system, self.target_component, mavlink.MAV_FRAME_LOCAL_NED, px4.TYPE_MASK_PVA_YAW,
            *(float(c) for c in p), *(float(c) for c in v), *(float(c) for c in a), yaw_ned, 0.0)
        self._send(msg)
        self._last_setpoint, self._last_setpoint_sent = msg, self._clock()
        return not sp.refused

    def _send_setpoint(self, sp: Screened) -> None:
        t_ms = int(max(self.state.t_s, 0.0) * 1e3) if math.isfinite(self.state.t_s) else 0
        if sp.kind == "rates":
            mask, q_wire, rates = px4.TYPE_MASK_BODY_RATES, [0.0, 0.0, 0.0, 0.0], flu_to_frd(sp.body_rate_B_radps)
        else:
            mask, q_wire, rates = px4.TYPE_MASK_ATTITUDE, attitude_q_to_wire(sp.q_WB), np.zeros(3)
        msg = self.conn.mav.set_attitude_target_encode(
            t_ms, self.target_system, self.target_component, mask, q_wire,
            float(rates[0]), float(rates[1]), float(rates[2]), float(sp.thrust_normalized))
        self._send(msg)
        self._last_setpoint, self._last_setpoint_sent = msg, self._clock()
        for listener in self.setpoint_listeners:
            listener(self.state.t_s, sp.body_rate_B_radps.copy(), float(sp.thrust_normalized))

    def _mode_params(self, main: int, sub: int = 0) -> list[float]:
        base = px4.MODE_FLAG_CUSTOM_MODE_ENABLED | (px4.MODE_FLAG_SAFETY_ARMED if self.state.armed else 0)
        return [float(base), float(main), float(sub), NAN, NAN, NAN, NAN]

    def arm(self) -> None:
        self._expect(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, [1.0, NAN, NAN, NAN, NAN, NAN, NAN], "arming")
        self.state.armed = True

    def stop_streaming(self) -> None:
        """No setpoint goes out again until the next one is given (none is resent while commands wait)."""
        self._last_setpoint = None

    def disarm(self, force: bool = False) -> None:
        self.stop_streaming()
        p2 = px4.FORCE_DISARM_MAGIC if force else NAN
        self._expect(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, [0.0, p2, NAN, NAN, NAN, NAN, NAN], "disarming")
        self.state.armed = False

    def start_offboard(self) -> None:
        """Switch to OFFBOARD (send a setpoint first, as PX4 requires)."""
        self._expect(mavlink.MAV_CMD_DO_SET_MODE, self._mode_params(px4.MAIN_OFFBOARD), "OFFBOARD")

    def hold(self) -> None:
        """Leave offboard for Hold (AUTO.LOITER), as PX4 clients do."""
        self.stop_streaming()
        self._expect(mavlink.MAV_CMD_DO_SET_MODE, self._mode_params(px4.MAIN_AUTO, px4.SUB_AUTO_LOITER), "Hold")

    def land(self) -> None:
        self.stop_streaming()
        self._expect(mavlink.MAV_CMD_NAV_LAND, [NAN] * 7, "landing")

    # --- lockstep (ndp's SITL) ------------------------------------------------------------------
    def grant(self, frame: int) -> None:
        """Let the world advance to ``frame`` (non-blocking; see :func:`lockstep_advance`)."""
        self._send(self.conn.mav.command_long_encode(self.target_system, self.target_component,
                                                     MAV_CMD_NDP_LOCKSTEP_ADVANCE, 0, float(frame), NAN, NAN, NAN,
                                                     NAN, NAN, NAN))

    def wait_frame(self, frame: int, timeout_s: float = 10.0) -> None:
        deadline = self._clock() + timeout_s
        while self.lockstep_frame is None or self.lockstep_frame < frame:
            if self._clock() > deadline:
                raise LinkError(f"the SITL did not reach frame {frame} within {timeout_s} s", path=self.url)
            self.poll(0.05)


def _is_autopilot(msg, component: int) -> bool:
    return msg.get_srcComponent() == component and msg.autopilot != mavlink.MAV_AUTOPILOT_INVALID


def lockstep_advance(clients: list[Px4Client], frame: int, timeout_s: float = 10.0) -> None:
    """Grant ``frame`` on every client, then wait until the world has reached it for each."""
    for c in clients:
        c.grant(frame)
    lockstep_wait(clients, frame, timeout_s)


def lockstep_land(clients: list[Px4Client], frame: int, frame_dt_s: float, timeout_s: float,
                  frames_per_grant: int = 10) -> int:
    """Command every client to land and advance the world until none is armed or ``timeout_s`` of simulated
    time has passed; returns the last frame granted."""
    for c in clients:
        c.land()
    waited_s = 0.0
    while waited_s < timeout_s and any(c.state.armed for c in clients):
        frame += frames_per_grant
        lockstep_advance(clients, frame)
        waited_s += frames_per_grant * frame_dt_s
    return frame


def lockstep_wait(clients: list[Px4Client], frame: int, timeout_s: float = 10.0) -> None:
    """Wait until the world has reached ``frame`` (granted before) for every client."""
    for c in clients:
        c.wait_frame(frame, timeout_s)
        c.poll(0.0)
