"""Scripted flights in in-repo physics, for tests and benchmarks (not part of the product).

Both scripts integrate the nominal rigid-body model (:mod:`ndp_cli.model.dynamics`) with RK4 under one
geometric controller (:func:`geometric_control`: position PID, tilt limit, attitude error to body rates, a
rate loop to torques) that knows only the nominal vehicle, and return what a log would hold plus the truth:

- :func:`simulate_flight` (for ``ndp label``): an upper vehicle hovering and a lower one sweeping back and
  forth beneath it, pushed down by a known Gaussian "downwash" force; the true rotors are ``k_t_bias``
  stronger than the nominal vehicle says (a constant bias the label's bias elimination must remove). Sensors
  as MAVROS publishes them: odometry position sigma 1 mm, velocity sigma ``velocity_sigma_mps`` (body FLU
  twist), integer ESC rpm, IMU specific force with vibration noise. The applied disturbance is for scoring.
- :func:`generate_flight` / :func:`generate_flights` (for ``ndp diagnose``): two quadrotors with the hidden
  effects of a case: a thrust-coefficient or mass error (a different true vehicle), rotor drag, ground effect
  and a neighbour's downwash (forces of :mod:`ndp_cli.model.effects` at the true state), motor lag (the
  rotors follow their commands through a first-order lag) or latency (the commands reach the rotors late);
  the log holds the rotor speeds and the commanded thrust. Every case also has small turbulent gusts. The
  flight is written as a canonical flight table with sensor noise, a clock offset between the vehicles, a
  gap, and optionally no ESC telemetry. Vehicle ``a`` hovers, flies a fast figure eight, skims the ground,
  climbs hard and tilts aggressively, then hovers while vehicle ``b`` parks above it.

These forms are the library's own (the hidden effects of the diagnosis cases are
:mod:`ndp_cli.model.effects`'s): recovering them checks the fitting; the SITL cases
(:mod:`benchmarks.scripted.sitl_cases`) check the physics.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from ndp_cli import tables as T
from ndp_cli.artifacts import atomic_path, make_manifest, write_json_atomic
from ndp_cli.logs.streams import BatteryStream, EscStream, ImuStream, OdometryStream, VehicleStreams
from ndp_cli.model.dynamics import rigid_body_derivative, rk4_step
from ndp_cli.model.effects import EFFECTS, EffectInputs
from ndp_cli.model.frames import (
    E_Z,
    quat_conjugate,
    quat_from_axis_angle,
    quat_multiply,
    quat_normalize,
    quat_rotate,
    quat_to_rotmat,
)
from ndp_cli.model.vehicle import Vehicle

# --- the controller both scripts fly ---------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class ControlGains:
    """Gains of :func:`geometric_control` (position in 1/s^2 and 1/s, attitude in rad/s per rad, rate in 1/s)."""

    kp: float = 6.0
    kd: float = 4.0
    ki: float = 0.0
    max_tilt_deg: float | None = None  # the horizontal command limited to this tilt (None: no limit)
    k_attitude: tuple[float, float, float] = (9.0, 9.0, 9.0)
    max_rate_radps: float | None = 6.0
    k_rate: tuple[float, float, float] = (28.0, 28.0, 28.0)


SWEEP_GAINS = ControlGains(k_attitude=(6.67, 6.88, 5.0), max_rate_radps=None, k_rate=(12.77, 11.94, 8.28))
EFFECT_GAINS = ControlGains(ki=1.5, max_tilt_deg=40.0)


def geometric_control(x: np.ndarray, p_ref: np.ndarray, v_ref: np.ndarray, a_ref: np.ndarray, vehicle: Vehicle,
                      gains: ControlGains, integ: np.ndarray | None = None) -> np.ndarray:
    """Rotor speed commands (N, 4) kRPM for states ``x`` (N, 13): position PID to a thrust vector, the attitude
    error on SO(3) to body rates, a rate loop to torques, allocation on the nominal vehicle."""
    g = vehicle.gravity_mps2
    p, v, q, w = x[:, 0:3], x[:, 3:6], x[:, 6:10], x[:, 10:13]
    a_cmd = a_ref + gains.kp * (p_ref - p) + gains.kd * (v_ref - v)
    if integ is not None:
        a_cmd = a_cmd + gains.ki * integ
    a_cmd = a_cmd + g * E_Z
    if gains.max_tilt_deg is not None:
        horiz = np.linalg.norm(a_cmd[:, :2], axis=-1, keepdims=True)
        limit = np.maximum(a_cmd[:, 2:3], 0.5 * g) * math.tan(math.radians(gains.max_tilt_deg))
        a_cmd[:, :2] *= np.minimum(1.0, limit / np.maximum(horiz, 1e-9))
        a_cmd[:, 2] = np.maximum(a_cmd[:, 2], 0.2 * g)
    R = quat_to_rotmat(q)
    f_c = vehicle.mass_kg * np.einsum("ni,ni->n", a_cmd, R[:, :, 2])
    z_des = a_cmd / np.linalg.norm(a_cmd, axis=-1, keepdims=True)
    y_des = np.cross(z_des, np.array([1.0, 0.0, 0.0]))
    y_des /= np.linalg.norm(y_des, axis=-1, keepdims=True)
    x_des = np.cross(y_des, z_des)
    R_des = np.stack([x_des, y_des, z_des], axis=-1)
    E = np.einsum("nji,njk->nik", R_des, R) - np.einsum("nji,njk->nik", R, R_des)
    e_R = 0.5 * np.stack([E[:, 2, 1], E[:, 0, 2], E[:, 1, 0]], axis=-1)
    w_des = -np.asarray(gains.k_attitude) * e_R
    if gains.max_rate_radps is not None:
        w_des = np.clip(w_des, -gains.max_rate_radps, gains.max_rate_radps)
    inertia = np.asarray(vehicle.inertia_kgm2)
    tau = inertia * (np.asarray(gains.k_rate) * (w_des - w)) + np.cross(w, inertia * w)
    speeds = vehicle.rotor_speeds_from_wrench(np.concatenate([f_c[:, None], tau], axis=-1))
    return np.clip(speeds, vehicle.rotor_speed_min_krpm, vehicle.rotor_speed_max_krpm)


# --- the label script: a sweep under a hovering vehicle ---------------------------------------------


@dataclasses.dataclass(frozen=True)
class SyntheticFlightOptions:
    duration_s: float = 40.0
    hover_s: float = 6.0  # hover apart at the start (bias segment)
    sim_rate_hz: float = 200.0
    log_rate_hz: float = 100.0
    sweep_period_s: float = 16.0
    sweep_amplitude_m: float = 1.2
    height_low_m: float = 1.0
    height_high_m: float = 1.6
    downwash_peak_n: float = 2.0  # at zero horizontal offset, 0.6 m below
    downwash_sigma_m: float = 0.2
    k_t_bias: float = 0.02  # true k_t = (1 + bias) * nominal k_t
    position_sigma_m: float = 0.001
    velocity_sigma_mps: float = 0.01
    imu_sigma_mps2: float = 0.3
    t0_s: float = 10.0  # log clock at the first sample
    seed: int = 0


@dataclasses.dataclass(frozen=True)
class SyntheticFlight:
    streams: list[VehicleStreams]
    truth_t_s: np.ndarray  # (n,) log times of the truth samples
    truth_force_W_n: dict[str, np.ndarray]  # vehicle -> (n, 3) applied disturbance, world ENU


def downwash_force(dp_W_m: np.ndarray, options: SyntheticFlightOptions) -> np.ndarray:
    """Force (N, world) on a vehicle at ``-dp`` below a neighbour: ``dp = p_neighbour - p_ego``."""
    dp = np.atleast_2d(dp_W_m)
    dz = dp[:, 2]
    horizontal = dp[:, 0] ** 2 + dp[:, 1] ** 2
    sigma = options.downwash_sigma_m * (1.0 + 0.5 * np.clip(dz - 0.6, 0.0, None))
    gain = np.where(dz > 0, np.exp(-np.clip(dz - 0.6, 0.0, None)), 0.0)
    fz = -options.downwash_peak_n * gain * np.exp(-horizontal / (2 * sigma**2))
    return np.stack([np.zeros_like(fz), np.zeros_like(fz), fz], axis=1)


def _sweep_references(t: float, o: SyntheticFlightOptions) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Position, velocity, acceleration references of both vehicles (2, 3) each."""
    p = np.array([[0.0, 0.0, o.height_high_m], [-o.sweep_amplitude_m, 0.0, o.height_low_m]])
    v = np.zeros((2, 3))
    a = np.zeros((2, 3))
    if t > o.hover_s:
        w = 2 * np.pi / o.sweep_period_s
        s = t - o.hover_s
        ramp = min(1.0, s / 2.0)  # ease in over 2 s
        p[1, 0] = -o.sweep_amplitude_m * np.cos(w * s) * ramp + (-o.sweep_amplitude_m) * (1 - ramp)
        v[1, 0] = o.sweep_amplitude_m * w * np.sin(w * s) * ramp
        a[1, 0] = o.sweep_amplitude_m * w * w * np.cos(w * s) * ramp
    return p, v, a


