"""Experiment plan files: reading one (every field checked, the planned separation included) and writing one.

A plan (:class:`~ndp_cli.plan.experiment.FlightPlan`) is a TOML file, world ENU, SI units::

    name = "paper_experiment"
    rounds = 3
    control_rate_hz = 50.0          # 60.0 as in the paper
    takeoff_s = 3.0                 # ground -> first waypoint
    settle_s = 2.0                  # hover before and after the pattern
    leg_s = 6.0                     # duration of every pattern segment (all vehicles in step)
    # leg_durations_s = [6.0, ...]  # or one duration per leg (overrides leg_s)
    # stop_at_waypoints = false     # true: every leg starts and ends at rest (a campaign's passes)
    landing_height_m = 0.3          # descend to this, then MAV_CMD_NAV_LAND

    [room]                          # the geofence box
    min_m = [-3.5, -2.0, 0.0]
    max_m = [3.5, 2.0, 3.0]
    margin_m = 0.1                  # the fence is the room shrunk by this (not below the floor)

    [safety]
    max_tilt_deg = 45.0
    link_timeout_s = 0.5
    max_nmpc_failures = 10          # consecutive failed solves before the failsafe
    max_start_offset_m = 0.3        # pre-arm: every vehicle within this of its start_m
    min_separation_m = 0.5          # starts (and, pre-arm, the vehicles) at least this far apart
    min_path_separation_m = 0.3     # every pair's planned positions, take-off to landing, at least this far apart
    max_tracking_rmse_m = 0.5       # a round whose vehicle's 3-D tracking RMSE over the pattern exceeds this failed
    max_missed_deadline_fraction = 0.1  # and, in real time, one whose vehicle missed more of its deadlines

    [frames]                        # how the vehicles' positions reach the plan's frame (ndp_cli.fly.frames)
    mode = "shared"                 # "shared": as reported, plus the origins (motion capture: one exact frame)
                                    # "arming": each vehicle's frame shifted so that it stands at its start_m
    max_offset_m = 1.5              # "arming": refuse a vehicle whose shift from its origin exceeds this
    [frames.origins]                # where a vehicle's local origin lies in the plan's frame (default 0, 0, 0)
    uav1 = [0.0, 1.0, 0.0]

    [gating]
    horizontal_radius_m = 1.0       # the authors' gating of the predicted downwash
    above_only = true               # and only from a neighbour higher than the ego by min_height_m
    min_height_m = 0.1

    [[vehicles]]
    name = "uav0"
    start_m = [-1.5, 0.0, 0.0]
    waypoints_m = [[-1.5, 0.0, 1.0], [1.5, 0.0, 1.0], ...]

Any number of vehicles (up to 8) fly in step; their starts keep ``min_separation_m`` and their
planned paths ``min_path_separation_m`` between every pair (:mod:`ndp_cli.plan.separation`).
Each vehicle's timeline is the same: take-off from ``start_m`` to its first
waypoint, hover, the pattern through its waypoints (one leg of ``leg_s``, or of
its ``leg_durations_s`` entry, per segment; smooth through the waypoints, or at
rest at each with ``stop_at_waypoints``), hover, descend above its last
waypoint, land. The tracking metrics
cover the pattern (:attr:`FlightPlan.pattern_window_s`). That reference path, not only its
waypoints, stays inside the fence and ``margin_m`` above the floor while airborne (:mod:`ndp_cli.plan.bounds`).
"""

from __future__ import annotations

import dataclasses
import math
import re
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from ndp_cli.artifacts import write_text_atomic
from ndp_cli.model.tomlio import dumps_toml, read_toml
from ndp_cli.plan import separation
from ndp_cli.plan.bounds import reference_bounds_problem
from ndp_cli.plan.experiment import (
    CONTROL_RATE_RANGE_HZ,
    FRAME_MODES,
    MAX_FLIGHT_S,
    RANGES,
    FlightPlan,
    Frames,
    Gating,
    PlanError,
    Room,
    SafetyLimits,
    VehiclePlan,
)

_TOP = {
    "name", "rounds", "control_rate_hz", "takeoff_s", "settle_s", "leg_s", "landing_height_m", "descent_s",
    "room", "safety", "gating", "vehicles", "leg_durations_s", "stop_at_waypoints", "frames",
}


def _fail(path: str, field: str, expected: str, value: Any) -> PlanError:
    return PlanError(f"expected {expected}, got {value!r}", path=path, field=field)


