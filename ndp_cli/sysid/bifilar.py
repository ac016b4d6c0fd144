"""Moment of inertia about one body axis from a bifilar-pendulum gyro recording.

The vehicle hangs from two parallel wires of length L (m), D (m) apart, the axis under
test vertical and midway between them. Released from a small twist it oscillates with
period T; for small angles ``I = m g T^2 D^2 / (16 pi^2 L)``.

The gyro rate about that axis (rad/s) is fitted, from the release on, with a damped
sinusoid on a drifting bias, ``A exp(-sigma t) sin(omega t + phi) + b0 + b1 t``, by
nonlinear least squares started from the FFT peak. ``T = 2 pi / sqrt(omega^2 + sigma^2)``
(the undamped period); its standard error comes from the fit's covariance and carries
into I as ``se_I = 2 I se_T / T``.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pandas as pd
from scipy import optimize

from ndp_cli.errors import InputDataError
from ndp_cli.sysid.csvin import read_recording

AXES = ("x", "y", "z")


@dataclasses.dataclass(frozen=True)
class BifilarOptions:
    """Pendulum set-up (SI) and fit settings."""

    axis: str
    mass_kg: float
    wire_separation_m: float
    wire_length_m: float
    gravity_mps2: float = 9.81
    time_column: str = "t_s"
    rate_column: str = "rate_radps"
    min_periods: float = 3.0
    min_snr: float = 5.0  # fitted amplitude over its standard error
    min_prominence: float = 10.0  # FFT peak over the spectrum's median (white noise alone: about 4)
    release_fraction: float = 0.3  # the fit starts where |rate| first reaches this fraction of its peak


@dataclasses.dataclass(frozen=True)
class BifilarResult:
    """Fitted oscillation and the inertia about ``axis`` (kg m^2)."""

    axis: str
    inertia_kgm2: float
    inertia_se_kgm2: float
    period_s: float
    period_se_s: float
    damped_frequency_radps: float
    decay_rate_per_s: float
    amplitude_radps: float
    phase_rad: float
    bias_radps: float
    bias_drift_radps2: float
    t_start_s: float
    t_end_s: float
    n_periods: float
    rms_residual_radps: float
    r2: float
    options: BifilarOptions

    @property
    def damping_ratio(self) -> float:
        return self.decay_rate_per_s / math.hypot(self.damped_frequency_radps, self.decay_rate_per_s)

    def model(self, t_s: np.ndarray) -> np.ndarray:
        x = np.asarray(t_s, float) - self.t_start_s
        return (
            self.amplitude_radps
            * np.exp(-self.decay_rate_per_s * x)
            * np.sin(self.damped_frequency_radps * x + self.phase_rad)
            + self.bias_radps
            + self.bias_drift_radps2 * x
        )


def bifilar_inertia_kgm2(
    period_s: float, mass_kg: float, gravity_mps2: float, wire_separation_m: float, wire_length_m: float
) -> float:
    """I = m g T^2 D^2 / (16 pi^2 L)."""
    return mass_kg * gravity_mps2 * period_s**2 * wire_separation_m**2 / (16.0 * math.pi**2 * wire_length_m)


def _check_setup(o: BifilarOptions, source: str) -> None:
    if o.axis not in AXES:
        raise InputDataError(f"expected one of {', '.join(AXES)}, got {o.axis!r}", path=source, field="axis")
    for name, unit in (
        ("mass_kg", "kg"),
        ("wire_separation_m", "m"),
        ("wire_length_m", "m"),
        ("gravity_mps2", "m/s^2"),
    ):
        value = getattr(o, name)
        if not (math.isfinite(value) and value > 0):
            raise InputDataError(f"expected a positive value in {unit}, got {value!r}", path=source, field=name)


def _fft_peak_radps(t: np.ndarray, y: np.ndarray) -> tuple[float, float]:
    """Angular frequency of the strongest spectral peak of the detrended signal and its prominence."""
    dt = float(np.median(np.diff(t)))
    grid = np.arange(t[0], t[-1], dt)
    u = np.interp(grid, t, y)
    u = u - np.polyval(np.polyfit(grid - grid[0], u, 1), grid - grid[0])
    n = grid.size
    spec = np.abs(np.fft.rfft(u * np.hanning(n), n=8 * n))
    freq = np.fft.rfftfreq(8 * n, dt)
    usable = freq > 1.5 / (grid[-1] - grid[0])
    if not np.any(usable):
        return float("nan"), 0.0
    k = int(np.flatnonzero(usable)[np.argmax(spec[usable])])
    if 0 < k < spec.size - 1:  # parabolic refinement of the peak
        a, b, c = spec[k - 1], spec[k], spec[k + 1]
        shift = 0.5 * (a - c) / (a - 2 * b + c) if (a - 2 * b + c) != 0 else 0.0
    else:
        shift = 0.0
    prominence = float(spec[k] / max(np.median(spec[usable]), 1e-300))
    return 2.0 * math.pi * (freq[k] + shift * (freq[1] - freq[0])), prominence


def _linear_at(t: np.ndarray, y: np.ndarray, omega: float, sigma: float) -> np.ndarray:
    env = np.exp(-sigma * t)
    A = np.column_stack([env * np.sin(omega * t), env * np.cos(omega * t), np.ones_like(t), t])
    coef, *_ = np.linalg.lstsq(A, y, rcond=None)
    return coef


def identify_bifilar(frame: pd.DataFrame, options: BifilarOptions, source: str = "<frame>") -> BifilarResult:
    """Fit the damped oscillation of a checked gyro recording and return the inertia about ``options.axis``."""
    o = options
    _check_setup(o, source)
    t_all = frame[o.time_column].to_numpy(float)
    y_all = frame[o.rate_column].to_numpy(float)
    noise = 1.4826 * float(np.median(np.abs(np.diff(y_all, 2) - np.median(np.diff(y_all, 2))))) / math.sqrt(6.0)
    omega_all, prominence = _fft_peak_radps(t_all, y_all)
    no_osc = InputDataError(
        f"no oscillation found (spectral peak {prominence:.1f}x the median against noise {noise:.3g} rad/s); "
        "expected the pendulum's swing about the test axis",
        path=source,
        field=o.rate_column,
    )
    if not math.isfinite(omega_all) or prominence < o.min_prominence:
        raise no_osc
    # The release: where the rate, averaged over an eighth of a period, first nears its largest swing.
    dt = float(np.median(np.diff(t_all)))
    width = max(int(round(2.0 * math.pi / omega_all / 8.0 / dt)), 1)
    smooth = np.convolve(y_all, np.ones(width) / width, mode="same")
    centred = np.abs(smooth - np.median(smooth))
    peak = float(np.percentile(centred, 99.5))
    start = int(np.flatnonzero(centred >= o.release_fraction * peak)[0])
    t0 = float(t_all[start])
    t = t_all[start:] - t0
    y = y_all[start:]
    if t.size < 20 or t[-1] <= 0:
        raise no_osc

    omega0, prominence = _fft_peak_radps(t, y)
    if not math.isfinite(omega0) or prominence < o.min_prominence:
        omega0 = omega_all
    half = t[-1] / 2
    first, second = t < half, t >= half
    a1 = np.hypot(*_linear_at(t[first], y[first], omega0, 0.0)[:2])
    a2 = np.hypot(*_linear_at(t[second], y[second], omega0, 0.0)[:2])
    sigma0 = max(math.log(a1 / a2) / half, 0.0) if a1 > 0 and a2 > 0 else 0.0
    c = _linear_at(t, y, omega0, sigma0)
    p0 = [math.hypot(c[0], c[1]), sigma0, omega0, math.atan2(c[1], c[0]), c[2], c[3]]

    def model(p: np.ndarray) -> np.ndarray:
        amp, sigma, omega, phi, b0, b1 = p
        return amp * np.exp(-sigma * t) * np.sin(omega * t + phi) + b0 + b1 * t

    sol = optimize.least_squares(lambda p: model(p) - y, p0, x_scale="jac", method="lm")
    amp, sigma, omega, phi, b0, b1 = sol.x
    if amp < 0:
        amp, phi = -amp, phi + math.pi
    omega = abs(omega)
    resid = sol.fun
    dof = max(t.size - len(p0), 1)
    s2 = float(resid @ resid) / dof
    try:
        cov = np.linalg.inv(sol.jac.T @ sol.jac) * s2
    except np.linalg.LinAlgError:
        raise no_osc from None
    rms = math.sqrt(float(np.mean(resid**2)))
    amp_se = math.sqrt(max(float(cov[0, 0]), 0.0))
    if not (math.isfinite(omega) and omega > 0 and amp > o.min_snr * amp_se):
        raise no_osc

    omega_n = math.hypot(omega, sigma)
    grad = np.array([omega / omega_n, sigma / omega_n])  # d omega_n / d(omega, sigma): parameters 2 and 1
    var_wn = float(grad @ cov[np.ix_([2, 1], [2, 1])] @ grad)
    period = 2.0 * math.pi / omega_n
    period_se = period * math.sqrt(max(var_wn, 0.0)) / omega_n

    # Periods that stand above the noise: while the envelope exceeds 3 standard errors of the
    # amplitude of a sinusoid fitted to one period alone, 3 rms sqrt(2 / samples per period).
    floor = 3.0 * rms * math.sqrt(2.0 * dt / period)
    visible_s = t[-1] if sigma <= 0 else min(t[-1], math.log(max(amp / floor, 1.0)) / sigma)
    n_periods = max(visible_s, 0.0) / period
    if n_periods < o.min_periods:
        raise InputDataError(
            f"only {n_periods:.1f} period(s) of oscillation (T = {period:.3g} s over {visible_s:.3g} s); "
            f"expected at least {o.min_periods:g}",
            path=source,
            field=o.rate_column,
        )
    inertia = bifilar_inertia_kgm2(period, o.mass_kg, o.gravity_mps2, o.wire_separation_m, o.wire_length_m)
    ss_tot = float(np.sum((y - y.mean()) ** 2))
    return BifilarResult(
        axis=o.axis,
        inertia_kgm2=inertia,
        inertia_se_kgm2=2.0 * inertia * period_se / period,
        period_s=period,
        period_se_s=period_se,
        damped_frequency_radps=float(omega),
        decay_rate_per_s=float(sigma),
        amplitude_radps=float(amp),
        phase_rad=float(math.remainder(phi, 2 * math.pi)),
        bias_radps=float(b0),
        bias_drift_radps2=float(b1),
        t_start_s=t0,
        t_end_s=float(t_all[-1]),
        n_periods=float(n_periods),
        rms_residual_radps=rms,
        r2=1.0 - float(resid @ resid) / ss_tot,
        options=o,
    )


def read_bifilar(path: str | Path, options: BifilarOptions) -> pd.DataFrame:
    return read_recording(path, (options.time_column, options.rate_column), options.time_column)


def identify_bifilar_csv(path: str | Path, options: BifilarOptions) -> BifilarResult:
    """Check the set-up, read and fit a bifilar CSV (the set-up is checked before the file is read)."""
    _check_setup(options, str(path))
    return identify_bifilar(read_bifilar(path, options), options, source=str(path))


def plot_bifilar(frame: pd.DataFrame, result: BifilarResult, path: str | Path) -> Path:
    """A PNG: the gyro rate with the fitted damped sinusoid, and the residuals."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ndp_cli.artifacts import atomic_path

    o = result.options
    t = frame[o.time_column].to_numpy(float)
    y = frame[o.rate_column].to_numpy(float)
    used = t >= result.t_start_s
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(10, 6), sharex=True, constrained_layout=True)
    top.plot(t, y, lw=0.5, color="0.4", label="gyro")
    top.plot(t[used], result.model(t[used]), lw=0.8, color="tab:red", label="fit")
    top.set_ylabel(f"rate about {o.axis} (rad/s)")
    top.set_title(
        f"T = {result.period_s:.5f} +- {result.period_se_s:.1g} s, "
        f"I_{o.axis * 2} = {result.inertia_kgm2:.5g} +- {result.inertia_se_kgm2:.1g} kg m^2"
    )
    top.legend(loc="upper right")
    bottom.axhline(0.0, color="0.5", lw=0.8)
    bottom.plot(t[used], y[used] - result.model(t[used]), lw=0.5)
    bottom.set_xlabel("t (s)")
    bottom.set_ylabel("residual (rad/s)")
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=110)
    plt.close(fig)
    return Path(path)
