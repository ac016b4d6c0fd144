"""The SITL over UDP: the world behind one PX4-like MAVLink endpoint per vehicle.

Two schedules, the same world and physics:

- **real time**: a frame every ``1 / frame_hz`` of wall clock; commands are
  handled as they arrive, telemetry goes out after each frame.
- **lockstep**: the world advances only when its clients let it. A client
  grants a frame with ``COMMAND_LONG`` ``MAV_CMD_USER_1`` (31010,
  :data:`~ndp_cli.link.dialect.MAV_CMD_NDP_LOCKSTEP_ADVANCE`) whose param1 is
  the absolute frame index the world may advance to. Once any grant has
  arrived, the world advances while its frame is below the smallest grant
  among the vehicles that have a client (a vehicle whose endpoint has received
  any valid message); a vehicle nobody talks to does not hold it back, a
  connected client that never grants does.
  Before every frame it reads every waiting packet, so a setpoint sent before
  the grant is applied to that frame: the run is deterministic for a seed.
  Each grant is acknowledged (COMMAND_ACK, result ACCEPTED, result_param2 = the
  frame) once the world has reached it and that frame's telemetry has been
  sent; ODOMETRY is the last message of a frame. While idle the world repeats
  its HEARTBEAT and state every 0.25 s of wall clock so that clients can connect.
"""

from __future__ import annotations

import dataclasses
import os
import select
import threading
import time

import numpy as np

from ndp_cli.link.endpoint import VehicleEndpoint, WireState, wire_states
from ndp_cli.model.frames import quat_enu_flu_to_ned_frd, quat_to_euler
from ndp_cli.sim.autopilot import LandedState
from ndp_cli.sim.world import World

IDLE_REPEAT_S = 0.25
IDLE_STREAMS = ("HEARTBEAT", "EXTENDED_SYS_STATE", "LOCAL_POSITION_NED", "ATTITUDE_QUATERNION", "ODOMETRY")


@dataclasses.dataclass(frozen=True)
class Telemetry:
    """One vehicle's reported state (ENU / FLU) and status, as its endpoint encodes it."""

    t_s: float
    position_W_m: np.ndarray
    velocity_W_mps: np.ndarray
    velocity_B_mps: np.ndarray
    q_WB: np.ndarray
    omega_B_radps: np.ndarray
    specific_force_B_mps2: np.ndarray
    rpm: np.ndarray
    battery_v: float
    battery_full_v: float
    battery_empty_v: float
    armed: bool
    custom_mode: int
    landed_state: LandedState
    home_W_m: np.ndarray
    q_wire: list[float]  # FRD -> NED, [w, x, y, z]
    rpy_wire_rad: tuple[float, float, float]  # roll, pitch, yaw of q_wire
    wire: WireState  # the vectors above in NED / FRD


class WorldPort:
    """The commands and views an endpoint uses, over a :class:`World`."""

    def __init__(self, world: World, lockstep: bool):
        self.w = world
        self.lockstep = lockstep
        self.home = [np.array(p, dtype=float) for p in world.scenario.start_positions_m()]

    def arm(self, i: int):
        return self.w.arm(i)

    def disarm(self, i: int, force: bool = False):
        return self.w.disarm(i, force)

    def set_mode(self, i: int, main: int, sub: int):
        return self.w.set_mode(i, main, sub)

    def set_attitude_target(self, i, mask, q, rates, thrust):
        return self.w.set_attitude_target(i, mask, q, rates, thrust)

    def all_telemetry(self) -> list[Telemetry]:
        """Every vehicle's telemetry for the current frame (conversions done once, vectorized)."""
        r = self.w.reading
        vb = r.velocity_B_mps
        q_wire = quat_enu_flu_to_ned_frd(r.q_WB)
        q_wire *= np.where(q_wire[:, :1] < 0, -1.0, 1.0)
        rpy = quat_to_euler(q_wire)
        wire = wire_states(r.position_W_m, r.velocity_W_mps, vb, r.omega_B_radps, r.specific_force_B_mps2)
        return [self.telemetry(i, vb, q_wire, rpy, wire[i]) for i in range(self.w.n)]

    def current_telemetry(self, i: int) -> Telemetry:
        return self.all_telemetry()[i]

    def telemetry(self, i: int, vb: np.ndarray, q_wire: np.ndarray, rpy: np.ndarray, wire: WireState) -> Telemetry:
        r, c, ap = self.w.reading, self.w.commanders[i], self.w.scenario.autopilot
        return Telemetry(r.t_s, r.position_W_m[i], r.velocity_W_mps[i], vb[i], r.q_WB[i], r.omega_B_radps[i],
                         r.specific_force_B_mps2[i], r.rpm[i], float(r.battery_v[i]), ap.battery_full_v,
                         ap.battery_empty_v, c.armed, c.custom_mode, c.landed_state, self.home[i],
                         q_wire[i].tolist(), tuple(rpy[i].tolist()), wire)


