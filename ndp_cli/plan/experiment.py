"""The experiment plan: vehicles, their starts and waypoints, the room (geofence), timing, safety limits, gating
and frames, as frozen dataclasses (world ENU, SI units), with the range of every number a plan may hold.

:mod:`ndp_cli.plan.files` reads a plan file into a :class:`FlightPlan`, checking every field, and writes one.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np

from ndp_cli.errors import NdpError


class PlanError(NdpError):
    """An experiment plan has a missing or unknown key or an invalid value."""


@dataclasses.dataclass(frozen=True)
class VehiclePlan:
    name: str
    start_m: tuple[float, float, float]
    waypoints_m: tuple[tuple[float, float, float], ...]
    yaw_rad: float = 0.0


@dataclasses.dataclass(frozen=True)
class Room:
    min_m: tuple[float, float, float] = (-3.5, -2.0, 0.0)
    max_m: tuple[float, float, float] = (3.5, 2.0, 3.0)
    margin_m: float = 0.1

    @property
    def fence_min_m(self) -> np.ndarray:
        lo = np.asarray(self.min_m, dtype=float) + self.margin_m
        lo[2] = -math.inf  # the floor is no fence: the vehicle rests on it
        return lo

    @property
    def fence_max_m(self) -> np.ndarray:
        return np.asarray(self.max_m, dtype=float) - self.margin_m

    def inside(self, p_m: np.ndarray) -> bool:
        p = np.asarray(p_m, dtype=float)
        return bool((p >= self.fence_min_m).all() and (p <= self.fence_max_m).all())


# The control rate: below 20 Hz the NMPC's body-rate commands, each held for a period, flip the paper's vehicle
# in the SITL (15 Hz: both vehicles past 45 deg of tilt; 20 Hz flies); 30 Hz keeps a margin of 1.5. Above
# 250 Hz a period (4 ms) is within the NMPC step's tail on a loaded core (p95 about 4 ms with two vehicles in
# one process), and faster than the telemetry it acts on. Measured by benchmarks/control_rate.py.
CONTROL_RATE_RANGE_HZ = (30.0, 250.0)
# Every other number of a plan, as [low, high] in its unit (a duration in s, a length in m).
RANGES: dict[str, tuple[float, float]] = {
    "rounds": (1, 1000),
    "takeoff_s": (0.5, 60.0),
    "settle_s": (0.1, 60.0),
    "leg_s": (0.2, 600.0),
    "leg_durations_s": (0.2, 600.0),
    "descent_s": (0.5, 60.0),
    "room.margin_m": (0.0, 2.0),
    "room.size_m": (0.5, 1000.0),  # max_m - min_m along every axis
    "safety.max_tilt_deg": (10.0, 80.0),
    "safety.link_timeout_s": (0.1, 3.0),  # telemetry older than this stops the stream: a few seconds at most
    "safety.max_nmpc_failures": (1, 100),  # consecutive: 100 is 2 s of hover commands at 50 Hz
    "safety.max_start_offset_m": (0.01, 2.0),
    "safety.min_separation_m": (0.1, 20.0),
    "safety.min_path_separation_m": (0.1, 20.0),
    "safety.max_tracking_rmse_m": (0.01, 2.0),
    "safety.max_missed_deadline_fraction": (0.0, 1.0),
    "gating.horizontal_radius_m": (0.01, 10.0),
    "gating.min_height_m": (0.0, 5.0),
    "vehicles.yaw_rad": (-2 * math.pi, 2 * math.pi),
    "frames.max_offset_m": (0.01, 5.0),
}
MAX_FLIGHT_S = 3600.0  # take-off to landing: no multirotor battery lasts longer


@dataclasses.dataclass(frozen=True)
class SafetyLimits:
    max_tilt_deg: float = 45.0
    link_timeout_s: float = 0.5
    max_nmpc_failures: int = 10
    max_start_offset_m: float = 0.3  # pre-arm: each vehicle at most this far from its plan start (3-D)
    min_separation_m: float = 0.5  # plan starts and, pre-arm, the vehicles at least this far apart (3-D)
    # every pair of vehicles along the planned paths, at every control period from take-off to the end of the
    # descent (3-D; :mod:`ndp_cli.plan.separation`)
    min_path_separation_m: float = 0.3
    # a round fails when a vehicle's 3-D tracking RMSE over the pattern, or (in real time) the share of its control
    # steps whose command went out after the period, exceeds these (:func:`ndp_cli.fly.runner.bound_failures`)
    max_tracking_rmse_m: float = 0.5
    max_missed_deadline_fraction: float = 0.1


FRAME_MODES = ("shared", "arming")


@dataclasses.dataclass(frozen=True)
class Frames:
    """How each vehicle's reported position (its local frame, ENU) maps into the plan's frame (a shift)."""

    mode: str = "shared"  # "shared": reported + origin; "arming": shifted so that it stands at its start at arming
    max_offset_m: float = 1.5  # "arming": the largest shift from the vehicle's origin (3-D)
    origins: tuple[tuple[str, tuple[float, float, float]], ...] = ()  # (vehicle, its local origin in the plan's frame)

    def origin_m(self, vehicle: str) -> np.ndarray:
        return np.asarray(dict(self.origins).get(vehicle, (0.0, 0.0, 0.0)), dtype=float)


@dataclasses.dataclass(frozen=True)
class Gating:
    horizontal_radius_m: float = 1.0
    above_only: bool = True  # a neighbour counts only while higher than the ego by min_height_m (downwash falls)
    min_height_m: float = 0.1


@dataclasses.dataclass(frozen=True)
class FlightPlan:
    name: str
    vehicles: tuple[VehiclePlan, ...]
    rounds: int = 3
    control_rate_hz: float = 50.0
    takeoff_s: float = 3.0
    settle_s: float = 2.0
    leg_s: float = 6.0
    landing_height_m: float = 0.3
    descent_s: float = 3.0
    room: Room = Room()
    safety: SafetyLimits = SafetyLimits()
    gating: Gating = Gating()
    frames: Frames = Frames()
    source: str | None = None
    leg_durations_s: tuple[float, ...] | None = None  # None: leg_s for every leg
    stop_at_waypoints: bool = False

    @property
    def legs(self) -> int:
        return len(self.vehicles[0].waypoints_m) - 1

    @property
    def leg_durations(self) -> np.ndarray:
        """Duration of every pattern leg (s)."""
        if self.leg_durations_s is not None:
            return np.asarray(self.leg_durations_s, dtype=float)
        return np.full(self.legs, self.leg_s)

    @property
    def pattern_window_s(self) -> tuple[float, float]:
        """Start and end of the pattern on the round's clock (s from the start of the take-off)."""
        t0 = self.takeoff_s + self.settle_s
        return t0, t0 + float(np.sum(self.leg_durations))

    @property
    def flight_s(self) -> float:
        """Take-off to the landing command."""
        return self.pattern_window_s[1] + self.settle_s + self.descent_s

    def replace(self, **changes: Any) -> FlightPlan:
        return dataclasses.replace(self, **changes)
