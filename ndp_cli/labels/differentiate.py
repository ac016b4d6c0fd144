"""Differentiators for sampled signals: Tustin-discretized ``s / (tau s + 1)``.

With sample period ``T`` and ``a = 2 tau / T``, Tustin's substitution
``s -> (2/T)(1 - z^-1)/(1 + z^-1)`` gives the difference equation

    y[k] = ( (2/T) (x[k] - x[k-1]) + (a - 1) y[k-1] ) / (a + 1)

a derivative low-passed at ``1 / (2 pi tau)`` Hz, delayed by about ``tau`` at
low frequency. The zero-phase variant (offline labelling) differentiates with
central differences and low-passes forward and backward with the Tustin form of
``1 / (tau' s + 1)``, ``tau' = tau / sqrt(2)`` (the same -3 dB corner as one
pass of ``tau``), which removes that delay.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ndp_cli.errors import InputDataError

DEFAULT_TAU_SAMPLES = 4.0  # default tau in sample periods


@dataclasses.dataclass(frozen=True)
class Derivative:
    values: np.ndarray  # same shape as the input
    tau_s: float
    removed_delay_s: float  # delay the zero-phase option removed (0 for the causal filter)


def default_tau_s(sample_period_s: float) -> float:
    return DEFAULT_TAU_SAMPLES * sample_period_s


def _sample_period(t_s: np.ndarray) -> float:
    t_s = np.asarray(t_s, dtype=float)
    if t_s.ndim != 1 or len(t_s) < 3:
        raise InputDataError("need at least 3 time stamps to differentiate", field="t_s")
    dt = np.diff(t_s)
    if np.any(dt <= 0):
        raise InputDataError("time stamps must increase strictly", field="t_s")
    period = float(np.median(dt))
    if np.max(np.abs(dt - period)) > 0.05 * period:
        raise InputDataError("samples must be evenly spaced (resample or split at gaps first)", field="t_s")
    return period


def _filter_from_rest(b: np.ndarray, den: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Filter along axis 0, starting as if ``x`` had been constant at ``x[0]`` forever."""
    from scipy.signal import lfilter, lfilter_zi

    zi = lfilter_zi(b, den).reshape((-1,) + (1,) * (x.ndim - 1)) * x[:1]
    y, _ = lfilter(b, den, x, axis=0, zi=zi)
    return y


def _first_order_lowpass(x: np.ndarray, a: float) -> np.ndarray:
    """Tustin form of 1/(tau s + 1): y[k] = (x[k] + x[k-1] + (a - 1) y[k-1]) / (a + 1)."""
    return _filter_from_rest(np.array([1.0, 1.0]) / (a + 1.0), np.array([1.0, (1.0 - a) / (a + 1.0)]), x)


def tustin_derivative(
    t_s: np.ndarray, x: np.ndarray, tau_s: float | None = None, zero_phase: bool = False
) -> Derivative:
    """d/dt of ``x`` (samples along axis 0) through Tustin's ``s / (tau s + 1)``."""
    T = _sample_period(t_s)
    x = np.asarray(x, dtype=float)
    tau = default_tau_s(T) if tau_s is None else float(tau_s)
    if tau < 0:
        raise InputDataError(f"tau must be >= 0 s, got {tau}", field="tau_s")
    if zero_phase:
        grad = np.gradient(x, T, axis=0)
        if tau == 0:
            return Derivative(grad, tau, 0.0)
        a = 2.0 * (tau / np.sqrt(2.0)) / T
        y = _first_order_lowpass(grad, a)
        y = _first_order_lowpass(y[::-1], a)[::-1]
        return Derivative(y, tau, tau)
    a = 2.0 * tau / T
    b = np.array([2.0 / T, -2.0 / T]) / (a + 1.0)
    den = np.array([1.0, (1.0 - a) / (a + 1.0)])
    return Derivative(_filter_from_rest(b, den, x), tau, 0.0)