@dataclasses.dataclass(frozen=True)
class Ports:
    vehicle_port_base: int = 14580
    client_port_base: int = 14540
    client_host: str = "127.0.0.1"
    bind_host: str = "127.0.0.1"


class SitlServer:
    def __init__(self, world: World, *, lockstep: bool | None = None, ports: Ports = Ports(), spin_s: float = 0.0,
                 realtime_priority: int | None = None):
        self.world = world
        self.lockstep = world.scenario.timing.lockstep if lockstep is None else lockstep
        self.port = WorldPort(world, self.lockstep)
        self.endpoints = [
            VehicleEndpoint(i, self.port, vehicle_port_base=ports.vehicle_port_base,
                            client_port_base=ports.client_port_base, client_host=ports.client_host,
                            bind_host=ports.bind_host)
            for i in range(world.n)
        ]
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.frame_wall_s: list[float] = []  # wall time of each frame's telemetry (real time)
        self.error: BaseException | None = None
        self.spin_s = spin_s
        self.realtime_priority = realtime_priority
        self.priority_granted = False
        self._last_out = time.monotonic()  # lockstep: when the last frame or idle repeat went out

    # --- lifecycle ------------------------------------------------------------------------------
    def start(self) -> SitlServer:
        self._thread = threading.Thread(target=self._run_guarded, name="ndp-sitl", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
        for e in self.endpoints:
            e.close()

    def __enter__(self) -> SitlServer:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def endpoint_lines(self) -> list[str]:
        return [e.endpoint_text() for e in self.endpoints]

    def counters(self) -> list[dict[str, int]]:
        return [dict(e.counters) for e in self.endpoints]

    def _run_guarded(self) -> None:
        try:
            self.run()
        except BaseException as exc:  # noqa: BLE001 - reported to the owner thread
            self.error = exc

    def begin(self) -> None:
        """Send every stream once (the clients' first state) and start the idle-repeat clock."""
        self._send_all(force=True)
        self._last_out = time.monotonic()

    def run(self) -> None:
        """Serve until :meth:`stop` (blocking)."""
        self.begin()
        if self.lockstep:
            self._run_lockstep()
        else:
            self._run_realtime()

    # --- loops ----------------------------------------------------------------------------------
    def _poll_all(self) -> int:
        return sum(e.poll() for e in self.endpoints)

    def _wait(self, timeout_s: float) -> None:
        if timeout_s > 0:
            select.select([e.sock for e in self.endpoints], [], [], timeout_s)

    def _send_all(self, force: bool = False, only: tuple[str, ...] | None = None) -> None:
        for e, tel in zip(self.endpoints, self.port.all_telemetry(), strict=True):
            if force:
                e.resend(tel, only or IDLE_STREAMS)
            else:
                e.send_due(tel.t_s, tel)

    def _run_lockstep(self) -> None:
        while not self._stop.is_set():
            if not self._lockstep_once():
                self._wait(min(0.05, IDLE_REPEAT_S))

    def _lockstep_once(self) -> bool:
        """Handle what has arrived and advance one frame if every grant allows it (True), else acknowledge the
        grants reached and repeat the idle streams when due (False)."""
        self._poll_all()
        grants = [e.lockstep_grant or 0 for e in self.endpoints if e.client_seen]
        if any(e.lockstep_grant is not None for e in self.endpoints) and self.world.frame < min(grants):
            self.world.step()
            self._send_all()
            for e in self.endpoints:
                e.ack_advance_if_reached(self.world.frame)
            self._last_out = time.monotonic()
            return True
        for e in self.endpoints:
            e.ack_advance_if_reached(self.world.frame)
        now = time.monotonic()
        if now - self._last_out >= IDLE_REPEAT_S:
            self._send_all(force=True)
            self._last_out = now
        return False

    def serve_pending(self) -> None:
        """Lockstep in the caller's thread: what the serving loop does until it would wait (every datagram that
        has arrived handled, the world advanced as far as the grants allow, the grants reached acknowledged)."""
        while self._lockstep_once():
            pass

    def _run_realtime(self) -> None:
        if self.realtime_priority is not None:  # SCHED_FIFO for the serving thread; it sleeps between frames
            try:
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(self.realtime_priority))
                self.priority_granted = True
            except (AttributeError, OSError):
                self.priority_granted = False
        dt = self.world.dt_s
        next_t = time.monotonic() + dt
        while not self._stop.is_set():
            while True:
                self._poll_all()
                remaining = next_t - time.monotonic()
                if remaining <= 0:
                    break
                if remaining > self.spin_s:
                    self._wait(remaining - self.spin_s)
                else:  # the last stretch: yield instead of sleeping, the wake-up latency is what jitters
                    os.sched_yield()
            self.world.step()
            self._send_all()
            for e in self.endpoints:
                e.flush()
            self.frame_wall_s.append(time.monotonic())
            next_t += dt
            if time.monotonic() - next_t > 10 * dt:  # fell far behind: resynchronize, do not burst
                next_t = time.monotonic() + dt


