"""Whether a plan's reference paths stay inside its room, not only its waypoints.

The pattern is one smooth minimum-snap path through the waypoints (unless
``stop_at_waypoints``), and between legs of unequal duration such a path can
swing far past them: a fast leg beside a slow one overshoots by metres, below
the floor or out of the fence. Every vehicle's reference (world ENU, m), at
every control period from take-off to the end of the descent, must stay inside
the fence (the room shrunk by ``room.margin_m``); after the take-off and before
the descent it must also keep ``room.margin_m`` above the floor. A plan whose
reference does not is refused when it is read, naming the vehicle, the time and
the point.
"""

from __future__ import annotations

import numpy as np

from ndp_cli.plan.experiment import FlightPlan

TOLERANCE_M = 1e-9  # a path at rest on a waypoint at the fence's edge stays inside it


def reference_bounds_problem(plan: FlightPlan, planned: tuple[np.ndarray, np.ndarray] | None = None) -> tuple[str, str]:
    """``(field, message)`` for the first vehicle whose reference leaves the fence (``("", "")`` when none does).

    ``planned``: :func:`~ndp_cli.plan.separation.planned_positions` of ``plan``, when the caller has it."""
    from ndp_cli.plan.separation import planned_positions

    t, positions = planned if planned is not None else planned_positions(plan)
    lo, hi = plan.room.fence_min_m, plan.room.fence_max_m
    t_airborne0, t_end = plan.takeoff_s, plan.pattern_window_s[1] + plan.settle_s
    airborne = (t >= t_airborne0) & (t <= t_end)
    floor_m = plan.room.min_m[2] + plan.room.margin_m
    for i, (vehicle, p) in enumerate(zip(plan.vehicles, positions, strict=True)):
        low = np.where(airborne, floor_m, min(vehicle.start_m[2], plan.landing_height_m, floor_m))
        finite = np.all(np.isfinite(p), axis=1)
        out = (~finite | np.any(p[:, :2] < lo[:2] - TOLERANCE_M, axis=1) | np.any(p > hi + TOLERANCE_M, axis=1)
               | (p[:, 2] < low - TOLERANCE_M))
        if np.any(out):
            k = int(np.argmax(out))
            where = ("not finite" if not finite[k] else
                     "below the floor's margin" if p[k, 2] < low[k] - TOLERANCE_M else "outside the fence")
            point = "[" + ", ".join(f"{c:.2f}" for c in p[k]) + "]"
            how = ("" if plan.stop_at_waypoints else
                   "; the smooth path through the waypoints swings past them between legs of unequal duration: "
                   "even out leg_durations_s, set stop_at_waypoints = true or move the waypoints")
            return (f"vehicles[{i}].waypoints_m",
                    f"expected {vehicle.name}'s reference inside the room's fence and at least room.margin_m = "
                    f"{plan.room.margin_m:g} m above the floor while airborne, got {point} m ({where}) at "
                    f"t = {t[k]:.2f} s{how}")
    return "", ""