def simulate_flight(vehicle: Vehicle, options: SyntheticFlightOptions = SyntheticFlightOptions()) -> SyntheticFlight:
    """Simulate, sample and add sensor noise; return the two vehicles' streams and the truth."""
    o = options
    rng = np.random.default_rng(o.seed)
    true_vehicle = vehicle.replace(k_t_n_per_krpm2=vehicle.k_t_n_per_krpm2 * (1 + o.k_t_bias))
    dt = 1.0 / o.sim_rate_hz
    every = int(round(o.sim_rate_hz / o.log_rate_hz))
    n_steps = int(round(o.duration_s * o.sim_rate_hz))
    p0, _, _ = _sweep_references(0.0, o)
    x = np.zeros((2, 13))
    x[:, 0:3] = p0
    x[:, 6] = 1.0
    log: dict[str, list] = {k: [] for k in ("t", "x", "rotor", "f_d", "xdot")}

    def deriv(xs: np.ndarray, rotor: np.ndarray, f_d: np.ndarray) -> np.ndarray:
        return rigid_body_derivative(xs, rotor, true_vehicle, f_d)  # both vehicles at once

    for k in range(n_steps + 1):
        t = k * dt
        refs = _sweep_references(t, o)
        rotor = geometric_control(x, *refs, vehicle, SWEEP_GAINS)
        f_d = np.zeros((2, 3))
        f_d[1] = downwash_force(x[0, 0:3] - x[1, 0:3], o)[0]
        if k % every == 0:
            log["t"].append(t)
            log["x"].append(x.copy())
            log["rotor"].append(rotor.copy())
            log["f_d"].append(f_d.copy())
            log["xdot"].append(deriv(x, rotor, f_d))
        x = rk4_step(deriv, x, dt, rotor, f_d)
        x[:, 6:10] /= np.linalg.norm(x[:, 6:10], axis=1, keepdims=True)

    t_s = o.t0_s + np.asarray(log["t"])
    X = np.asarray(log["x"])  # (n, 2, 13)
    rotor = np.asarray(log["rotor"])
    f_d = np.asarray(log["f_d"])
    xdot = np.asarray(log["xdot"])
    n = len(t_s)
    streams, truth = [], {}
    for i, ns in enumerate(("uav0", "uav1")):
        p = X[:, i, 0:3]
        v_W = X[:, i, 3:6]
        q = X[:, i, 6:10]
        w = X[:, i, 10:13]
        v_B = quat_rotate(quat_conjugate(q), v_W)
        a_W = xdot[:, i, 3:6]
        specific_B = quat_rotate(quat_conjugate(q), a_W + vehicle.gravity_mps2 * E_Z)
        odom = OdometryStream(
            t_s,
            p + rng.normal(0.0, o.position_sigma_m, (n, 3)),
            q,
            v_B + rng.normal(0.0, o.velocity_sigma_mps, (n, 3)),
            w + rng.normal(0.0, 0.005, (n, 3)),
        )
        esc = EscStream(t_s, np.round(rotor[:, i] * 1000.0).astype(np.int64))
        imu = ImuStream(t_s, q, w, specific_B + rng.normal(0.0, o.imu_sigma_mps2, (n, 3)))
        battery = BatteryStream(t_s[::10], np.full(len(t_s[::10]), 15.8))
        streams.append(VehicleStreams(ns, odom, esc=esc, imu=imu, battery=battery))
        truth[ns] = f_d[:, i]
    return SyntheticFlight(streams, t_s, truth)


