"""Separation of a plan's vehicles along their planned paths, for any number of vehicles.

Every pair of the plan's vehicles, at every control period
of the whole flight (take-off from ``start_m`` to the end of the descent), from
the reference paths :class:`~ndp_cli.plan.path.FlightPath` builds: the 3-D
distance between the two planned positions (world ENU, m). A plan whose paths
bring two vehicles closer than ``safety.min_path_separation_m`` is refused when
it is read, naming the pair and the time.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ndp_cli.plan.experiment import FlightPlan


@dataclasses.dataclass(frozen=True)
class ClosestApproach:
    """The least planned distance of one pair of vehicles."""

    a: str
    b: str
    distance_m: float
    t_s: float  # on the round's clock (from the start of the take-off)


def planned_positions(plan: FlightPlan, rate_hz: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """``(t_s (n,), positions (vehicles, n, 3))``: every vehicle's reference over the whole flight."""
    from ndp_cli.plan.path import FlightPath

    rate = rate_hz or plan.control_rate_hz
    t = np.arange(0.0, plan.flight_s + 0.5 / rate, 1.0 / rate)
    return t, np.stack([FlightPath(plan, v).derivative(t, 0) for v in plan.vehicles])


def closest_approaches(plan: FlightPlan, rate_hz: float | None = None,
                       planned: tuple[np.ndarray, np.ndarray] | None = None) -> list[ClosestApproach]:
    """The closest planned approach of every pair of the plan's vehicles, closest first (``planned``: the
    plan's :func:`planned_positions` at ``rate_hz``, when the caller has them)."""
    t, p = planned if planned is not None else planned_positions(plan, rate_hz)
    out = []
    for j in range(len(plan.vehicles)):
        for i in range(j):
            d = np.linalg.norm(p[j] - p[i], axis=1)
            k = int(np.argmin(d))
            out.append(ClosestApproach(plan.vehicles[i].name, plan.vehicles[j].name, float(d[k]), float(t[k])))
    return sorted(out, key=lambda c: c.distance_m)


def separation_problem(plan: FlightPlan, planned: tuple[np.ndarray, np.ndarray] | None = None) -> str:
    """What is wrong with the plan's planned separation ("" when every pair keeps its distance; ``planned``: the
    plan's :func:`planned_positions`, when the caller has them)."""
    if len(plan.vehicles) < 2:
        return ""
    worst = closest_approaches(plan, planned=planned)[0]
    limit = plan.safety.min_path_separation_m
    if worst.distance_m < limit:
        return (f"expected planned paths at least safety.min_path_separation_m = {limit:g} m apart, got "
                f"{worst.a} and {worst.b} {worst.distance_m:.2f} m apart at t = {worst.t_s:.2f} s")
    return ""
