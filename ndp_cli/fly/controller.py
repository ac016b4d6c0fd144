"""One vehicle's controller stack: trajectory server -> NMPC -> hover-throttle estimator -> setpoint.

At every control instant ``t`` (s on the round's clock, from the start of the
take-off) :meth:`VehicleController.step` takes the measured state (ENU / FLU)
and the neighbours' shared plans and returns body rates (FLU, rad/s) and a
normalized thrust for ``SET_ATTITUDE_TARGET`` (type_mask 128). With a
:class:`~ndp_cli.fly.predict.DownwashPredictor` (NDP-NMPC) the disturbance
sequence is the network's force at each node from the neighbours' shared
states minus the ego's own predicted states (its previous solution); without
one (NMPC) it is zero. The hover-throttle estimator is told the predicted
force at node 0, so a compensated downwash is not mistaken for a throttle
scale change. NMPC-observer and NDP-NMPC-adaptive add an online estimate from the
measured residual force (:mod:`ndp_cli.fly.estimation`): the observer's force
held over the horizon, or the network's sequence corrected by adapted gains,
offsets and drag. A vehicle file with ``[effects]`` puts them in the NMPC's model and
the trajectory server's feed-forward (:mod:`ndp_cli.control.model_effects`);
the estimator is told their force too, and the hover thrust is the one that
holds the vehicle under them.
"""

from __future__ import annotations

import dataclasses
import math
import time

import numpy as np

from ndp_cli.control.adaptation import AdaptationOptions
from ndp_cli.control.hover_throttle import HoverThrottleEstimator, HoverThrottleOptions
from ndp_cli.control.model_effects import ModelEffects
from ndp_cli.control.nmpc import Nmpc, NmpcOptions, NmpcResult
from ndp_cli.control.observer import ObserverOptions
from ndp_cli.control.reference import TrajectoryServer
from ndp_cli.fly.bus_records import SharedPlan
from ndp_cli.fly.estimation import ADAPTIVE, NAN_ROW, ONLINE_CONTROLLERS, OnlineDisturbance, rotor_thrust_n
from ndp_cli.fly.predict import DownwashPredictor
from ndp_cli.fly.throttle import RotorThrottleMap
from ndp_cli.model.dynamics import thrust_axis_up, thrust_axis_world
from ndp_cli.model.vehicle import Vehicle

CONTROLLERS = ("nmpc", "nmpc-observer", "ndp-nmpc", "ndp-nmpc-adaptive", "px4-position")
NETWORK_CONTROLLERS = ("ndp-nmpc", "ndp-nmpc-adaptive")  # those that fly a model bundle
POSITION_CONTROLLERS = ("px4-position",)  # the autopilot's own position controller (ndp_cli.fly.px4_position)


@dataclasses.dataclass(frozen=True)
class ControllerOptions:
    controller: str = "nmpc"
    control_rate_hz: float = 50.0
    initial_hover_throttle: float = 0.5  # prior of the estimator (PX4's MPC_THR_HOVER default)
    compensate_estimator: bool = True  # subtract the predicted force from the estimator's measurement
    prediction_lead_s: float = 0.0  # evaluate the predicted force this much ahead of each node (actuator lag)
    throttle_map: str = "rotor"  # "rotor": affine map fitted to ESC rpm (estimator until fitted); "estimator"
    hover_estimator: bool = True  # False: the estimator is never updated (its prior stands in until the rotor map fits)
    observer: ObserverOptions | None = None  # nmpc-observer and ndp-nmpc-adaptive: the residual measurement
    adaptation: AdaptationOptions | None = None  # ndp-nmpc-adaptive: ranges and rates


@dataclasses.dataclass(frozen=True)
class Command:
    rate_B_radps: np.ndarray
    thrust_normalized: float
    thrust_n: float
    result: NmpcResult
    f_d_W_n: np.ndarray  # predicted force at node 0
    reference_m: np.ndarray  # reference position at t
    step_time_s: float  # state in -> command out
    estimate: np.ndarray = dataclasses.field(default_factory=NAN_ROW.copy)  # this step's ESTIMATE_FIELDS
    # (p, v, a (world ENU), yaw rad) for the autopilot's own position controller instead of rates and thrust
    position_target: tuple | None = None