# --- the diagnosis script: hidden effects ---------------------------------------------------------

SINGLE_CASES = (
    "rotor_drag",
    "ground_effect",
    "downwash",
    "motor_lag",
    "thrust_coefficient_error",
    "mass_error",
    "latency",
)
CASES: dict[str, tuple[str, ...]] = {
    "null": (),
    **{name: (name,) for name in SINGLE_CASES},
    "rotor_drag+ground_effect": ("rotor_drag", "ground_effect"),
    "thrust_coefficient_error+downwash": ("thrust_coefficient_error", "downwash"),
}
FLIGHT_TABLE_NAME = "flights.parquet"


@dataclasses.dataclass(frozen=True)
class GeneratorOptions:
    """Flight length, rates and the realism knobs (noise in SI units, 1-sigma)."""

    duration_s: float = 40.0
    rate_hz: float = 100.0
    esc_telemetry: bool = True
    position_noise_m: float = 0.0005
    velocity_noise_mps: float = 0.005
    attitude_noise_rad: float = 0.002
    gyro_noise_radps: float = 0.003
    rotor_noise_krpm: float = 0.02
    imu_noise_mps2: float = 0.05
    gust_force_n: float = 0.03
    gust_time_s: float = 0.5
    clock_offset_s: float = 0.008  # vehicle b's clock runs this far ahead of vehicle a's
    gap_s: tuple[float, float] | None = (20.0, 20.3)  # samples of vehicle a dropped here