# --- the server in its own process (no GIL shared with the clients) -----------------------------


def _serve_child(scenario, lockstep, ports, truth_path, ready, stop, report_path, realtime_priority=None,
                 parent_pid=None) -> None:
    if parent_pid is not None:  # never outlive the process that started it (ports, SCHED_FIFO)
        from ndp_cli.execution.lifetime import die_with_parent

        die_with_parent(parent_pid)
    world = World(scenario, record_truth=truth_path is not None)
    server = SitlServer(world, lockstep=lockstep, ports=ports, realtime_priority=realtime_priority)
    server._stop = stop
    ready.set()
    cpu0 = time.process_time()
    profile_path = os.environ.get("NDP_PROFILE_SITL")
    profiler = None
    if profile_path:
        import cProfile

        profiler = cProfile.Profile()
        profiler.enable()
    try:
        server.run()
    finally:
        if profiler is not None:
            profiler.disable()
            profiler.dump_stats(profile_path)
        _close_and_report(server, truth_path, report_path, time.process_time() - cpu0)


def _close_and_report(server: SitlServer, truth_path, report_path, cpu_s_serving: float) -> None:
    """Close the endpoints, write the truth file and the JSON report (frames, counters, CPU, landings)."""
    import json

    world = server.world
    for e in server.endpoints:
        e.close()
    if truth_path is not None:
        world.write_truth(truth_path)
    if report_path is not None:
        periods = np.diff(np.asarray(server.frame_wall_s)) if len(server.frame_wall_s) > 2 else np.zeros(0)
        jitter = np.abs(periods - world.dt_s) * 1e3
        report = {"frames": world.frame, "sim_time_s": world.t_s, "counters": server.counters(),
                  "realtime_priority_granted": server.priority_granted,
                  "cpu_s_serving": cpu_s_serving,
                  "frame_jitter_ms": {"p50": float(np.median(jitter)) if len(jitter) else None,
                                      "p99": float(np.percentile(jitter, 99)) if len(jitter) else None},
                  "hard_landings": [c.hard_landings for c in world.commanders],
                  "max_impact_mps": [c.max_impact_mps for c in world.commanders]}
        with open(report_path, "w") as fh:
            json.dump(report, fh)


class SitlInline:
    """The lockstep :class:`SitlServer` in this process and thread, behind the same UDP endpoints as
    :class:`SitlProcess`: it serves only when a client is about to wait (:meth:`serve`, a
    :attr:`~ndp_cli.link.client.Px4Client.on_wait` hook), so a frame costs no process wake-up. The same
    datagrams in the same order as the SITL in its own process; truth and report are written when it stops."""

    def __init__(self, scenario, *, ports: Ports = Ports(), truth_path=None, report_path=None):
        self.scenario, self.ports = scenario, ports
        self.truth_path, self.report_path = truth_path, report_path
        self.server: SitlServer | None = None
        self.cpu_s_serving = 0.0

    def start(self) -> SitlInline:
        """Build the world and its endpoints (the clients' ports are bound before: the first state reaches them)."""
        world = World(self.scenario, record_truth=self.truth_path is not None)
        self.server = SitlServer(world, lockstep=True, ports=self.ports)
        self.server.begin()
        return self

    def serve(self) -> None:
        cpu0 = time.process_time()
        self.server.serve_pending()
        self.cpu_s_serving += time.process_time() - cpu0

    def stop(self) -> None:
        if self.server is not None:
            server, self.server = self.server, None
            _close_and_report(server, self.truth_path, self.report_path, self.cpu_s_serving)

    def __enter__(self) -> SitlInline:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()


class SitlProcess:
    """A :class:`SitlServer` in a child process; truth (and a JSON report) are written when it stops.

    The child dies with the process that started it, also when that one is killed.
    """

    def __init__(self, scenario, *, lockstep: bool, ports: Ports = Ports(), truth_path=None, report_path=None,
                 realtime_priority: int | None = None):
        import multiprocessing as mp

        ctx = mp.get_context("spawn")
        self._ready = ctx.Event()
        self._stop = ctx.Event()
        self.process = ctx.Process(
            target=_serve_child,
            args=(scenario, lockstep, ports, None if truth_path is None else str(truth_path), self._ready, self._stop,
                  None if report_path is None else str(report_path), realtime_priority, os.getpid()),
            name="ndp-sitl",
            daemon=True,
        )

    def start(self, timeout_s: float = 60.0) -> SitlProcess:
        self.process.start()
        if not self._ready.wait(timeout_s):
            self.stop()
            raise RuntimeError("the SITL process did not start")
        return self

    def stop(self, timeout_s: float = 60.0) -> None:
        self._stop.set()
        self.process.join(timeout_s)
        if self.process.is_alive():
            self.process.terminate()
            self.process.join(5.0)

    def __enter__(self) -> SitlProcess:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()
