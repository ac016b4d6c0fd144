"""One round of a plan: connect, stream, arm, OFFBOARD, take off, fly, land, disarm — with the safety monitor.

The same code flies the in-process SITL, ndp's SITL over MAVLink and PX4: it
sees vehicles only through their links (see :mod:`ndp_cli.fly.links`) and
time only through its driver. Every control period, for each vehicle still
under offboard control: the safety verdict on its latest telemetry, the
controller step, ``SET_ATTITUDE_TARGET``, the shared plan on the bus, and a
record of everything for the tracking table and the flight log.

Safety: telemetry that is not finite (or an attitude that is not a unit
quaternion), a fence breach or a tilt beyond the limit lands the vehicle and stops
its stream; every setpoint passes the link's guard (a refused one is replaced by
a level hold and logged as ``setpoint_refused``); repeated NMPC failures switch it to Hold and stop the stream; a
single NMPC failure sends a hover command; lost telemetry stops the stream and
leaves the vehicle to its offboard-loss failsafe; a KeyboardInterrupt lands
every vehicle, waits for the landing, and is raised again.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable

import numpy as np

from ndp_cli.fly import safety as sf
from ndp_cli.fly.controller import VehicleController, state_vector
from ndp_cli.fly.links import configure_streams
from ndp_cli.fly.plan import FlightPlan
from ndp_cli.fly.safety import SafetyMonitor
from ndp_cli.link.client import LinkError

PREFLIGHT_S = 0.3  # setpoints streamed before arming and the OFFBOARD switch
SPINUP_S = 1.5  # on the ground after the switch: a throttle ramp that fits the rotor map before take-off
LANDING_TIMEOUT_S = 15.0


@dataclasses.dataclass
class VehicleLog:
    """Per control step of one vehicle while it was under offboard control."""

    rows: dict[str, list] = dataclasses.field(default_factory=lambda: {k: [] for k in _ROW_KEYS})
    events: list[dict] = dataclasses.field(default_factory=list)

    def add(self, **values) -> None:
        for k in _ROW_KEYS:
            self.rows[k].append(values[k])

    def arrays(self) -> dict[str, np.ndarray]:
        return {k: np.asarray(v) for k, v in self.rows.items()}


_ROW_KEYS = (
    "t_s", "vehicle_t_s", "position_W_m", "velocity_W_mps", "velocity_B_mps", "q_WB", "omega_B_radps",
    "specific_force_B_mps2", "rpm", "battery_v", "reference_m", "rate_cmd_B_radps", "thrust_normalized",
    "thrust_n", "fd_pred_W_n", "solve_time_us", "step_time_us", "deadline_missed", "solver_status",
    "throttle_scale_n", "verdict", "latency_us", "late_us",
)


@dataclasses.dataclass
class RoundRecord:
    names: tuple[str, ...]
    logs: dict[str, VehicleLog]
    events: list[dict]
    interrupted: bool = False
    wall_s: float = 0.0
    control_period_s: float = 0.02


def _event(events: list[dict], t_s: float, vehicle: str, event: str, reason: str = "") -> None:
    events.append({"t_s": round(float(t_s), 4), "vehicle": vehicle, "event": event, "reason": reason})


def _safe(events: list[dict], t_s: float, name: str, what: str, fn: Callable[[], None]) -> bool:
    try:
        fn()
        return True
    except LinkError as exc:
        _event(events, t_s, name, f"{what}_failed", str(exc))
        return False


def fly_round(
    plan: FlightPlan,
    names: list[str],
    links: list,
    driver,
    controllers: list[VehicleController],
    bus,
    *,
    connect_timeout_s: float = 10.0,
    on_step: Callable[[float], None] | None = None,
    confirm_arm: Callable[[str], bool] | None = None,
) -> RoundRecord:
    """Fly ``plan`` once with the given links and controllers (one per vehicle, in plan order).

    Before the first setpoint: the pre-arm checks (:func:`~ndp_cli.fly.safety.prearm_problems`; a
    failure raises :class:`~ndp_cli.fly.safety.PreArmError`), then ``confirm_arm`` (when given) with
    a description of the vehicles; False raises :class:`~ndp_cli.fly.safety.PreArmError` too.
    """
    wall0 = time.perf_counter()
    period = driver.period_s
    events: list[dict] = []
    logs = {n: VehicleLog() for n in names}
    record = RoundRecord(tuple(names), logs, events, control_period_s=period)
    for name, link, ctl in zip(names, links, controllers, strict=True):
        link.guard.max_body_rate_radps = ctl.nmpc_options.rate_max_radps  # the guard's bound: the NMPC's
        link.connect(connect_timeout_s)
        _event(events, driver.now_s(), name, "connected", getattr(link, "url", ""))
        refused = [k for k, v in configure_streams(link).items() if v != 0]
        if refused:
            _event(events, driver.now_s(), name, "stream_rates_refused", ", ".join(refused))
    _prearm(plan, names, links, confirm_arm)
    # PX4 accepts OFFBOARD once a setpoint has arrived: stream idle setpoints, arm, switch.
    for _ in range(max(1, int(math.ceil(PREFLIGHT_S / period)))):
        for link in links:
            link.set_body_rates(np.zeros(3), 0.0)
        driver.advance(links)
    for name, link in zip(names, links, strict=True):
        link.arm()
        link.set_body_rates(np.zeros(3), 0.0)
        link.start_offboard()
        _event(events, driver.now_s(), name, "offboard")
    # Spin-up on the ground: a throttle ramp well below the take-off throttle fits throttle -> rotor speed.
    steps = max(1, int(round(SPINUP_S / period)))
    for k in range(steps):
        for link, ctl in zip(links, controllers, strict=True):
            thr = ctl.spinup_throttle(k / steps)
            link.set_body_rates(np.zeros(3), thr)
            ctl.last_throttle = thr
        driver.advance(links)
        for link, ctl in zip(links, controllers, strict=True):
            ctl.update_estimator(float(link.state.velocity_W_mps[2]), link.state.q_WB, False, link.state.rpm)
    for name, ctl in zip(names, controllers, strict=True):
        ready = ctl.rotor_map is None or ctl.rotor_map.ready
        _event(events, driver.now_s(), name, "spun_up", "rotor map fitted" if ready else "rotor map not fitted")
    monitors = [SafetyMonitor(plan.room, plan.safety) for _ in names]
    active = [True] * len(names)
    last_rx = [driver.now_s()] * len(names)
    last_t = [link.state.t_s for link in links]
    t_start = driver.now_s()
    flight_s = plan.flight_s
    try:
        while True:
            now = driver.advance(links)
            tick = time.perf_counter()
            t = now - t_start
            if t > flight_s + 1e-9 or not any(active):
                break
            if on_step is not None:
                on_step(t)
            late_s = getattr(driver, "late_s", 0.0)
            for i, (name, link, ctl) in enumerate(zip(names, links, controllers, strict=True)):
                if not active[i]:
                    continue
                s = link.state
                if s.t_s != last_t[i]:
                    last_t[i], last_rx[i] = s.t_s, now
                verdict = monitors[i].check(now, last_rx[i], s.position_W_m, s.q_WB, None, s.velocity_W_mps)
                if verdict.action == sf.LINK_LOST:
                    active[i] = False
                    _event(events, t, name, sf.LINK_LOST, verdict.reason)
                    continue
                if verdict.action == sf.FAILSAFE:
                    active[i] = False
                    _event(events, t, name, "failsafe_land", verdict.reason)
                    _safe(events, t, name, "land", link.land)
                    continue
                ctl.update_estimator(float(s.velocity_W_mps[2]), s.q_WB, not s.on_ground, s.rpm)
                x = state_vector(s.position_W_m, s.velocity_W_mps, s.q_WB)
                cmd = ctl.step(t, x, bus.neighbours(name))
                nmpc_failed = cmd.result.fallback
                verdict = monitors[i].check(now, last_rx[i], s.position_W_m, s.q_WB, nmpc_failed)
                rates, thrust = cmd.rate_B_radps, cmd.thrust_normalized
                if verdict.action == sf.FAILSAFE:
                    active[i] = False
                    _event(events, t, name, "failsafe_hold", verdict.reason)
                    _safe(events, t, name, "hold", link.hold)
                    continue
                if verdict.action == sf.HOVER:
                    rates, thrust = ctl.hover_command(s.q_WB)
                    ctl.last_throttle = thrust
                    _event(events, t, name, "hover_command", verdict.reason)
                link.guard.hover_throttle = ctl.hover_throttle()
                if not link.set_body_rates(rates, thrust):
                    _event(events, t, name, "setpoint_refused", link.guard.last_reason)
                bus.publish(ctl.plan)
                sent = time.perf_counter()
                res = cmd.result
                logs[name].add(
                    t_s=t, vehicle_t_s=s.t_s, position_W_m=s.position_W_m.copy(),
                    velocity_W_mps=s.velocity_W_mps.copy(), velocity_B_mps=s.velocity_B_mps.copy(),
                    q_WB=s.q_WB.copy(), omega_B_radps=s.omega_B_radps.copy(),
                    specific_force_B_mps2=np.asarray(s.specific_force_B_mps2, float).copy(),
                    rpm=np.asarray(s.rpm, float).copy(), battery_v=float(s.battery_v), reference_m=cmd.reference_m,
                    rate_cmd_B_radps=np.asarray(rates, float), thrust_normalized=float(thrust),
                    thrust_n=cmd.thrust_n, fd_pred_W_n=cmd.f_d_W_n, solve_time_us=res.solve_time_s * 1e6,
                    step_time_us=cmd.step_time_s * 1e6, deadline_missed=bool(sent - tick + max(late_s, 0.0) > period),
                    latency_us=(sent - tick + max(late_s, 0.0)) * 1e6, late_us=max(late_s, 0.0) * 1e6,
                    solver_status=res.status if verdict.action != sf.HOVER else "hover_command",
                    throttle_scale_n=ctl.estimator.scale_n, verdict=verdict.action,
                )
    except KeyboardInterrupt:
        record.interrupted = True
        _event(events, driver.now_s() - t_start, "*", "interrupted", "landing every vehicle")
        _land_all(plan, names, links, driver, active, events, t_start)
        record.wall_s = time.perf_counter() - wall0
        raise InterruptedRound(record) from None
    _land_all(plan, names, links, driver, active, events, t_start)
    record.wall_s = time.perf_counter() - wall0
    return record


def _prearm(plan: FlightPlan, names: list[str], links: list, confirm_arm: Callable[[str], bool] | None) -> None:
    """Refuse to arm on a failed pre-arm check or a declined confirmation (nothing sent yet)."""
    problems = sf.prearm_problems(plan, [link.state for link in links])
    if problems:
        raise sf.PreArmError("pre-arm check failed, nothing armed: " + "; ".join(m for _, m in problems),
                             path=plan.source, field=problems[0][0])
    if confirm_arm is not None:
        lines = [f"{name} at {getattr(link, 'url', '')}: position {np.round(link.state.position_W_m, 2).tolist()} m "
                 f"(start {list(v.start_m)} m), mode {link.state.mode_name}"
                 for name, link, v in zip(names, links, plan.vehicles, strict=True)]
        if not confirm_arm("\n".join(lines)):
            raise sf.PreArmError("arming not confirmed; nothing armed", path=plan.source)


class InterruptedRound(KeyboardInterrupt):
    """Raised after an interrupted round has landed its vehicles; carries what was recorded."""

    def __init__(self, record: RoundRecord):
        super().__init__("interrupted")
        self.record = record


def _land_all(plan, names, links, driver, active, events, t_start) -> None:
    """Stop streaming, land the vehicles still under offboard control, wait until all are down and disarmed."""
    for i, (name, link) in enumerate(zip(names, links, strict=True)):
        if active[i]:
            active[i] = False
            if _safe(events, driver.now_s() - t_start, name, "land", link.land):
                _event(events, driver.now_s() - t_start, name, "land")
    deadline = driver.now_s() + LANDING_TIMEOUT_S
    while driver.now_s() < deadline:
        driver.wait(links, 0.25)
        if all((not link.state.armed) for link in links):
            break
    for name, link in zip(names, links, strict=True):
        s = link.state
        if s.armed and s.on_ground:
            _safe(events, driver.now_s() - t_start, name, "disarm", link.disarm)
        _event(events, driver.now_s() - t_start, name, "landed" if s.on_ground else "not_landed",
               f"armed={link.state.armed}")
