"""What NMPC-observer and NDP-NMPC-adaptive add to the disturbance sequence of one vehicle, per control step.

- ``nmpc-observer``: the measured residual force
  (:class:`~ndp_cli.control.observer.ResidualForceMeter`, the labels' causal
  estimate) through the Kalman filter :class:`~ndp_cli.control.observer.ForceObserver`;
  its estimate is held over the whole horizon.
- ``ndp-nmpc-adaptive``: the network's sequence (as NDP-NMPC) corrected by
  :class:`~ndp_cli.control.adaptation.CoefficientAdapter` (gain, offset and
  drag per axis) from the same measurement.

The measurement's collective thrust is the rotors' (``k_t sum Omega^2`` of the
ESC telemetry) and, without rotor telemetry, the commanded thrust. On the
ground nothing is measured (the floor's force is no disturbance) and the
meter starts afresh after take-off. Forces world ENU (N), velocities m/s.

:data:`ESTIMATE_FIELDS` are the per-step quantities logged in the tracking
table and the MCAP (NaN where a controller has no such quantity).
"""

from __future__ import annotations

import math

import numpy as np

from ndp_cli.control.adaptation import STATE_CODES, STATE_OFF, AdaptationOptions, CoefficientAdapter
from ndp_cli.control.observer import ForceObserver, ObserverOptions, ResidualForceMeter, TustinLowpass
from ndp_cli.model.vehicle import Vehicle
from ndp_cli.tables import DISTURBANCE_GIVEN, TRACKING_ESTIMATE_COLUMNS

OBSERVER = "nmpc-observer"
ADAPTIVE = "ndp-nmpc-adaptive"
ONLINE_CONTROLLERS = (OBSERVER, ADAPTIVE)

# One row per control step (the runner logs the force given at node 0 itself): the network's force at node 0
# (before any correction), the measured residual force (causal, delayed by about tau), the coefficients, the
# state (0 off, 1 a neighbour in range: gains adapting, 2 none: gains frozen, offset and drag adapting, 3 fallback
# to plain NDP-NMPC) and the
# divergences so far this round.
ESTIMATE_FIELDS = TRACKING_ESTIMATE_COLUMNS[len(DISTURBANCE_GIVEN):]
NAN_ROW = np.full(len(ESTIMATE_FIELDS), np.nan)


def rotor_thrust_n(rpm, vehicle: Vehicle) -> float:
    """``k_t sum (rpm / 1000)^2`` (N); NaN without usable rotor telemetry (empty, non-finite or all zero)."""
    r = np.asarray(rpm if rpm is not None else (), dtype=float)
    if r.size == 0 or not np.all(np.isfinite(r)) or not np.any(r > 0):
        return math.nan
    return float(vehicle.k_t_n_per_krpm2 * np.sum((r * 1e-3) ** 2))


class OnlineDisturbance:
    """One vehicle's online estimate for ``controller`` (one of :data:`ONLINE_CONTROLLERS`)."""

    def __init__(self, controller: str, vehicle: Vehicle, sample_period_s: float,
                 observer: ObserverOptions | None = None, adaptation: AdaptationOptions | None = None):
        self.controller = controller
        self.vehicle = vehicle
        self.observer_options = observer or ObserverOptions()
        T = float(sample_period_s)
        tau = self.observer_options.derivative_tau_samples * T
        self.meter = ResidualForceMeter(vehicle, T, tau)
        self.observer = ForceObserver(vehicle, T, self.observer_options) if controller == OBSERVER else None
        self.adapter = (CoefficientAdapter(vehicle.weight_n, T, adaptation or AdaptationOptions())
                        if controller == ADAPTIVE else None)
        self._net_lp = TustinLowpass(tau, T)
        self._v_lp = TustinLowpass(tau, T)
        self.measured_n: np.ndarray | None = None
        self._row = NAN_ROW.copy()

    @property
    def fallbacks(self) -> int:
        return self.adapter.fallbacks if self.adapter is not None else 0

    def reset(self) -> None:
        """After a failsafe or a hover command: the estimates back to their priors, the meter afresh."""
        self.meter.reset()
        self._net_lp.reset()
        self._v_lp.reset()
        self.measured_n = None
        if self.observer is not None:
            self.observer.reset()
        if self.adapter is not None:
            self.adapter.reset()

    def step(self, x_meas: np.ndarray, thrust_n: float, in_air: bool, net_seq_n: np.ndarray,
             own_velocity_mps: np.ndarray, known_force_W_n=None) -> np.ndarray:
        """Measure, update, and return the sequence (N+1, 3) the NMPC gets.

        ``thrust_n``: the collective thrust over the last period (rotors', else commanded); ``net_seq_n``:
        the network's sequence (zeros for NMPC-observer); ``own_velocity_mps`` (N+1, 3): the ego's
        predicted velocities at the nodes.
        """
        v = x_meas[3:6]
        if in_air:
            self.measured_n = self.meter.update(v, x_meas[6:10], thrust_n, known_force_W_n)
        else:
            self.meter.reset()
            self.measured_n = None
        row = self._row
        row[:] = np.nan
        if self.measured_n is not None:
            row[3:6] = self.measured_n
        if self.observer is not None:
            est = self.observer.update(self.measured_n) if in_air else self.observer.estimate_n
            return np.broadcast_to(est, net_seq_n.shape).copy()
        adapter = self.adapter
        net0 = net_seq_n[0]
        row[0:3] = net0
        in_range = bool(np.any(net0 != 0.0))
        net_lp = self._net_lp.update(net0)
        v_lp = self._v_lp.update(np.asarray(v, dtype=float))
        if in_air and np.all(np.isfinite(v)):
            adapter.update(self.measured_n, net_lp, v_lp, in_range)
        row[6:15] = adapter.theta.T.ravel()
        row[15] = STATE_CODES.get(adapter.state if in_air else STATE_OFF, 0)
        row[16] = adapter.fallbacks
        return adapter.force(net_seq_n, own_velocity_mps)

    def row(self) -> np.ndarray:
        """This step's :data:`ESTIMATE_FIELDS` (a copy)."""
        return self._row.copy()
