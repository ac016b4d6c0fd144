"""Rotor thrust and drag-torque coefficients and the motor time constant from a load-cell recording.

The recording drives one diagonal pair of rotors (same spin direction) with square
waves. Rotor speeds are in rpm; ``force_n`` is the thrust along body +z and
``torque_nm`` the yaw torque on the vehicle about body +z (a ccw pair, spin +1,
pushes it negative). The fit, per plateau p with ``S_p = mean(Omega_a^2 + Omega_b^2)``
(Omega in kRPM):

    force_p = k_t * S_p,     -spin * torque_p = k_q * S_p       (least squares through the origin)

Plateaus with the rotors at rest tare the load cell: their force and torque give a
bias that drifts linearly in time, removed before the fit. The motor time constant
is the first-order lag fitted to each rotor's speed across each step between
spinning plateaus.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pandas as pd
from scipy import ndimage, optimize

from ndp_cli.errors import InputDataError
from ndp_cli.sysid.csvin import read_recording


@dataclasses.dataclass(frozen=True)
class LoadCellOptions:
    """Column names and plateau detection settings (times in s, speeds in kRPM)."""

    time_column: str = "t_s"
    rpm_a_column: str = "rpm_a"
    rpm_b_column: str = "rpm_b"
    force_column: str = "force_n"
    torque_column: str = "torque_nm"
    pair_spin: int = 1  # +1: the driven pair turns ccw seen from above (vehicle file convention), -1: cw
    smooth_s: float = 0.05  # running-median window on the rotor speed
    lag_s: float = 0.1  # a sample is steady when the speed changes less than the tolerance over +-lag_s
    tolerance: float = 0.02  # relative change allowed on a plateau
    tolerance_floor_krpm: float = 0.05
    settle_s: float = 0.25  # dropped at the start of each steady run (lag tail, mount ringing)
    min_plateau_s: float = 0.3
    rest_max_krpm: float = 0.5  # a plateau below this mean speed is "rotors at rest" (tare)
    min_levels: int = 3  # distinct spinning speed levels needed
    step_window_s: float = 0.3  # plateau time kept on each side of a step for the lag fit

    @property
    def columns(self) -> tuple[str, ...]:
        return (self.time_column, self.rpm_a_column, self.rpm_b_column, self.force_column, self.torque_column)


@dataclasses.dataclass(frozen=True)
class Plateau:
    """One steady level: sample range [start, stop), means of the tared measurements."""

    start: int
    stop: int
    t_start_s: float
    t_end_s: float
    speed_krpm: float  # mean of the two rotors
    sum_sq_krpm2: float  # mean of Omega_a^2 + Omega_b^2
    force_n: float
    torque_nm: float
    at_rest: bool


@dataclasses.dataclass(frozen=True)
class CoefficientFit:
    """A least-squares fit through the origin, y = value * x, over plateau means."""

    value: float
    standard_error: float
    r2: float  # 1 - SS_res / SS_tot, SS_tot about the mean of y
    rms_residual: float
    n_points: int


@dataclasses.dataclass(frozen=True)
class StepFit:
    """A first-order step of one rotor: speed = y1 + (y2 - y1) (1 - exp(-(t - t0)/tau)) after t0."""

    rotor: str
    t0_s: float
    from_krpm: float
    to_krpm: float
    time_constant_s: float


@dataclasses.dataclass(frozen=True)
class LoadCellResult:
    """Identified k_t (N/kRPM^2), k_q (N m/kRPM^2) and motor time constant (s), with their fits."""

    k_t: CoefficientFit
    k_q: CoefficientFit
    motor_time_constant_s: float | None
    motor_time_constant_se_s: float | None
    plateaus: tuple[Plateau, ...]
    steps: tuple[StepFit, ...]
    tare_force_n: tuple[float, float]  # bias at t=0 and drift per second removed from force
    tare_torque_nm: tuple[float, float]
    pair_spin: int

    @property
    def spinning(self) -> tuple[Plateau, ...]:
        return tuple(p for p in self.plateaus if not p.at_rest)


def _fit_through_origin(
    x: np.ndarray, y: np.ndarray, t_mid: np.ndarray, tare_cov: np.ndarray | None = None
) -> CoefficientFit:
    """k = sum(x y) / sum(x^2); its standard error combines the residual scatter and the tare's.

    The scatter term is heteroscedasticity-consistent (HC1): the load cell's noise grows with
    the thrust. The tare term carries the uncertainty of the bias b0 + b1 t removed from every
    plateau (``tare_cov``, 2x2 over b0, b1) into k through ``dk/db = -[sum x, sum x t] / sum x^2``.
    """
    sxx = float(np.dot(x, x))
    k = float(np.dot(x, y) / sxx)
    resid = y - k * x
    n = x.size
    var = n / max(n - 1, 1) * float(np.sum(x**2 * resid**2)) / sxx**2
    if tare_cov is not None:
        g = np.array([x.sum(), float(np.dot(x, t_mid))]) / sxx
        var += float(g @ tare_cov @ g)
    ss_tot = float(np.sum((y - y.mean()) ** 2))
    r2 = 1.0 - float(np.dot(resid, resid)) / ss_tot if ss_tot > 0 else float("nan")
    return CoefficientFit(k, math.sqrt(var), r2, math.sqrt(float(np.mean(resid**2))), n)


def _odd(n: float) -> int:
    n = max(int(round(n)), 1)
    return n if n % 2 else n + 1


def find_plateaus(t_s: np.ndarray, speed_krpm: np.ndarray, options: LoadCellOptions) -> list[tuple[int, int]]:
    """Sample ranges [start, stop) where the rotor speed holds a level, transients removed."""
    dt = float(np.median(np.diff(t_s)))
    smooth = ndimage.median_filter(speed_krpm, size=_odd(options.smooth_s / dt), mode="nearest")
    h = max(int(round(options.lag_s / dt)), 1)
    padded = np.pad(smooth, h, mode="edge")
    change = np.abs(padded[2 * h :] - padded[: -2 * h])
    tol = np.maximum(options.tolerance * np.abs(smooth), options.tolerance_floor_krpm)
    steady = change < tol
    edges = np.flatnonzero(np.diff(np.concatenate([[0], steady.astype(np.int8), [0]])))
    ranges = []
    for start, stop in zip(edges[::2], edges[1::2], strict=True):
        begin = np.searchsorted(t_s, t_s[start] + options.settle_s)
        end = int(stop)  # the +-lag_s window already keeps the next step out
        if end <= begin or t_s[end - 1] - t_s[begin] < options.min_plateau_s:
            continue
        level = smooth[begin:end]
        spread = float(level.max() - level.min())
        if spread > 3.0 * max(options.tolerance * float(np.median(np.abs(level))), options.tolerance_floor_krpm):
            continue  # a slow ramp, not a level
        ranges.append((int(begin), int(end)))
    return ranges


def _tare(t_s: np.ndarray, y: np.ndarray, rest: list[tuple[int, int]]) -> tuple[float, float, np.ndarray | None]:
    """Bias at t=0, drift per second and their covariance from the rest plateaus.

    None: no tare (bias taken as zero); one: a constant bias; two or more: a linear drift.
    """
    if not rest:
        return 0.0, 0.0, None
    idx = np.concatenate([np.arange(a, b) for a, b in rest])
    A = np.column_stack([np.ones(idx.size), t_s[idx]]) if len(rest) > 1 else np.ones((idx.size, 1))
    coef, *_ = np.linalg.lstsq(A, y[idx], rcond=None)
    resid = y[idx] - A @ coef
    cov = np.zeros((2, 2))
    k = A.shape[1]
    cov[:k, :k] = float(resid @ resid) / max(idx.size - k, 1) * np.linalg.inv(A.T @ A)
    return float(coef[0]), float(coef[1]) if k > 1 else 0.0, cov


def _fit_step(t: np.ndarray, y: np.ndarray, y1: float, y2: float) -> tuple[float, float] | None:
    """(t0, tau) of a first-order step from y1 to y2, or None if the fit fails."""
    frac = (y - y1) / (y2 - y1)
    above10 = np.flatnonzero(frac > 0.1)
    above63 = np.flatnonzero(frac > 1.0 - math.exp(-1.0))
    if above10.size == 0 or above63.size == 0:
        return None
    t10, t63 = t[above10[0]], t[above63[0]]
    tau0 = max((t63 - t10) / 0.895, 1e-3)
    t00 = t10 - 0.105 * tau0

    def model(p: np.ndarray) -> np.ndarray:
        t0, log_tau, a, b = p
        x = np.clip(t - t0, 0.0, None)
        return a + (b - a) * -np.expm1(-x / math.exp(log_tau))

    sol = optimize.least_squares(lambda p: model(p) - y, [t00, math.log(tau0), y1, y2], x_scale="jac")
    if not sol.success:
        return None
    tau = math.exp(sol.x[1])
    if not (0.0 < tau < (t[-1] - t[0])):
        return None
    return float(sol.x[0]), tau


def identify_loadcell(
    frame: pd.DataFrame, options: LoadCellOptions = LoadCellOptions(), source: str = "<frame>"
) -> LoadCellResult:
    """Fit k_t, k_q and the motor time constant to a checked recording (see :func:`read_loadcell`)."""
    o = options
    t = frame[o.time_column].to_numpy(float)
    w = np.vstack([frame[o.rpm_a_column].to_numpy(float), frame[o.rpm_b_column].to_numpy(float)]) / 1000.0
    force = frame[o.force_column].to_numpy(float)
    torque = frame[o.torque_column].to_numpy(float)
    speed = w.mean(axis=0)
    sum_sq = np.sum(w**2, axis=0)

    ranges = find_plateaus(t, speed, o)
    is_rest = [float(np.mean(speed[a:b])) < o.rest_max_krpm for a, b in ranges]
    rest = [r for r, flag in zip(ranges, is_rest, strict=True) if flag]
    spin_ranges = [r for r, flag in zip(ranges, is_rest, strict=True) if not flag]
    levels = sorted(float(np.mean(speed[a:b])) for a, b in spin_ranges)
    distinct = 0 if not levels else 1 + sum(1 for lo, hi in zip(levels, levels[1:], strict=False) if hi > lo * 1.05)
    if len(spin_ranges) < o.min_levels or distinct < o.min_levels:
        raise InputDataError(
            f"no distinguishable plateaus: found {len(spin_ranges)} steady spinning level(s), {distinct} distinct; "
            f"expected square waves with at least {o.min_levels} distinct rotor-speed levels, each held "
            f"longer than {2 * o.lag_s + o.settle_s + o.min_plateau_s:.2f} s plus the motor's settling time",
            path=source,
            field=f"{o.rpm_a_column}/{o.rpm_b_column}",
        )

    f_bias = _tare(t, force, rest)
    q_bias = _tare(t, torque, rest)
    force_tared = force - (f_bias[0] + f_bias[1] * t)
    torque_tared = torque - (q_bias[0] + q_bias[1] * t)
    plateaus = tuple(
        Plateau(
            a,
            b,
            float(t[a]),
            float(t[b - 1]),
            float(np.mean(speed[a:b])),
            float(np.mean(sum_sq[a:b])),
            float(np.mean(force_tared[a:b])),
            float(np.mean(torque_tared[a:b])),
            flag,
        )
        for (a, b), flag in zip(ranges, is_rest, strict=True)
    )
    spinning = [p for p in plateaus if not p.at_rest]
    x = np.array([p.sum_sq_krpm2 for p in spinning])
    t_mid = np.array([0.5 * (p.t_start_s + p.t_end_s) for p in spinning])
    k_t = _fit_through_origin(x, np.array([p.force_n for p in spinning]), t_mid, f_bias[2])
    k_q = _fit_through_origin(x, -o.pair_spin * np.array([p.torque_nm for p in spinning]), t_mid, q_bias[2])
    if k_t.value <= 0:
        raise InputDataError(
            f"thrust falls as the rotors speed up (k_t would be {k_t.value:.4g}); expected force along body +z",
            path=source,
            field=o.force_column,
        )
    if k_q.value <= 0:
        other = "cw" if o.pair_spin > 0 else "ccw"
        raise InputDataError(
            f"yaw torque has the sign of a {other} pair (k_q would be {k_q.value:.4g}); pass the driven pair's "
            "spin (--spin) or check the load cell's torque axis (body +z, up)",
            path=source,
            field=o.torque_column,
        )

    steps: list[StepFit] = []
    window = o.step_window_s
    for p, q in zip(plateaus, plateaus[1:], strict=False):
        if p.at_rest or q.at_rest:
            continue
        lo = np.searchsorted(t, max(p.t_end_s - window, p.t_start_s))
        hi = np.searchsorted(t, min(q.t_start_s + window, q.t_end_s), side="right")
        for r, name in enumerate(("a", "b")):
            y = w[r, lo:hi]
            y1 = float(np.mean(w[r, p.start : p.stop]))
            y2 = float(np.mean(w[r, q.start : q.stop]))
            if abs(y2 - y1) < 10 * o.tolerance_floor_krpm:
                continue
            fit = _fit_step(t[lo:hi], y, y1, y2)
            if fit is not None:
                steps.append(StepFit(name, fit[0], y1, y2, fit[1]))
    taus = np.array([s.time_constant_s for s in steps])
    tau = float(np.median(taus)) if taus.size else None
    # The median of the per-step fits; its standard error is about 1.2533 sigma / sqrt(n).
    tau_se = float(1.2533 * np.std(taus, ddof=1) / math.sqrt(taus.size)) if taus.size > 1 else None
    return LoadCellResult(k_t, k_q, tau, tau_se, plateaus, tuple(steps), f_bias[:2], q_bias[:2], o.pair_spin)


def read_loadcell(path: str | Path, options: LoadCellOptions = LoadCellOptions()) -> pd.DataFrame:
    """The recording's columns as float64, checked (missing columns, NaNs, time order)."""
    return read_recording(path, options.columns, options.time_column)


