"""A vehicle's whole flight as one flat trajectory: take-off, hover, pattern, hover, descent.

Each phase is a minimum-snap polynomial (zero derivatives at both ends of the
phase, so phases join at rest) with explicit segment durations, built on
:func:`ndp_cli.control.trajectory.min_derivative_polynomial`. Times in s from
the start of the take-off, positions world ENU.
"""

from __future__ import annotations

import hashlib

import numpy as np

from ndp_cli.control.trajectory import (
    FlatOutputs,
    PiecewisePolynomial,
    SharedBreaksEvaluator,
    min_derivative_polynomial,
)
from ndp_cli.plan.experiment import FlightPlan, VehiclePlan

TAKEOFF_CLEARANCE_M = 0.0


class _Phase:
    def __init__(self, t0_s: float, points_m: np.ndarray, durations_s: np.ndarray):
        self.t0_s = t0_s
        self.axes: list[PiecewisePolynomial] = [
            min_derivative_polynomial(points_m[:, a], durations_s, 4) for a in range(3)
        ]
        self.t1_s = t0_s + float(np.sum(durations_s))
        self.evaluator = SharedBreaksEvaluator(self.axes)

    def derivative(self, t_s: np.ndarray, k: int) -> np.ndarray:
        return np.stack([ax.evaluate(t_s - self.t0_s, k) for ax in self.axes], axis=-1)


class FlightPath:
    """``flat_outputs(t_s)`` of one vehicle over its whole timeline (yaw held at the plan's yaw)."""

    def __init__(self, plan: FlightPlan, vehicle: VehiclePlan):
        wp = np.asarray(vehicle.waypoints_m, dtype=float)
        start = np.asarray(vehicle.start_m, dtype=float)
        first, last = wp[0], wp[-1]
        land = np.array([last[0], last[1], plan.landing_height_m])
        t_pattern, t_end = plan.pattern_window_s
        self.yaw_rad = vehicle.yaw_rad
        legs = plan.leg_durations
        if plan.stop_at_waypoints:  # a phase per leg: at rest at every waypoint
            t_legs = t_pattern + np.concatenate([[0.0], np.cumsum(legs)[:-1]])
            pattern = [_Phase(float(t0), wp[k:k + 2], legs[k:k + 1]) for k, t0 in enumerate(t_legs)]
        else:
            pattern = [_Phase(t_pattern, wp, legs)]
        self.phases = [
            _Phase(0.0, np.stack([start, first]), np.array([plan.takeoff_s])),
            _Phase(plan.takeoff_s, np.stack([first, first]), np.array([plan.settle_s])),
            *pattern,
            _Phase(t_end, np.stack([last, last]), np.array([plan.settle_s])),
            _Phase(t_end + plan.settle_s, np.stack([last, land]), np.array([plan.descent_s])),
        ]
        self.duration_s = self.phases[-1].t1_s
        digest = hashlib.blake2b(np.float64(self.yaw_rad).tobytes(), digest_size=16)
        for ph in self.phases:
            digest.update(np.float64(ph.t0_s).tobytes())
            for ax in ph.axes:
                digest.update(ax.breaks_s.tobytes() + ax.coefficients.tobytes())
        self.fingerprint = digest.digest()  # the path's numbers: equal fingerprints, equal flat outputs

    def derivative(self, t_s: np.ndarray | float, k: int) -> np.ndarray:
        t = np.atleast_1d(np.asarray(t_s, dtype=float))
        out = np.empty((len(t), 3))
        starts = np.array([ph.t0_s for ph in self.phases])
        idx = np.clip(np.searchsorted(starts, t, side="right") - 1, 0, len(self.phases) - 1)
        for i in np.unique(idx):
            sel = idx == i
            out[sel] = self.phases[i].derivative(t[sel], k)
        return out

    def flat_outputs(self, t_s: np.ndarray | float) -> FlatOutputs:
        t = np.atleast_1d(np.asarray(t_s, dtype=float))
        yaw = np.full(len(t), self.yaw_rad)
        d = [np.empty((len(t), 3)) for _ in range(4)]  # the numbers of derivative(t, k), k = 0..3
        starts = np.array([ph.t0_s for ph in self.phases])
        idx = np.clip(np.searchsorted(starts, t, side="right") - 1, 0, len(self.phases) - 1)
        for i in np.unique(idx):
            sel = idx == i
            phase = self.phases[i]
            values = phase.evaluator.evaluate(t[sel] - phase.t0_s)
            for k in range(4):
                d[k][sel] = values[k]
        return FlatOutputs(t, d[0], d[1], d[2], d[3], yaw, np.zeros(len(t)))