class VehicleController:
    def __init__(self, name: str, vehicle: Vehicle, path, options: ControllerOptions,
                 predictor: DownwashPredictor | None = None, nmpc_options: NmpcOptions | None = None,
                 effects: ModelEffects | None = None, keep_horizons: bool = False):
        """``effects``: the model's effects (None: those of ``vehicle.effects``; unusable ones are refused);
        ``keep_horizons``: the reference's horizons kept for the process's later rounds (lockstep rounds, which
        ask for the same instants every time: :class:`~ndp_cli.control.reference.TrajectoryServer`)."""
        self.name = name
        self.vehicle = vehicle
        self.options = options
        period = 1.0 / options.control_rate_hz
        self.nmpc_options = nmpc_options or NmpcOptions(control_period_s=period)
        self.nmpc = Nmpc(vehicle, self.nmpc_options, effects)
        self.effects = self.nmpc.effects
        self.hover_thrust_n = self.effects.hover_thrust_n()
        N, dt = self.nmpc.horizon, self.nmpc_options.dt_pred_s
        self.server = TrajectoryServer(path, vehicle, N, dt, effects=self.effects, keep_horizons=keep_horizons)
        self.offsets_s = dt * np.arange(N + 1)
        self.estimator = HoverThrottleEstimator(
            vehicle, HoverThrottleOptions(sample_period_s=period, initial_hover_throttle=options.initial_hover_throttle)
        )
        self.rotor_map = RotorThrottleMap(vehicle, period) if options.throttle_map == "rotor" else None
        self.predictor = predictor
        self.plan: SharedPlan | None = None
        self.last_throttle = 0.0
        self.last_fd_z_n = 0.0
        self.last_thrust_n = self.hover_thrust_n
        self.online = (OnlineDisturbance(options.controller, vehicle, period, options.observer, options.adaptation)
                       if options.controller in ONLINE_CONTROLLERS else None)

    def spinup_throttle(self, fraction: float, margin: float) -> float:
        """The ground spin-up ramp at ``fraction`` in [0, 1]: from 40 % to 100 % of ``margin`` times the
        estimated hover throttle (the rotor map's once it is fitted, else the estimator's prior)."""
        top = margin * self.hover_throttle()
        return top * (0.4 + 0.6 * min(max(fraction, 0.0), 1.0))

    def throttle(self, thrust_n: float) -> float:
        """Normalized throttle in [0, 1] for a collective thrust (N): rotor map, else estimator, else the prior."""
        candidates = []
        if self.rotor_map is not None and self.rotor_map.ready:
            candidates.append(self.rotor_map.throttle)
        candidates.append(self.estimator.throttle)
        for fn in candidates:
            try:
                thr = float(fn(thrust_n))
            except ZeroDivisionError:
                continue
            if math.isfinite(thr):
                return min(max(thr, 0.0), 1.0)
        if math.isfinite(thrust_n):  # both maps broken: the prior's straight line through the hover point
            thr = self.options.initial_hover_throttle * thrust_n / self.vehicle.weight_n
            return min(max(thr, 0.0), 1.0)
        return self.options.initial_hover_throttle

    def hover_throttle(self) -> float:
        """The throttle that holds the vehicle's weight (under the model's effects), as the mapping stands now."""
        return self.throttle(self.hover_thrust_n)

    def update_estimator(self, vz_mps: float, q_WB: np.ndarray, in_air: bool, rpm=None) -> None:
        """Feed the estimator (and the rotor map) the throttle applied over the last period (only in the air).

        Non-finite telemetry is not fed to either (it would corrupt them for the rest of the flight).
        """
        q = np.asarray(q_WB, dtype=float)
        if not (math.isfinite(vz_mps) and np.all(np.isfinite(q)) and abs(float(np.linalg.norm(q)) - 1) < 0.05):
            return
        if self.rotor_map is not None and rpm is not None and np.all(np.isfinite(np.asarray(rpm, dtype=float))):
            self.rotor_map.update(self.last_throttle, rpm, True)
        if not self.options.hover_estimator or not in_air or self.last_throttle <= 0:
            return
        cos_tilt = float(thrust_axis_up(q))
        if cos_tilt <= 0.1:
            return
        # The estimator measures m (a_z + g) / cos(tilt); a known vertical force is removed from it by
        # shifting the velocity it differentiates: that force alone accelerates at f_z / m.
        self._fd_velocity = getattr(self, "_fd_velocity", 0.0)
        if self.options.compensate_estimator:
            self._fd_velocity += self.last_fd_z_n / self.vehicle.mass_kg * self.estimator.options.sample_period_s
        self.estimator.update(vz_mps - self._fd_velocity, self.last_throttle, cos_tilt)

    def disturbance_sequence(self, t_s: float, neighbours: list[SharedPlan]) -> np.ndarray:
        times = t_s + self.offsets_s + self.options.prediction_lead_s
        if self.predictor is None or not neighbours:
            return np.zeros((len(times), 3))
        own = self.plan if self.plan is not None else self.server.reference(t_s).states  # interpolated in the batch
        return self.predictor.sequence(times, own, neighbours)

    def reset_estimates(self) -> None:
        """Online estimates back to their priors (after a failsafe or a hover command)."""
        if self.online is not None:
            self.online.reset()

    def step(self, t_s: float, x_meas: np.ndarray, neighbours: list[SharedPlan], rpm=None,
             in_air: bool = True) -> Command:
        """``rpm``: the rotors' telemetry now (for the measured residual force); ``in_air``: not on the ground."""
        t0 = time.perf_counter()
        fd = self.disturbance_sequence(t_s, neighbours)
        if self.online is not None:
            thrust = rotor_thrust_n(rpm, self.vehicle)
            thrust = thrust if math.isfinite(thrust) else self.last_thrust_n
            known = (self.effects.state_force_W(x_meas, thrust) if self.effects and np.all(np.isfinite(x_meas))
                     else None)
            own_v = None
            if self.options.controller == ADAPTIVE:
                times = t_s + self.offsets_s
                own_v = (self.plan.at(times) if self.plan is not None else self.server.reference(t_s).states)[:, 3:6]
            fd = self.online.step(x_meas, thrust, in_air, fd, own_v, known)
        ref = self.server.reference(t_s, fd if (self.predictor is not None or self.online is not None) else None)
        res = self.nmpc.step(x_meas, ref, fd)
        u = res.u
        self.last_thrust_n = float(u[0])
        throttle = self.throttle(float(u[0]))
        self.last_throttle = throttle
        self.last_fd_z_n = float(fd[0, 2])
        if self.effects and np.all(np.isfinite(x_meas)):  # the modelled effects are known forces too
            self.last_fd_z_n += float(self.effects.state_force_W(x_meas, float(u[0]))[2])
        self.plan = SharedPlan(self.name, t_s, self.nmpc_options.dt_pred_s, res.predicted_states)
        return Command(u[1:4].copy(), throttle, float(u[0]), res, fd[0].copy(), ref.states[0, 0:3].copy(),
                       time.perf_counter() - t0, self.online.row() if self.online is not None else NAN_ROW)

    def hover_command(self, q_WB: np.ndarray) -> tuple[np.ndarray, float]:
        """Level the vehicle and hold its weight: the command after an NMPC failure (always finite).

        With an attitude that is not finite or of (near) zero norm: zero body rates and the hover throttle.
        """
        q = np.asarray(q_WB, dtype=float)
        norm = float(np.linalg.norm(q)) if np.all(np.isfinite(q)) else math.nan
        if not (math.isfinite(norm) and norm > 0.5):
            return np.zeros(3), self.hover_throttle()
        q = q / norm
        z = thrust_axis_world(q)
        # Rotate the thrust axis back to vertical with a proportional body-rate command (FLU).
        from ndp_cli.model.frames import quat_conjugate, quat_rotate

        up_B = quat_rotate(quat_conjugate(q), np.array([0.0, 0.0, 1.0]))
        rate = 4.0 * np.array([-up_B[1], up_B[0], 0.0])  # e_z x up_B turns body z up
        thrust = self.hover_thrust_n / max(float(z[2]), 0.5)
        return np.clip(rate, -2.0, 2.0), self.throttle(thrust)


def state_vector(position_W_m, velocity_W_mps, q_WB) -> np.ndarray:
    """The NMPC state [p, v, q] (10,); q normalized (NaN when it has no direction: zero or non-finite)."""
    q = np.asarray(q_WB, dtype=float)
    n = math.sqrt(float(np.dot(q, q))) if np.all(np.isfinite(q)) else math.nan
    q = q / n if (math.isfinite(n) and n > 1e-9) else np.full(4, math.nan)
    return np.concatenate([np.asarray(position_W_m, float), np.asarray(velocity_W_mps, float), q])
