"""Before arming: the model bundle's forces at the states a flight will ask it about, against the vehicle's weight.

The states are those of the plan: for every vehicle this process flies and every other vehicle of the plan,
``[p_other - p_ego, v_other - v_ego]`` (world ENU, m and m/s; with the ``air`` inputs ``v_ego`` after them)
along the planned paths from take-off to the end of the descent, where the predictor's gating lets the network
be asked (a neighbour within the horizontal radius, and above by ``min_height_m`` with ``above_only``). With them,
a grid over the training support's box (:func:`ndp_cli.model.bundle.check_forces`): the NMPC's predicted states stray
from the plan, and a network that is plausible only on the plan's line is not.
"""

from __future__ import annotations

import numpy as np

from ndp_cli.model.bundle import Bundle, ForceCheck, check_forces
from ndp_cli.model.vehicle import Vehicle
from ndp_cli.plan.experiment import FlightPlan

SAMPLE_RATE_HZ = 10.0  # along the planned paths: the NMPC's node spacing (dt_pred 0.1 s)


def plan_features(plan: FlightPlan, egos: list[int], rate_hz: float = SAMPLE_RATE_HZ,
                  own_velocity: bool = False) -> np.ndarray:
    """The network's inputs (n, 6) for the ego vehicles ``egos`` (plan indices) along the plan, gated; with
    ``own_velocity`` (n, 9): the ego's velocity after them (the ``air`` inputs)."""
    from ndp_cli.plan.path import FlightPath

    t = np.arange(0.0, plan.flight_s + 0.5 / rate_hz, 1.0 / rate_hz)
    paths = [FlightPath(plan, v) for v in plan.vehicles]
    p = np.stack([path.derivative(t, 0) for path in paths])
    v = np.stack([path.derivative(t, 1) for path in paths])
    gating = plan.gating
    rows = []
    for i in egos:
        for j in range(len(plan.vehicles)):
            if j == i:
                continue
            d = np.concatenate([p[j] - p[i], v[j] - v[i]] + ([v[i]] if own_velocity else []), axis=1)
            gate = np.hypot(d[:, 0], d[:, 1]) <= gating.horizontal_radius_m
            if gating.above_only:
                gate &= d[:, 2] > gating.min_height_m
            rows.append(d[gate])
    return np.concatenate(rows) if rows else np.zeros((0, 9 if own_velocity else 6))


def check_model(plan: FlightPlan, bundle: Bundle, vehicle: Vehicle, egos: list[int]) -> ForceCheck:
    """The bundle's largest force at the plan's relative states and over its support; an implausible one raises
    :class:`~ndp_cli.errors.ArtifactError` naming the bundle (nothing is armed)."""
    return check_forces(bundle, vehicle.weight_n, plan_features(plan, egos, own_velocity=bundle.needs_own_velocity))
