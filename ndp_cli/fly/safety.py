"""The safety monitor of one vehicle: usable telemetry, geofence, tilt limit, link loss, NMPC failures.

Checked at every control step on the latest telemetry (ENU). Its verdict is
one of :data:`OK`, :data:`HOVER` (the NMPC failed this step: send a hover
command), :data:`FAILSAFE` (telemetry that is not finite or whose attitude is
not a unit quaternion, fence breach, tilt beyond the limit or repeated NMPC
failures: switch the vehicle to hold or land and stop streaming) and
:data:`LINK_LOST` (no telemetry within the timeout: stop streaming and leave
the vehicle to its own offboard-loss failsafe).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from ndp_cli.errors import NdpError
from ndp_cli.model.dynamics import thrust_axis_up
from ndp_cli.plan.experiment import FlightPlan, Room, SafetyLimits

OK = "ok"
HOVER = "hover"
FAILSAFE = "failsafe"
LINK_LOST = "link_lost"
UNIT_NORM_TOLERANCE = 0.05  # |q| of telemetry may differ from 1 by this (estimators normalize far better)


@dataclasses.dataclass(frozen=True)
class Verdict:
    action: str
    reason: str = ""


def telemetry_problem(position_W_m, q_WB, velocity_W_mps=None) -> str:
    """Why this telemetry cannot be flown on ("" when it can): non-finite values or a non-unit attitude."""
    p = np.asarray(position_W_m, dtype=float)
    if p.shape != (3,) or not np.isfinite(p).all():
        return f"position {p.tolist()}"
    if velocity_W_mps is not None:
        v = np.asarray(velocity_W_mps, dtype=float)
        if v.shape != (3,) or not np.isfinite(v).all():
            return f"velocity {v.tolist()}"
    q = np.asarray(q_WB, dtype=float)
    if q.shape != (4,) or not np.isfinite(q).all():
        return f"attitude {q.tolist()}"
    norm = float(np.linalg.norm(q))
    if abs(norm - 1.0) > UNIT_NORM_TOLERANCE:
        return f"attitude of norm {norm:.3g} (expected a unit quaternion)"
    return ""


def tilt_deg_of(q_WB) -> float:
    """Angle between body z and world z in degrees, of a unit quaternion (call :func:`telemetry_problem` first)."""
    q = np.asarray(q_WB, dtype=float)
    cos_tilt = float(thrust_axis_up(q / np.linalg.norm(q)))
    return math.degrees(math.acos(min(max(cos_tilt, -1.0), 1.0)))


class PreArmError(NdpError):
    """A vehicle failed a pre-arm check: nothing was armed."""


def prearm_problems(plan: FlightPlan, states: list) -> list[tuple[str, str]]:
    """``(plan field, what is wrong)`` for every reason not to arm the plan's vehicles; empty: arm.

    ``states`` are the vehicles' latest telemetry in plan order (``position_W_m``, ``q_WB``, ``armed``, ENU).
    Each vehicle must report usable telemetry, stand within ``safety.max_start_offset_m`` of its plan
    start, inside the fence, level within ``safety.max_tilt_deg``, disarmed, and at least
    ``safety.min_separation_m`` from every other vehicle.
    """
    lim = plan.safety
    problems: list[tuple[str, str]] = []
    usable = []
    for k, (v, s) in enumerate(zip(plan.vehicles, states, strict=True)):
        p = np.asarray(s.position_W_m, dtype=float)
        where = np.round(p, 2).tolist()
        bad = telemetry_problem(p, s.q_WB)
        if bad:
            problems.append((f"vehicles[{k}]", f"{v.name} reports unusable telemetry ({bad})"))
            continue
        usable.append((k, v, p))
        offset = float(np.linalg.norm(p - np.asarray(v.start_m, dtype=float)))
        if offset > lim.max_start_offset_m:
            problems.append(("safety.max_start_offset_m",
                             f"{v.name} stands at {where} m, {offset:.2f} m from its start {list(v.start_m)} m "
                             f"(at most {lim.max_start_offset_m:g} m)"))
        if not plan.room.inside(p):
            problems.append(("room", f"{v.name} stands at {where} m, outside the fence"))
        tilt = tilt_deg_of(s.q_WB)
        if tilt > lim.max_tilt_deg:
            problems.append(("safety.max_tilt_deg", f"{v.name} is tilted {tilt:.1f} deg"))
        if getattr(s, "armed", False):
            problems.append((f"vehicles[{k}]", f"{v.name} is already armed"))
    for j, (_, b, pb) in enumerate(usable):
        for _, a, pa in usable[:j]:
            gap = float(np.linalg.norm(pb - pa))
            if gap < lim.min_separation_m:
                problems.append(("safety.min_separation_m", f"{a.name} and {b.name} stand {gap:.2f} m apart "
                                 f"(at least {lim.min_separation_m:g} m)"))
    return problems


class SafetyMonitor:
    def __init__(self, room: Room, limits: SafetyLimits):
        self.room = room
        self.limits = limits
        self.consecutive_failures = 0
        self.tripped: Verdict | None = None

    def check(self, now_s: float, last_telemetry_s: float, position_W_m: np.ndarray, q_WB: np.ndarray,
              nmpc_failed: bool | None, velocity_W_mps: np.ndarray | None = None) -> Verdict:
        """Verdict for this control step (``now_s`` and ``last_telemetry_s`` on the controller's clock).

        ``nmpc_failed`` None checks the telemetry only (before the solve), leaving the failure count alone.
        """
        if self.tripped is not None:
            return self.tripped
        if not math.isfinite(last_telemetry_s) or now_s - last_telemetry_s > self.limits.link_timeout_s:
            return self._trip(LINK_LOST, f"no telemetry for {now_s - last_telemetry_s:.2f} s")
        problem = telemetry_problem(position_W_m, q_WB, velocity_W_mps)
        if problem:
            return self._trip(FAILSAFE, f"unusable telemetry: {problem}")
        if not self.room.inside(position_W_m):
            p = np.round(np.asarray(position_W_m, dtype=float), 2).tolist()
            return self._trip(FAILSAFE, f"geofence breached at {p} m")
        tilt_deg = tilt_deg_of(q_WB)
        if tilt_deg > self.limits.max_tilt_deg:
            return self._trip(FAILSAFE, f"tilt {tilt_deg:.1f} deg beyond {self.limits.max_tilt_deg:g} deg")
        if nmpc_failed is None:
            return Verdict(OK)
        if nmpc_failed:
            self.consecutive_failures += 1
            if self.consecutive_failures >= self.limits.max_nmpc_failures:
                return self._trip(FAILSAFE, f"{self.consecutive_failures} consecutive NMPC failures")
            return Verdict(HOVER, "NMPC failure")
        self.consecutive_failures = 0
        return Verdict(OK)

    def _trip(self, action: str, reason: str) -> Verdict:
        self.tripped = Verdict(action, reason)
        return self.tripped
