"""Throttle from thrust through the rotors' telemetry: an affine throttle -> rotor-speed² map, fitted online.

PX4 reports each rotor's speed (ESC_STATUS rpm, DShot telemetry). The thrust
is ``k_t sum(Omega_i^2)`` (the vehicle file's k_t, N/kRPM²), and at a steady
throttle ``sum(Omega_i^2)`` is close to affine in the throttle; recursive least
squares with forgetting fits ``sum(Omega^2) = alpha thr_f + beta`` where
``thr_f`` is the applied throttle passed through the motor lag. The map does
not see external forces, so a downwash does not corrupt it (unlike an
estimator that infers thrust from the vertical acceleration). Until the fit
has seen enough samples, the hover-throttle estimator's mapping is used.
"""

from __future__ import annotations

import math

import numpy as np

from ndp_cli.model.vehicle import Vehicle


class RotorThrottleMap:
    def __init__(self, vehicle: Vehicle, sample_period_s: float, forgetting_s: float = 30.0, min_samples: int = 50,
                 throttle_range: tuple[float, float] = (0.05, 0.95)):
        self.k_t = vehicle.k_t_n_per_krpm2
        self.min_omega2 = 4 * (1.2 * vehicle.rotor_speed_min_krpm) ** 2  # below: rotors at their idle speed
        tau = vehicle.motor_time_constant_s or 0.05
        self._a = sample_period_s / (tau + sample_period_s)
        self._lam = math.exp(-sample_period_s / forgetting_s)
        self.theta = np.zeros(2)  # [alpha (kRPM^2 per unit throttle), beta (kRPM^2)]
        self.P = np.diag([1e6, 1e5])
        self._thr_f: float | None = None
        self.samples = 0
        self.min_samples = min_samples
        self.range = throttle_range

    @property
    def ready(self) -> bool:
        return self.samples >= self.min_samples and self.theta[0] > 0

    def update(self, throttle_applied: float, rpm: np.ndarray, armed: bool) -> bool:
        """One sample: the throttle applied over the last period and the rotors' rpm now (on the ground too)."""
        thr = float(throttle_applied)
        self._thr_f = thr if self._thr_f is None else self._thr_f + self._a * (thr - self._thr_f)
        omega2 = float(np.sum((np.asarray(rpm, dtype=float) * 1e-3) ** 2))
        lo, hi = self.range
        if not (armed and lo <= self._thr_f <= hi and omega2 > self.min_omega2):
            return False
        x = np.array([self._thr_f, 1.0])
        Px = self.P @ x
        k = Px / (self._lam + x @ Px)
        self.theta = self.theta + k * (omega2 - x @ self.theta)
        self.P = (self.P - np.outer(k, Px)) / self._lam
        tr = np.trace(self.P)
        if tr > 1e7:  # no excitation for long: keep the covariance bounded
            self.P *= 1e7 / tr
        self.samples += 1
        return True

    def throttle(self, thrust_n: float) -> float:
        alpha, beta = self.theta
        return min(max((thrust_n / self.k_t - beta) / alpha, 0.0), 1.0)
