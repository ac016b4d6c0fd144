"""Simulated sysid recordings of any :class:`~ndp_cli.model.vehicle.Vehicle`.

Two experiments, as the paper ran them (Section IV-A):

* **Load cell**: the vehicle is bolted to a six-axis load cell and one diagonal pair of
  rotors (same spin direction) is driven with square waves between a low level and a
  rising series of high levels, with the rotors at rest at the start and the end.
  Rotor speeds follow the commanded speed through a first-order lag
  (``vehicle.motor_time_constant_s``, 0.05 s when unset) and come back as DShot
  telemetry: integer rpm with noise. The load cell reads thrust (N, along body +z) and
  yaw torque (N m, about body +z) through its own lightly damped mount (ringing after
  each step), with a bias and a linear drift, white and vibration noise, and the rotor
  reaction torque while the rotors accelerate.
* **Bifilar pendulum**: the vehicle hangs from two parallel wires of length L a
  distance D apart with the axis under test vertical, is turned by a small angle and
  released. Small-angle dynamics ``theta'' + 2 zeta w_n theta' + w_n^2 theta = 0`` with
  ``w_n^2 = m g D^2 / (4 I L)``; the gyro about that axis reads the rate with white noise,
  a bias that drifts, and the hand's tremor before the release.

Columns: load cell ``t_s, rpm_a, rpm_b, force_n, torque_nm``; bifilar ``t_s, rate_radps``.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pandas as pd
from scipy import signal

from ndp_cli.artifacts import atomic_path
from ndp_cli.model.vehicle import Vehicle

DEFAULT_MOTOR_TIME_CONSTANT_S = 0.05
AXES = ("x", "y", "z")
LOADCELL_COLUMNS = ("t_s", "rpm_a", "rpm_b", "force_n", "torque_nm")
BIFILAR_COLUMNS = ("t_s", "rate_radps")

_RAD_PER_S_PER_KRPM = 1000.0 * 2.0 * math.pi / 60.0


def _second_order_lowpass(x: np.ndarray, dt_s: float, natural_hz: float, damping_ratio: float) -> np.ndarray:
    """A unit-gain mount resonance applied to a signal sampled every ``dt_s`` (Tustin), starting at rest."""
    wn = 2.0 * math.pi * natural_hz
    b, a = signal.bilinear([wn**2], [1.0, 2.0 * damping_ratio * wn, wn**2], fs=1.0 / dt_s)
    zi = signal.lfilter_zi(b, a) * x[0]
    return signal.lfilter(b, a, x, zi=zi)[0]


def simulate_loadcell(
    vehicle: Vehicle,
    seed: int = 0,
    *,
    pair_spin: int = 1,
    sample_rate_hz: float = 200.0,
    plateau_s: float = 1.5,
    rest_s: float = 2.0,
    n_levels: int = 7,
) -> pd.DataFrame:
    """A load-cell recording of one diagonal pair of ``vehicle``'s rotors (spin ``pair_spin``: +1 ccw, -1 cw).

    ``torque_nm`` is the yaw torque on the vehicle about body +z: a ccw pair (spin +1) drives it negative.
    """
    if pair_spin not in (1, -1):
        raise ValueError("pair_spin must be +1 (ccw) or -1 (cw)")
    rng = np.random.default_rng(seed)
    tau_s = vehicle.motor_time_constant_s or DEFAULT_MOTOR_TIME_CONSTANT_S
    w_max = vehicle.rotor_speed_max_krpm
    low = max(0.25 * w_max, 1.5 * vehicle.rotor_speed_min_krpm)
    highs = np.linspace(max(0.35 * w_max, low * 1.3), 0.85 * w_max, n_levels)
    levels = [0.0, low]
    for h in highs:
        levels += [float(h), low]
    levels.append(0.0)
    durations = [rest_s] + [plateau_s * rng.uniform(0.9, 1.1) for _ in levels[1:-1]] + [rest_s]

    fine_hz = 2000.0
    dt = 1.0 / fine_hz
    edges = np.concatenate([[0.0], np.cumsum(durations)])
    t_fine = np.arange(0.0, edges[-1], dt)
    segment = np.searchsorted(edges, t_fine, side="right") - 1
    cmd = np.asarray(levels)[segment]
    # Each rotor misses the commanded speed a little, differently at each level.
    mismatch = 1.0 + rng.normal(0.0, 0.015, size=(2, len(levels)))
    decay = math.exp(-dt / tau_s)
    speeds = np.zeros((2, t_fine.size))
    for r in range(2):
        target = cmd * mismatch[r, segment]
        w = 0.0
        for k in range(t_fine.size):
            speeds[r, k] = w
            w = target[k] + (w - target[k]) * decay
    accel_radps2 = np.gradient(speeds, dt, axis=1) * _RAD_PER_S_PER_KRPM
    sum_sq = np.sum(speeds**2, axis=0)

    rotor_inertia_kgm2 = 1.5e-5
    thrust_true = vehicle.k_t_n_per_krpm2 * sum_sq
    torque_true = -pair_spin * (vehicle.k_q_nm_per_krpm2 * sum_sq + rotor_inertia_kgm2 * accel_radps2.sum(axis=0))
    force_mount = _second_order_lowpass(thrust_true, dt, natural_hz=rng.uniform(18, 25), damping_ratio=0.06)
    torque_mount = _second_order_lowpass(torque_true, dt, natural_hz=rng.uniform(12, 16), damping_ratio=0.08)

    # Sample at the telemetry rate with a little timing jitter.
    n = int(edges[-1] * sample_rate_hz)
    t_s = (np.arange(n) + rng.uniform(-0.1, 0.1, n)) / sample_rate_hz + 0.5 / sample_rate_hz
    t_s = t_s[t_s < t_fine[-1]]
    idx = np.searchsorted(t_fine, t_s)
    w_s = speeds[:, idx]
    rpm = np.rint(w_s * 1000.0 + rng.normal(0.0, 20.0, w_s.shape))
    rpm[w_s < 0.3] = 0.0  # the ESC reports 0 below its lowest measurable speed

    force_bias, force_drift = rng.uniform(-0.08, 0.08), rng.uniform(-2e-3, 2e-3)
    torque_bias, torque_drift = rng.uniform(-3e-3, 3e-3), rng.uniform(-1e-4, 1e-4)
    f = force_mount[idx]
    q = torque_mount[idx]
    force = f + force_bias + force_drift * t_s + rng.normal(0, 0.03, t_s.size) + rng.normal(0, 1, t_s.size) * 0.01 * f
    torque = (
        q + torque_bias + torque_drift * t_s + rng.normal(0, 1.5e-3, t_s.size) + rng.normal(0, 1, t_s.size) * 0.01 * q
    )
    return pd.DataFrame(
        {
            "t_s": np.round(t_s, 5),
            "rpm_a": rpm[0].astype(np.int64),
            "rpm_b": rpm[1].astype(np.int64),
            "force_n": np.round(force, 4),
            "torque_nm": np.round(torque, 5),
        }
    )


def bifilar_natural_frequency_radps(
    inertia_kgm2: float, mass_kg: float, gravity_mps2: float, wire_separation_m: float, wire_length_m: float
) -> float:
    """Undamped small-angle frequency of a bifilar pendulum: sqrt(m g D^2 / (4 I L))."""
    return math.sqrt(mass_kg * gravity_mps2 * wire_separation_m**2 / (4.0 * inertia_kgm2 * wire_length_m))


def simulate_bifilar(
    vehicle: Vehicle,
    axis: str,
    seed: int = 0,
    *,
    mass_kg: float | None = None,
    wire_separation_m: float = 0.25,
    wire_length_m: float = 1.0,
    duration_s: float = 30.0,
    release_s: float = 1.0,
    sample_rate_hz: float = 100.0,
    damping_ratio: float = 0.015,
    initial_angle_rad: float = 0.15,
) -> pd.DataFrame:
    """A gyro recording about ``axis`` (body x, y or z) of ``vehicle`` swinging on a bifilar pendulum.

    ``mass_kg`` is the suspended mass (the vehicle's when None).
    """
    if axis not in AXES:
        raise ValueError(f"axis must be one of {AXES}")
    rng = np.random.default_rng(seed)
    m = vehicle.mass_kg if mass_kg is None else mass_kg
    inertia = vehicle.inertia_kgm2[AXES.index(axis)]
    wn = bifilar_natural_frequency_radps(inertia, m, vehicle.gravity_mps2, wire_separation_m, wire_length_m)
    sigma = damping_ratio * wn
    wd = wn * math.sqrt(1.0 - damping_ratio**2)

    n = int(duration_s * sample_rate_hz)
    t_s = (np.arange(n) + 0.5 + rng.uniform(-0.05, 0.05, n)) / sample_rate_hz
    after = np.clip(t_s - release_s, 0.0, None)
    theta0 = initial_angle_rad * rng.uniform(0.8, 1.2)
    rate = np.where(t_s >= release_s, -theta0 * (wn**2 / wd) * np.exp(-sigma * after) * np.sin(wd * after), 0.0)
    # Hand tremor while holding the vehicle, fading out over the release.
    tremor = signal.lfilter([0.05], [1.0, -0.95], rng.normal(0.0, 0.03, n)) * (t_s < release_s)
    bias = rng.uniform(-0.02, 0.02) + rng.uniform(-5e-4, 5e-4) * t_s + np.cumsum(rng.normal(0.0, 2e-5, n))
    gyro = rate + tremor + bias + rng.normal(0.0, 0.01, n)
    return pd.DataFrame({"t_s": np.round(t_s, 5), "rate_radps": np.round(gyro, 5)})


def write_recording_csv(frame: pd.DataFrame, path: str | Path) -> Path:
    """Write a recording as CSV with a header, atomically."""
    with atomic_path(path) as tmp:
        frame.to_csv(tmp, index=False)
    return Path(path)