@dataclasses.dataclass(frozen=True)
class GeneratedFlight:
    case: str
    seed: int
    table: pd.DataFrame
    truth: Mapping[str, Mapping[str, float]]  # effect name -> parameter values


def truth_parameters(case: str, rng: np.random.Generator, vehicle: Vehicle) -> dict[str, dict[str, float]]:
    """The hidden effects of ``case``, their parameters drawn per seed within realistic ranges."""
    if case not in CASES:
        raise KeyError(f"unknown case '{case}' (known: {sorted(CASES)})")
    sign = 1.0 if rng.random() < 0.5 else -1.0
    draws = {
        "rotor_drag": lambda: {"d_xy_nspm": rng.uniform(0.25, 0.45), "d_z_nspm": rng.uniform(0.1, 0.25)},
        "ground_effect": lambda: {"rotor_radius_m": rng.uniform(0.12, 0.16)},
        "downwash": lambda: {
            "force_fraction": rng.uniform(0.15, 0.25),
            "width_m": rng.uniform(0.25, 0.35),
            "core_m": rng.uniform(0.2, 0.4),
        },
        "motor_lag": lambda: {"time_constant_s": rng.uniform(0.03, 0.06)},
        "thrust_coefficient_error": lambda: {"relative_error": sign * rng.uniform(0.06, 0.12)},
        "mass_error": lambda: {"mass_error_kg": sign * rng.uniform(0.08, 0.16)},
        "latency": lambda: {"delay_s": rng.uniform(0.03, 0.07)},
    }
    return {name: draws[name]() for name in CASES[case]}


def _smooth_window(t: np.ndarray, start: float, stop: float, ramp: float) -> np.ndarray:
    up = np.clip((t - start) / ramp, 0.0, 1.0)
    down = np.clip((stop - t) / ramp, 0.0, 1.0)
    return 0.5 - 0.5 * np.cos(np.pi * np.minimum(up, down))


