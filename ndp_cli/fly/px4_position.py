"""PX4's own position controller as a reference row (``--controller px4-position``).

The same reference the NMPC tracks (the vehicle's :class:`~ndp_cli.plan.path.FlightPath`,
world ENU, the plan's frame) goes to the autopilot every control period as a position
target with its velocity and acceleration feed-forward and the plan's yaw
(SET_POSITION_TARGET_LOCAL_NED; the link converts to its local NED frame). Nothing is
solved here: PX4's position and attitude controllers close the loop. The rounds are
logged and scored like every other controller's; the plan shared with neighbours is
the reference over the horizon. It needs a link that takes position targets (PX4 over
MAVLink), not the built-in SITL.
"""

from __future__ import annotations

import time

import numpy as np

from ndp_cli.control.nmpc import NmpcResult
from ndp_cli.fly.bus_records import SharedPlan
from ndp_cli.fly.controller import Command, VehicleController

STATUS = "px4-position"


class Px4PositionController(VehicleController):
    """A :class:`~ndp_cli.fly.controller.VehicleController` whose command is the reference as a position target."""

    def __init__(self, name, vehicle, path, options, predictor=None, nmpc_options=None, effects=None,
                 keep_horizons=False):
        super().__init__(name, vehicle, path, options, None, nmpc_options, effects, keep_horizons)
        self.path = path

    def step(self, t_s: float, x_meas: np.ndarray, neighbours: list[SharedPlan], rpm=None,
             in_air: bool = True) -> Command:
        t0 = time.perf_counter()
        flat = self.path.flat_outputs(t_s)
        p, v, a, yaw = flat.position_m[0], flat.velocity_mps[0], flat.acceleration_mps2[0], float(flat.yaw_rad[0])
        ref = self.server.reference(t_s)
        n = self.nmpc.horizon
        result = NmpcResult(np.full(4, np.nan), np.asarray(ref.states, float), np.zeros((n, 4)), STATUS, STATUS, 0,
                            0, 0, 0.0, 0.0, False, 0)
        self.plan = SharedPlan(self.name, t_s, self.nmpc_options.dt_pred_s, result.predicted_states)
        return Command(np.full(3, np.nan), float("nan"), float("nan"), result, np.zeros(3), p.copy(),
                       time.perf_counter() - t0, position_target=(p.copy(), v.copy(), a.copy(), yaw))