def identify_loadcell_csv(path: str | Path, options: LoadCellOptions = LoadCellOptions()) -> LoadCellResult:
    """Read and fit a load-cell CSV."""
    return identify_loadcell(read_loadcell(path, options), options, source=str(path))


def plot_loadcell(frame: pd.DataFrame, result: LoadCellResult, path: str | Path, options: LoadCellOptions) -> Path:
    """A PNG: rotor speed with the plateaus used, both fits, and their residuals."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ndp_cli.artifacts import atomic_path

    t = frame[options.time_column].to_numpy(float)
    speed = (frame[options.rpm_a_column].to_numpy(float) + frame[options.rpm_b_column].to_numpy(float)) / 2000.0
    spinning = result.spinning
    x = np.array([p.sum_sq_krpm2 for p in spinning])
    fig = plt.figure(figsize=(10, 9), constrained_layout=True)
    grid = fig.add_gridspec(3, 2)
    ax = fig.add_subplot(grid[0, :])
    ax.plot(t, speed, lw=0.6, color="0.3", label="mean rotor speed")
    for p in result.plateaus:
        ax.axvspan(p.t_start_s, p.t_end_s, color="tab:blue" if not p.at_rest else "tab:gray", alpha=0.25, lw=0)
    ax.set_xlabel("t (s)")
    ax.set_ylabel("rotor speed (kRPM)")
    title = "plateaus used (blue: fit, gray: tare)"
    if result.motor_time_constant_s is not None:
        title += f"; motor time constant {result.motor_time_constant_s * 1000:.1f} ms"
    ax.set_title(title)
    xs = np.linspace(0.0, x.max() * 1.05, 50)
    panels = (
        ("thrust (N)", np.array([p.force_n for p in spinning]), result.k_t, "k_t"),
        ("-spin x yaw torque (N m)", -result.pair_spin * np.array([p.torque_nm for p in spinning]), result.k_q, "k_q"),
    )
    for col, (label, y, fit, name) in enumerate(panels):
        top = fig.add_subplot(grid[1, col])
        top.plot(x, y, "o", ms=4)
        top.plot(xs, fit.value * xs, "-", lw=1)
        top.set_xlabel("sum of squared rotor speeds (kRPM^2)")
        top.set_ylabel(label)
        top.set_title(f"{name} = {fit.value:.5g} +- {fit.standard_error:.2g}, R^2 = {fit.r2:.5f}")
        bottom = fig.add_subplot(grid[2, col])
        bottom.axhline(0.0, color="0.5", lw=0.8)
        bottom.plot(x, y - fit.value * x, "o", ms=4)
        bottom.set_xlabel("sum of squared rotor speeds (kRPM^2)")
        bottom.set_ylabel("residual")
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=110)
    plt.close(fig)
    return Path(path)