def _references(t: np.ndarray, rng: np.random.Generator, duration_s: float) -> np.ndarray:
    """Reference positions of vehicles a and b, shape (2, n, 3), world ENU."""
    s = duration_s / 40.0  # phases scale with the flight length
    p_a = np.zeros((len(t), 3))
    p_a[:, 2] = 1.0
    # fast figure eight
    w8, amp = rng.uniform(1.1, 1.3), rng.uniform(1.8, 2.3)
    win = _smooth_window(t, 6 * s, 16 * s, 1.5)
    tau = t - 6 * s
    p_a[:, 0] += win * amp * np.sin(w8 * tau)
    p_a[:, 1] += win * 0.5 * amp * np.sin(2 * w8 * tau)
    # skim the ground
    h_low = rng.uniform(0.12, 0.16)
    win = _smooth_window(t, 16 * s, 24 * s, 2.0)
    p_a[:, 2] += win * (h_low - 1.0 + 0.12 * (1 - np.cos(0.9 * (t - 16 * s))))
    p_a[:, 0] += win * 0.8 * np.sin(0.6 * (t - 16 * s))
    # hard climbs and aggressive tilts
    win = _smooth_window(t, 24 * s, 31 * s, 1.0)
    wz, wx = rng.uniform(2.2, 2.6), rng.uniform(3.0, 3.4)
    p_a[:, 2] += win * 0.6 * np.sin(wz * (t - 24 * s))
    p_a[:, 0] += win * 0.45 * np.sin(wx * (t - 24 * s))
    p_a[:, 1] += win * 0.3 * np.sin(0.7 * wx * (t - 24 * s))
    # slow drift while b is above
    win = _smooth_window(t, 31 * s, duration_s, 1.0)
    drift = np.zeros_like(p_a)
    drift[:, 0] = win * 0.25 * np.sin(0.8 * (t - 31 * s))
    drift[:, 1] = win * 0.25 * np.sin(1.1 * (t - 31 * s))
    p_a += drift

    p_b = np.zeros((len(t), 3))
    park = np.array([-3.0, 3.0, 1.8])
    above = _smooth_window(t, 30 * s, duration_s + 10.0, 2.5)  # moves over a from 30 s and stays
    hold = _smooth_window(t, 32.5 * s, duration_s + 10.0, 1.0)
    z_b = 1.8 + hold * (0.3 * np.sin(rng.uniform(0.7, 0.9) * (t - 32.5 * s)))
    over = np.stack([hold * 0.3 * np.sin(1.3 * t), hold * 0.3 * np.sin(0.9 * t + 1.0), z_b], axis=-1) + drift
    p_b = park[None, :] * (1 - above[:, None]) + over * above[:, None]
    return np.stack([p_a, p_b])


def _inputs(vehicle: Vehicle, t: float, x: np.ndarray, speeds: np.ndarray) -> EffectInputs:
    """Effect inputs for vehicles stacked in pairs (2s, 2s + 1): each one's neighbour is its partner."""
    partner = np.arange(x.shape[0]) ^ 1
    return EffectInputs(
        vehicle=vehicle,
        t_s=np.full(x.shape[0], t),
        p_W=x[:, 0:3],
        v_W=x[:, 3:6],
        q=x[:, 6:10],
        omega_B=x[:, 10:13],
        rotor_speed_krpm=speeds,
        neighbor_dp_W=x[partner, 0:3] - x[:, 0:3],
    )


def _per_vehicle(truths: list[dict[str, dict[str, float]]], effect: str, param: str) -> np.ndarray:
    """One value per simulated vehicle (two per seed)."""
    return np.repeat([tr[effect][param] for tr in truths], 2)


def generate_flight(case: str, seed: int, vehicle: Vehicle, options: GeneratorOptions | None = None) -> GeneratedFlight:
    """Simulate ``case`` with ``seed``; the returned table is what a log would hold, ``truth`` is for scoring."""
    return generate_flights(case, [seed], vehicle, options)[0]