def _number(data: Mapping[str, Any], key: str, default: float, path: str, prefix: str = "",
            positive: bool = True, unit: str | None = None) -> float:
    """``data[key]`` (or ``default``): a finite number, positive unless told, within :data:`RANGES` if listed."""
    value = data.get(key, default)
    field = f"{prefix}{key}"
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise _fail(path, field, "a finite number", value)
    if positive and value <= 0:
        raise _fail(path, field, "a positive number", value)
    bounds = RANGES.get(re.sub(r"\[\d+\]", "", field))  # vehicles[2].yaw_rad: vehicles.yaw_rad
    _within(path, field, value, bounds, field.rsplit("_", 1)[-1] if unit is None else unit)
    return float(value)


def _within(path: str, field: str, value: float, bounds: tuple[float, float] | None, unit: str) -> None:
    if bounds is not None and not bounds[0] <= value <= bounds[1]:
        raise _fail(path, field, f"a value from {bounds[0]:g} to {bounds[1]:g} {unit}".rstrip(), value)


def _integer(data: Mapping[str, Any], key: str, default: int, path: str, prefix: str = "") -> int:
    value = data.get(key, default)
    field = f"{prefix}{key}"
    lo, hi = RANGES[field]
    if isinstance(value, bool) or not isinstance(value, int) or not lo <= value <= hi:
        raise _fail(path, field, f"an integer from {lo} to {hi}", value)
    return value


def _point(value: Any, path: str, field: str) -> tuple[float, float, float]:
    if (not isinstance(value, list) or len(value) != 3
            or not all(isinstance(c, (int, float)) and not isinstance(c, bool) and math.isfinite(c) for c in value)):
        raise _fail(path, field, "a point [x, y, z] in m", value)
    return (float(value[0]), float(value[1]), float(value[2]))


def _check_keys(data: Mapping[str, Any], allowed: set[str], path: str, prefix: str) -> None:
    unknown = sorted(set(data) - allowed)
    if unknown:
        raise PlanError(f"unknown key (allowed: {sorted(allowed)})", path=path, field=f"{prefix}{unknown[0]}")


def _table(data: Mapping[str, Any], key: str, path: str) -> Mapping[str, Any]:
    value = data.get(key, {})
    if not isinstance(value, Mapping):
        raise _fail(path, key, "a table", value)
    return value


