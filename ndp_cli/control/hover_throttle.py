"""From the NMPC's collective thrust (N) to PX4's normalized throttle in [0, 1].

Two mappings:

- :class:`HoverThrottleEstimator`: a Kalman filter on ``[f, k]``, the collective
  thrust produced (N) and the thrust-per-throttle scale (N per unit throttle),
  ``f+ = k tau`` and ``k+ = k`` (a random walk, so a sagging battery is
  followed), measured through ``f cos(tilt) = m (a_z + g)`` with ``a_z`` the
  Tustin-differentiated vertical velocity (world ENU). The throttle passes the
  Tustin low-pass of the same time constant, so both sides of the measurement
  carry the same delay. Updates happen only with the throttle in a sensible
  range and the tilt small. ``throttle(f_c) = f_c / k``.
- :class:`StaticThrottleMap`: an affine ``thrust = a throttle + b`` fitted to a
  static (load cell) calibration, inverted.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from ndp_cli.errors import InputDataError
from ndp_cli.labels.differentiate import DEFAULT_TAU_SAMPLES
from ndp_cli.model.vehicle import Vehicle


class TustinDerivative:
    """Causal streaming ``s / (tau s + 1)`` and ``1 / (tau s + 1)`` (Tustin) of one signal."""

    def __init__(self, tau_s: float, sample_period_s: float):
        self.T = float(sample_period_s)
        self.a = 2.0 * float(tau_s) / self.T
        self._x_prev: float | None = None
        self.derivative = 0.0
        self.lowpass = 0.0

    def update(self, x: float) -> float:
        if self._x_prev is None:
            self._x_prev = x
            self.lowpass = x
            return 0.0
        a = self.a
        self.derivative = ((2.0 / self.T) * (x - self._x_prev) + (a - 1.0) * self.derivative) / (a + 1.0)
        self.lowpass = (x + self._x_prev + (a - 1.0) * self.lowpass) / (a + 1.0)
        self._x_prev = x
        return self.derivative


@dataclasses.dataclass(frozen=True)
class HoverThrottleOptions:
    sample_period_s: float = 1.0 / 60.0
    initial_hover_throttle: float = 0.5  # prior: hover at half throttle (PX4's default MPC_THR_HOVER)
    initial_scale_rel_std: float = 0.5  # prior std of k relative to its initial value
    thrust_process_std_n: float = 2.0  # per sample: how far f may leave k tau
    scale_random_walk_n_per_sqrt_s: float = 0.3  # lets k follow a battery sag
    measurement_std_n: float = 1.0  # std of m (a_z + g) from the differentiated velocity
    derivative_tau_samples: float = DEFAULT_TAU_SAMPLES
    update_throttle_range: tuple[float, float] = (0.1, 0.9)
    max_tilt_deg: float = 30.0


class HoverThrottleEstimator:
    """Online thrust-to-throttle scale for one vehicle; feed ``update`` at every control sample."""

    def __init__(self, vehicle: Vehicle, options: HoverThrottleOptions | None = None):
        self.vehicle = vehicle
        self.options = opt = options or HoverThrottleOptions()
        if not 0 < opt.initial_hover_throttle < 1:
            raise InputDataError(
                f"expected 0 < initial_hover_throttle < 1, got {opt.initial_hover_throttle}",
                field="initial_hover_throttle",
            )
        k0 = vehicle.weight_n / opt.initial_hover_throttle
        self.x = np.array([vehicle.weight_n, k0])
        self.P = np.diag([vehicle.weight_n**2, (opt.initial_scale_rel_std * k0) ** 2])
        self._dvz = TustinDerivative(opt.derivative_tau_samples * opt.sample_period_s, opt.sample_period_s)
        self._thr = TustinDerivative(opt.derivative_tau_samples * opt.sample_period_s, opt.sample_period_s)
        self._cos_tilt_min = math.cos(math.radians(opt.max_tilt_deg))
        self.samples = 0
        self.updates = 0

    @property
    def scale_n(self) -> float:
        """Estimated thrust per unit throttle (N)."""
        return float(self.x[1])

    @property
    def hover_throttle(self) -> float:
        return self.vehicle.weight_n / self.scale_n

    def throttle(self, thrust_n: float) -> float:
        """Normalized throttle for a collective thrust command (N), clipped to [0, 1]."""
        return min(max(thrust_n / self.scale_n, 0.0), 1.0)

    def update(self, vz_mps: float, throttle: float, cos_tilt: float = 1.0) -> bool:
        """One sample: measured vertical velocity (world ENU), the throttle applied, cos of the tilt.

        Returns True when the filter was updated (throttle in range, tilt small, filters primed).
        """
        opt = self.options
        a_z = self._dvz.update(float(vz_mps))
        self._thr.update(float(throttle))
        self.samples += 1
        primed = self.samples > 2 * opt.derivative_tau_samples  # the filters' start-up transient is over
        lo, hi = opt.update_throttle_range
        if not (primed and lo <= throttle <= hi and cos_tilt >= self._cos_tilt_min):
            return False
        thr = self._thr.lowpass
        # Predict: f = k * thr, k random walk.
        F = np.array([[0.0, thr], [0.0, 1.0]])
        Q = np.diag([opt.thrust_process_std_n**2, opt.scale_random_walk_n_per_sqrt_s**2 * opt.sample_period_s])
        x = F @ self.x
        P = F @ self.P @ F.T + Q
        # Update with f = m (a_z + g) / cos(tilt).
        z = self.vehicle.mass_kg * (a_z + self.vehicle.gravity_mps2) / cos_tilt
        S = P[0, 0] + opt.measurement_std_n**2
        K = P[:, 0] / S
        self.x = x + K * (z - x[0])
        self.P = P - np.outer(K, P[0, :])
        self.updates += 1
        return True


@dataclasses.dataclass(frozen=True)
class StaticThrottleMap:
    """``thrust_n = slope_n * throttle + offset_n`` (collective), from a static calibration."""

    slope_n: float
    offset_n: float

    @classmethod
    def fit(cls, throttle: np.ndarray, thrust_n: np.ndarray) -> StaticThrottleMap:
        """Least-squares fit to calibration samples (collective thrust in N against throttle)."""
        thr = np.asarray(throttle, dtype=float)
        f = np.asarray(thrust_n, dtype=float)
        if thr.shape != f.shape or thr.ndim != 1 or len(thr) < 2:
            raise InputDataError("expected two 1-D arrays of equal length >= 2", field="throttle")
        if np.ptp(thr) <= 0:
            raise InputDataError("throttle samples must not all be equal", field="throttle")
        slope, offset = np.polyfit(thr, f, 1)
        if slope <= 0:
            raise InputDataError(f"thrust must increase with throttle, fitted slope {slope:.4g} N", field="thrust_n")
        return cls(float(slope), float(offset))

    @classmethod
    def from_rotor_curve(cls, slope_n: float, offset_n: float, rotors: int = 4) -> StaticThrottleMap:
        """From a per-rotor curve ``f_i = slope * throttle + offset``."""
        return cls(rotors * slope_n, rotors * offset_n)

    def thrust_n(self, throttle: float) -> float:
        return self.slope_n * throttle + self.offset_n

    def throttle(self, thrust_n: float) -> float:
        return min(max((thrust_n - self.offset_n) / self.slope_n, 0.0), 1.0)