def generate_flights(
    case: str, seeds: list[int], vehicle: Vehicle, options: GeneratorOptions | None = None
) -> list[GeneratedFlight]:
    """Simulate ``case`` once per seed, all seeds in one batch (vehicle pairs side by side)."""
    opts = options or GeneratorOptions()
    rngs = [np.random.default_rng(seed) for seed in seeds]
    truths = [truth_parameters(case, rng, vehicle) for rng in rngs]
    hidden = CASES[case]
    dt = 1.0 / opts.rate_hz
    n = int(round(opts.duration_s * opts.rate_hz))
    t = np.arange(n) * dt
    p_ref = np.concatenate([_references(t, rng, opts.duration_s) for rng in rngs])  # (N, n, 3)
    v_ref = np.gradient(p_ref, dt, axis=1)
    a_ref = np.gradient(v_ref, dt, axis=1)
    n_veh = p_ref.shape[0]
    gust_decay = math.exp(-dt / opts.gust_time_s)
    gust_kicks = np.concatenate(
        [rng.normal(0.0, opts.gust_force_n * math.sqrt(1 - gust_decay**2), (2, n, 3)) for rng in rngs]
    )

    forces = [(EFFECTS[name](), name) for name in ("rotor_drag", "ground_effect", "downwash") if name in hidden]
    force_theta = {name: np.stack([_per_vehicle(truths, name, p.name) for p in e.parameters]) for e, name in forces}
    kt_error = (
        _per_vehicle(truths, "thrust_coefficient_error", "relative_error")
        if "thrust_coefficient_error" in hidden
        else None
    )
    mass_ratio = (
        vehicle.mass_kg / (vehicle.mass_kg + _per_vehicle(truths, "mass_error", "mass_error_kg"))
        if "mass_error" in hidden
        else None
    )
    lag_s = _per_vehicle(truths, "motor_lag", "time_constant_s") if "motor_lag" in hidden else None
    delay_steps = (np.round(_per_vehicle(truths, "latency", "delay_s") / dt).astype(int)
                   if "latency" in hidden else np.zeros(n_veh, int))
    kt_effect = EFFECTS["thrust_coefficient_error"]()

    x = np.stack([np.concatenate([p_ref[i, 0], np.zeros(3), [1.0, 0, 0, 0], np.zeros(3)]) for i in range(n_veh)])
    integ = np.zeros((n_veh, 3))
    true_hover = vehicle.hover_rotor_speed_krpm
    if kt_error is not None:
        true_hover = true_hover / np.sqrt(1.0 + kt_error)[:, None]
    if mass_ratio is not None:
        true_hover = true_hover / np.sqrt(mass_ratio)[:, None]
    actual = np.ones((n_veh, 4)) * true_hover
    alpha = (1.0 - np.exp(-dt / lag_s))[:, None] if lag_s is not None else None
    gust = np.zeros((n_veh, 3))

    def derivative(x: np.ndarray, spin: np.ndarray, t_now: float, gust: np.ndarray) -> np.ndarray:
        """The true world: nominal model plus the hidden effects at this state and rotor speed."""
        inputs = _inputs(vehicle, t_now, x, spin)
        f_d = gust.copy()
        tau_d = np.zeros((n_veh, 3))
        for e, name in forces:
            f_d += e.wrench(inputs, force_theta[name])[0]
        if kt_error is not None:
            f_kt, tau_kt = kt_effect.wrench(inputs, kt_error[None, :])
            f_d, tau_d = f_d + f_kt, tau_d + tau_kt
        if mass_ratio is not None:  # v' = (f_thrust + f_ext) / (m + dm) - g written in the nominal model's form
            f_thrust = inputs.z_W * inputs.nominal_wrench()[0][:, None]
            f_d = mass_ratio[:, None] * (f_thrust + f_d) - f_thrust
        return rigid_body_derivative(x, spin, vehicle, f_d, tau_d)

    states = np.zeros((n, n_veh, 13))
    commands = np.zeros((n, n_veh, 4))
    rotors = np.zeros((n, n_veh, 4))
    accel = np.zeros((n, n_veh, 3))
    sent = np.zeros((n, n_veh, 4))
    for k in range(n):
        states[k] = x
        integ = np.clip(integ + (p_ref[:, k] - x[:, 0:3]) * dt, -2.0, 2.0)
        sent[k] = geometric_control(x, p_ref[:, k], v_ref[:, k], a_ref[:, k], vehicle, EFFECT_GAINS, integ)
        # the command reaches the rotors after the link's latency
        cmd = sent[np.maximum(k - delay_steps, 0), np.arange(n_veh)]
        # rotors ramp over the step to the command (through the lag where there is one)
        target = actual + alpha * (cmd - actual) if alpha is not None else cmd
        mid = 0.5 * (actual + target)
        commands[k], rotors[k] = sent[k], actual
        k1 = derivative(x, actual, t[k], gust)
        accel[k] = k1[:, 3:6]
        k2 = derivative(x + 0.5 * dt * k1, mid, t[k] + 0.5 * dt, gust)
        k3 = derivative(x + 0.5 * dt * k2, mid, t[k] + 0.5 * dt, gust)
        k4 = derivative(x + dt * k3, target, t[k] + dt, gust)
        x = x + (dt / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)
        x[:, 6:10] = quat_normalize(x[:, 6:10])
        actual = target
        gust = gust * gust_decay + gust_kicks[:, k]

    # the commanded collective thrust, normalized by the vehicle's maximum (as a rate-and-thrust setpoint)
    cmd_thrust = vehicle.k_t_n_per_krpm2 * np.sum(commands**2, axis=-1) / vehicle.max_collective_thrust_n
    flights = []
    for s_idx, (seed, rng, truth) in enumerate(zip(seeds, rngs, truths, strict=True)):
        pair = slice(2 * s_idx, 2 * s_idx + 2)
        table = _table(t, states[:, pair], rotors[:, pair], accel[:, pair], vehicle, rng, opts, cmd_thrust[:, pair])
        flights.append(GeneratedFlight(case=case, seed=seed, table=table, truth=truth))
    return flights