def plan_from_dict(data: Mapping[str, Any], path: str | Path = "<plan>") -> FlightPlan:
    """Build and validate a plan; every error names the file and the field."""
    p = str(path)
    _check_keys(data, _TOP, p, "")
    name = data.get("name", Path(p).stem)
    if not isinstance(name, str) or not name:
        raise _fail(p, "name", "a non-empty string", name)
    rounds = _integer(data, "rounds", 3, p)
    rate = _number(data, "control_rate_hz", 50.0, p)
    _within(p, "control_rate_hz", rate, CONTROL_RATE_RANGE_HZ, "Hz (what the vehicle's dynamics and the NMPC allow)")

    room_d = _table(data, "room", p)
    _check_keys(room_d, {"min_m", "max_m", "margin_m"}, p, "room.")
    room = Room(
        _point(room_d.get("min_m", list(Room.min_m)), p, "room.min_m"),
        _point(room_d.get("max_m", list(Room.max_m)), p, "room.max_m"),
        _number(room_d, "margin_m", Room.margin_m, p, "room.", positive=False),
    )
    if not np.all(np.asarray(room.max_m) - np.asarray(room.min_m) > 2 * room.margin_m):
        raise _fail(p, "room.max_m", "a box larger than room.min_m by more than twice the margin", room.max_m)
    size = np.asarray(room.max_m) - np.asarray(room.min_m)
    lo, hi = RANGES["room.size_m"]
    if not np.all((size >= lo) & (size <= hi)):
        raise _fail(p, "room.max_m", f"a room {lo:g} to {hi:g} m long along every axis from room.min_m", room.max_m)

    safety_d = _table(data, "safety", p)
    _check_keys(safety_d, {"max_tilt_deg", "link_timeout_s", "max_nmpc_failures", "max_start_offset_m",
                           "min_separation_m", "min_path_separation_m", "max_tracking_rmse_m",
                           "max_missed_deadline_fraction"}, p, "safety.")
    tilt = _number(safety_d, "max_tilt_deg", SafetyLimits.max_tilt_deg, p, "safety.")
    failures = _integer(safety_d, "max_nmpc_failures", SafetyLimits.max_nmpc_failures, p, "safety.")
    safety = SafetyLimits(tilt, _number(safety_d, "link_timeout_s", SafetyLimits.link_timeout_s, p, "safety."),
                          failures,
                          _number(safety_d, "max_start_offset_m", SafetyLimits.max_start_offset_m, p, "safety."),
                          _number(safety_d, "min_separation_m", SafetyLimits.min_separation_m, p, "safety."),
                          _number(safety_d, "min_path_separation_m", SafetyLimits.min_path_separation_m, p,
                                  "safety."),
                          _number(safety_d, "max_tracking_rmse_m", SafetyLimits.max_tracking_rmse_m, p, "safety."),
                          _number(safety_d, "max_missed_deadline_fraction", SafetyLimits.max_missed_deadline_fraction,
                                  p, "safety.", positive=False, unit=""))

    gating_d = _table(data, "gating", p)
    _check_keys(gating_d, {"horizontal_radius_m", "above_only", "min_height_m"}, p, "gating.")
    above = gating_d.get("above_only", Gating.above_only)
    if not isinstance(above, bool):
        raise _fail(p, "gating.above_only", "true or false", above)
    gating = Gating(_number(gating_d, "horizontal_radius_m", Gating.horizontal_radius_m, p, "gating."), above,
                    _number(gating_d, "min_height_m", Gating.min_height_m, p, "gating.", positive=False))

    frames_d = _table(data, "frames", p)
    _check_keys(frames_d, {"mode", "max_offset_m", "origins"}, p, "frames.")
    mode = frames_d.get("mode", Frames.mode)
    if mode not in FRAME_MODES:
        raise _fail(p, "frames.mode", f"one of {list(FRAME_MODES)}", mode)
    origins_d = frames_d.get("origins", {})
    if not isinstance(origins_d, Mapping):
        raise _fail(p, "frames.origins", "a table of vehicle = [x, y, z]", origins_d)

    vehicles_d = data.get("vehicles")
    if not isinstance(vehicles_d, list) or not vehicles_d:
        raise _fail(p, "vehicles", "a list of [[vehicles]] tables", vehicles_d)
    if len(vehicles_d) > 8:
        raise _fail(p, "vehicles", "at most 8 vehicles", len(vehicles_d))
    vehicles = []
    for i, vd in enumerate(vehicles_d):
        prefix = f"vehicles[{i}]."
        if not isinstance(vd, Mapping):
            raise _fail(p, f"vehicles[{i}]", "a table", vd)
        _check_keys(vd, {"name", "start_m", "waypoints_m", "yaw_rad"}, p, prefix)
        vname = vd.get("name", f"uav{i}")
        if not isinstance(vname, str) or not vname.isidentifier():
            raise _fail(p, prefix + "name", "a name of letters, digits and _", vname)
        if "start_m" not in vd:
            raise PlanError("missing key", path=p, field=prefix + "start_m")
        start = _point(vd["start_m"], p, prefix + "start_m")
        wps = vd.get("waypoints_m")
        if not isinstance(wps, list) or len(wps) < 2:
            raise _fail(p, prefix + "waypoints_m", "a list of at least 2 points", wps)
        points = tuple(_point(w, p, f"{prefix}waypoints_m[{k}]") for k, w in enumerate(wps))
        for k, w in enumerate(points):
            if not room.inside(np.asarray(w)) or w[2] <= 0:
                raise _fail(p, f"{prefix}waypoints_m[{k}]", "a point inside the room's fence, above the floor", w)
        if not room.inside(np.asarray(start)):
            raise _fail(p, prefix + "start_m", "a point inside the room's fence", start)
        yaw = _number(vd, "yaw_rad", 0.0, p, prefix, positive=False, unit="rad")
        vehicles.append(VehiclePlan(vname, start, points, yaw))
    names = [v.name for v in vehicles]
    if len(set(names)) != len(names):
        raise _fail(p, "vehicles", "distinct vehicle names", names)
    for j, b in enumerate(vehicles):
        for i, a in enumerate(vehicles[:j]):
            gap = float(np.linalg.norm(np.subtract(b.start_m, a.start_m)))
            if gap < safety.min_separation_m:
                raise PlanError(f"expected a start at least safety.min_separation_m = {safety.min_separation_m:g} m "
                                f"from vehicles[{i}] ({a.name}), got {gap:.2f} m away", path=p,
                                field=f"vehicles[{j}].start_m")
    unknown = sorted(set(origins_d) - set(names))
    if unknown:
        raise _fail(p, f"frames.origins.{unknown[0]}", f"a vehicle of the plan ({', '.join(names)})", unknown[0])
    frames = Frames(mode, _number(frames_d, "max_offset_m", Frames.max_offset_m, p, "frames."),
                    tuple((n, _point(origins_d[n], p, f"frames.origins.{n}")) for n in names if n in origins_d))
    legs = {len(v.waypoints_m) for v in vehicles}
    if len(legs) != 1:
        raise _fail(p, "vehicles", "the same number of waypoints for every vehicle (they fly in step)",
                    {v.name: len(v.waypoints_m) for v in vehicles})
    durations = data.get("leg_durations_s")
    if durations is not None:
        n_legs = len(vehicles[0].waypoints_m) - 1
        lo, hi = RANGES["leg_durations_s"]
        if (not isinstance(durations, list) or len(durations) != n_legs
                or not all(isinstance(d, (int, float)) and not isinstance(d, bool) and math.isfinite(d)
                           and lo <= d <= hi for d in durations)):
            raise _fail(p, "leg_durations_s", f"a list of {n_legs} durations from {lo:g} to {hi:g} s (one per leg)",
                        durations)
        durations = tuple(float(d) for d in durations)
    stop = data.get("stop_at_waypoints", False)
    if not isinstance(stop, bool):
        raise _fail(p, "stop_at_waypoints", "true or false", stop)
    landing = _number(data, "landing_height_m", FlightPlan.landing_height_m, p)
    floor_m, top_m = room.min_m[2], float(room.fence_max_m[2])
    if not floor_m < landing <= top_m:
        raise _fail(p, "landing_height_m", f"a height inside the room, above room.min_m's floor ({floor_m:g} m) and at "
                    f"most the fence's top ({top_m:g} m)", landing)
    plan = FlightPlan(
        name=name,
        vehicles=tuple(vehicles),
        rounds=rounds,
        control_rate_hz=rate,
        takeoff_s=_number(data, "takeoff_s", FlightPlan.takeoff_s, p),
        settle_s=_number(data, "settle_s", FlightPlan.settle_s, p),
        leg_s=_number(data, "leg_s", FlightPlan.leg_s, p),
        landing_height_m=landing,
        descent_s=_number(data, "descent_s", FlightPlan.descent_s, p),
        room=room,
        safety=safety,
        gating=gating,
        frames=frames,
        source=str(path),
        leg_durations_s=durations,
        stop_at_waypoints=stop,
    )
    if plan.flight_s > MAX_FLIGHT_S:
        raise PlanError(f"a flight of {plan.flight_s:.6g} s from take-off to landing; expected at most "
                        f"{MAX_FLIGHT_S:g} s (a battery's flight time)", path=p,
                        field="leg_durations_s" if durations is not None else "leg_s")
    planned = separation.planned_positions(plan)  # every vehicle's reference, for both checks
    field, problem = reference_bounds_problem(plan, planned)
    if problem:
        raise PlanError(problem, path=p, field=field)
    problem = separation.separation_problem(plan, planned)
    if problem:
        raise PlanError(problem, path=p, field="safety.min_path_separation_m")
    return plan


