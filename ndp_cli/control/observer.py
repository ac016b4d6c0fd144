"""Online disturbance force from flight: the causal residual the labels use, and a Kalman filter on it.

:class:`ResidualForceMeter` is the streaming form of
:func:`ndp_cli.labels.forces.disturbance_tustin` (causal, ``zero_phase=False``):
at every control sample ``k`` (period ``T``) it takes the measured velocity
(world ENU, m/s), the attitude ``q_WB`` and the collective thrust (N, from the
rotors' telemetry, ``k_t sum Omega^2``) and returns

    f_d[k] = Tustin{ s / (tau s + 1) } ( m v - F_n )[k],   F_n = trapezoidal integral of f_n,
    f_n    = R(q) e_z f_c - m g e_z  (+ any force the controller's model already holds)

which is ``LP(m dv/dt) - LP(f_n)`` through one first-order low-pass of time
constant ``tau`` (the labels' default: 4 samples): the disturbance force on the
vehicle (N, world ENU), delayed by about ``tau``. It measures whatever the
nominal model leaves out -- downwash, rotor drag, a mass or thrust-coefficient
error -- with the controller's nominal mass. :class:`TustinLowpass` is the same
``1 / (tau s + 1)`` for other signals (a regressor filtered like the measurement
carries the same delay).

:class:`ForceObserver` is a Kalman filter per axis on that measurement with a
random-walk force model, ``f+ = f + w`` (``w`` of variance ``q T``), measured
with variance ``r``. ``q`` is set from the requested bandwidth: the steady-state
gain is ``K = 1 - exp(-2 pi f_bw T)``, i.e. ``q T = K^2 r / (1 - K)``, so the
estimate follows a step like a first-order filter at ``f_bw``; from the prior
(large variance) it converges faster. The estimate is clamped to
``max_force_fraction`` of the weight. NMPC-observer holds it over the horizon.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from ndp_cli.errors import InputDataError
from ndp_cli.labels.differentiate import DEFAULT_TAU_SAMPLES
from ndp_cli.model.vehicle import Vehicle


def _finite_in(name: str, value: float, lo: float, hi: float, *, lo_open: bool = False) -> None:
    ok = math.isfinite(value) and (value > lo if lo_open else value >= lo) and value <= hi
    if not ok:
        bound = f"{'>' if lo_open else '>='} {lo:g} and <= {hi:g}"
        raise InputDataError(f"expected a number {bound}, got {value!r}", field=name)


@dataclasses.dataclass(frozen=True)
class ObserverOptions:
    """The residual measurement and NMPC-observer's Kalman filter (``ndp fly --observer KEY=VALUE``)."""

    derivative_tau_samples: float = DEFAULT_TAU_SAMPLES  # the labels' causal default, in control periods
    bandwidth_hz: float = 2.0  # steady-state bandwidth of the force estimate
    measurement_std_n: float = 0.5  # std of the residual measurement (velocity noise through the derivative)
    initial_std_n: float = 3.0  # prior std of the force (the prior is zero)
    max_force_fraction: float = 0.6  # |estimate| per axis at most this fraction of the weight

    def __post_init__(self) -> None:
        _finite_in("observer.derivative_tau_samples", self.derivative_tau_samples, 0.0, 50.0)
        _finite_in("observer.bandwidth_hz", self.bandwidth_hz, 0.0, 20.0, lo_open=True)
        _finite_in("observer.measurement_std_n", self.measurement_std_n, 0.0, 100.0, lo_open=True)
        _finite_in("observer.initial_std_n", self.initial_std_n, 0.0, 100.0, lo_open=True)
        _finite_in("observer.max_force_fraction", self.max_force_fraction, 0.0, 2.0, lo_open=True)


class TustinLowpass:
    """Causal Tustin ``1 / (tau s + 1)`` of a vector signal, started at its first sample."""

    def __init__(self, tau_s: float, sample_period_s: float, size: int = 3):
        self.a = 2.0 * float(tau_s) / float(sample_period_s)
        self.value = np.zeros(size)
        self._prev = np.zeros(size)
        self.primed = False

    def reset(self) -> None:
        self.primed = False
        self.value[:] = 0.0

    def update(self, x: np.ndarray) -> np.ndarray:
        if not self.primed:
            self._prev[:] = x
            self.value[:] = x
            self.primed = True
            return self.value
        a = self.a
        self.value = (x + self._prev + (a - 1.0) * self.value) / (a + 1.0)
        self._prev[:] = x
        return self.value