def _table(
    t: np.ndarray,
    states: np.ndarray,
    rotors: np.ndarray,
    accel: np.ndarray,
    vehicle: Vehicle,
    rng: np.random.Generator,
    opts: GeneratorOptions,
    cmd_thrust: np.ndarray,
) -> pd.DataFrame:
    frames = []
    g = vehicle.gravity_mps2
    for i, name in enumerate(("a", "b")):
        s = states[:, i]
        n = len(t)
        q = s[:, 6:10]
        axis = rng.normal(size=(n, 3))
        angle = opts.attitude_noise_rad * np.linalg.norm(axis, axis=-1)
        q_noise = quat_from_axis_angle(axis / np.linalg.norm(axis, axis=-1, keepdims=True), angle)
        q_meas = quat_normalize(quat_multiply(q, q_noise))
        specific_W = accel[:, i] + np.array([0.0, 0.0, g])
        specific_B = quat_rotate(np.concatenate([q[:, :1], -q[:, 1:]], axis=-1), specific_W)
        cols: dict[str, Any] = {
            "vehicle": name,
            "segment": "flight",
            "t_s": t + (opts.clock_offset_s if name == "b" else 0.0),
        }
        noisy = {
            T.POSITION: s[:, 0:3] + rng.normal(0, opts.position_noise_m, (n, 3)),
            T.VELOCITY: s[:, 3:6] + rng.normal(0, opts.velocity_noise_mps, (n, 3)),
            T.QUATERNION: q_meas,
            T.BODY_RATE: s[:, 10:13] + rng.normal(0, opts.gyro_noise_radps, (n, 3)),
            T.SPECIFIC_FORCE: specific_B + rng.normal(0, opts.imu_noise_mps2, (n, 3)),
        }
        if opts.esc_telemetry:
            noisy[T.ROTOR_SPEED] = rotors[:, i] + rng.normal(0, opts.rotor_noise_krpm, (n, 4))
        for names, values in noisy.items():
            for j, c in enumerate(names):
                cols[c] = values[:, j]
        cols["vbat_v"] = 16.4 - 0.02 * t + rng.normal(0, 0.01, n)
        cols[T.SETPOINT[0]] = cmd_thrust[:, i]
        df = pd.DataFrame(cols)
        if opts.gap_s is not None and name == "a":
            df = df[(df.t_s < opts.gap_s[0]) | (df.t_s >= opts.gap_s[1])]
        frames.append(df)
    table = pd.concat(frames, ignore_index=True)
    order = [c for c in T.FLIGHT_COLUMNS if c in table.columns]
    return table[order]


def write_flight(folder: str | Path, flight: GeneratedFlight, truth_path: str | Path | None = None) -> Path:
    """Write the flight table as ``ndp ingest`` does (parquet + manifest), atomically; truth only where asked."""
    folder = Path(folder)
    with atomic_path(folder) as tmp:
        tmp.mkdir()
        flight.table.to_parquet(tmp / FLIGHT_TABLE_NAME, index=False)
        manifest = make_manifest(
            "ingest",
            T.FLIGHT_TABLE_SCHEMA_VERSION,
            parameters={"source": "benchmarks.scripted.flights", "seed": flight.seed},
            tables={"flights": FLIGHT_TABLE_NAME},
        )
        write_json_atomic(tmp / "manifest.json", manifest)
    if truth_path is not None:
        write_json_atomic(truth_path, {"case": flight.case, "seed": flight.seed, "truth": flight.truth})
    return folder