def load_plan(path: str | Path) -> FlightPlan:
    """Read and validate a plan TOML file."""
    return plan_from_dict(read_toml(path, PlanError), path)


def plan_to_dict(plan: FlightPlan) -> dict[str, Any]:
    """The TOML form of ``plan`` (what :func:`plan_from_dict` reads back to an equal plan)."""
    data: dict[str, Any] = {
        "name": plan.name, "rounds": plan.rounds, "control_rate_hz": plan.control_rate_hz,
        "takeoff_s": plan.takeoff_s, "settle_s": plan.settle_s, "leg_s": plan.leg_s,
        "landing_height_m": plan.landing_height_m, "descent_s": plan.descent_s,
    }
    if plan.leg_durations_s is not None:
        data["leg_durations_s"] = list(plan.leg_durations_s)
    if plan.stop_at_waypoints:
        data["stop_at_waypoints"] = True
    for key, section in (("room", plan.room), ("safety", plan.safety), ("gating", plan.gating)):
        data[key] = {f.name: (list(v) if isinstance(v := getattr(section, f.name), tuple) else v)
                     for f in dataclasses.fields(section)}
    if plan.frames != Frames():
        data["frames"] = {"mode": plan.frames.mode, "max_offset_m": plan.frames.max_offset_m}
        if plan.frames.origins:
            data["frames"]["origins"] = {n: list(o) for n, o in plan.frames.origins}
    data["vehicles"] = [{"name": v.name, "start_m": list(v.start_m), "waypoints_m": [list(w) for w in v.waypoints_m],
                         "yaw_rad": v.yaw_rad} for v in plan.vehicles]
    return data


def write_plan(plan: FlightPlan, path: str | Path) -> Path:
    """Write ``plan`` as a plan TOML file (atomically) and return its path."""
    return write_text_atomic(Path(path), dumps_toml(plan_to_dict(plan), f"ndp flight plan '{plan.name}'"))