class ResidualForceMeter:
    """Streaming causal disturbance force (N, world ENU) of one vehicle; see the module doc."""

    def __init__(self, vehicle: Vehicle, sample_period_s: float, tau_s: float):
        self.mass_kg = float(vehicle.mass_kg)
        self.weight_n = float(vehicle.weight_n)
        self.T = float(sample_period_s)
        self.tau_s = float(tau_s)
        self.a = 2.0 * self.tau_s / self.T
        self.samples = 0
        self.value = np.zeros(3)  # the latest measurement
        self._x_prev = [0.0, 0.0, 0.0]  # m v - impulse, and the impulse of f_n (N s), per axis
        self._impulse = [0.0, 0.0, 0.0]
        self._fn_prev = [0.0, 0.0, 0.0]

    @property
    def primed(self) -> bool:
        """The filter's start-up transient is over (two time constants and at least two samples)."""
        return self.samples > max(2.0 * self.a, 2.0)

    def reset(self) -> None:
        """Forget the history (after a gap: on the ground, a stale sample, a non-finite one)."""
        self.samples = 0
        self.value[:] = 0.0

    def update(self, v_W_mps, q_WB, thrust_n: float, known_force_W_n=None) -> np.ndarray | None:
        """One sample; the measured force (3,), or None while not primed or when an input is not finite."""
        vx, vy, vz = (float(c) for c in v_W_mps)
        w, x, y, z = (float(c) for c in q_WB)
        n2 = w * w + x * x + y * y + z * z
        if not (math.isfinite(thrust_n + n2 + vx + vy + vz) and 0.8 < n2 < 1.2):
            self.reset()
            return None
        s = thrust_n / n2  # the thrust along the normalized attitude's body z axis
        fn = [2.0 * (x * z + w * y) * s, 2.0 * (y * z - w * x) * s,
              thrust_n - 2.0 * (x * x + y * y) * s - self.weight_n]
        if known_force_W_n is not None:
            fn = [f + float(k) for f, k in zip(fn, known_force_W_n, strict=True)]
        m = self.mass_kg
        mv = (m * vx, m * vy, m * vz)
        if self.samples == 0:
            self._impulse = [0.0, 0.0, 0.0]
            self._fn_prev = fn
            self._x_prev = list(mv)
            self.value[:] = 0.0
            self.samples = 1
            return None
        a, half, rate = self.a, 0.5 * self.T, 2.0 / self.T
        imp, prev_fn, prev_x, y_prev = self._impulse, self._fn_prev, self._x_prev, self.value.tolist()
        out = [0.0, 0.0, 0.0]
        for k in range(3):
            imp[k] += half * (fn[k] + prev_fn[k])
            xk = mv[k] - imp[k]
            out[k] = (rate * (xk - prev_x[k]) + (a - 1.0) * y_prev[k]) / (a + 1.0)
            prev_x[k] = xk
        self._fn_prev = fn
        self.value = np.array(out)
        self.samples += 1
        return self.value if self.primed else None


class ForceObserver:
    """Kalman filter per axis on the measured residual force (random walk); ``estimate_n`` (3,), world ENU."""

    def __init__(self, vehicle: Vehicle, sample_period_s: float, options: ObserverOptions | None = None):
        self.options = opt = options or ObserverOptions()
        self.T = float(sample_period_s)
        r = opt.measurement_std_n**2
        k = 1.0 - math.exp(-2.0 * math.pi * opt.bandwidth_hz * self.T)
        self.r = r
        self.qT = k * k * r / (1.0 - k)  # process variance per sample for that steady-state gain
        self.steady_gain = k
        self.max_force_n = opt.max_force_fraction * vehicle.weight_n
        self.estimate_n = np.zeros(3)
        self.variance_n2 = np.full(3, opt.initial_std_n**2)
        self.updates = 0

    def reset(self) -> None:
        self.estimate_n = np.zeros(3)
        self.variance_n2 = np.full(3, self.options.initial_std_n**2)
        self.updates = 0

    def update(self, measured_n: np.ndarray | None) -> np.ndarray:
        """Predict one sample; correct with the measurement when there is one. Returns the estimate."""
        self.variance_n2 = self.variance_n2 + self.qT
        if measured_n is not None:
            gain = self.variance_n2 / (self.variance_n2 + self.r)
            est = self.estimate_n + gain * (measured_n - self.estimate_n)
            if math.isfinite(float(est.sum())):
                self.estimate_n = np.minimum(np.maximum(est, -self.max_force_n), self.max_force_n)
                self.variance_n2 = (1.0 - gain) * self.variance_n2
                self.updates += 1
        return self.estimate_n
