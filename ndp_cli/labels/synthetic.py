"""A two-vehicle flight with a known disturbance force, for testing and scoring the labels.

The nominal rigid-body model (:mod:`ndp_cli.model.dynamics`) is integrated with
RK4 at ``sim_rate_hz`` for an upper vehicle hovering and a lower one sweeping
back and forth beneath it. The lower vehicle is pushed down by a known
Gaussian "downwash" force of the relative position; the true rotors are
``k_t_bias`` stronger than the nominal vehicle says (a constant bias the
label's bias elimination must remove). Sensors as the issue states them:
odometry position sigma 1 mm, velocity sigma ``velocity_sigma_mps`` (body
FLU twist, as MAVROS publishes it), integer ESC rpm, IMU specific force with
vibration noise. The true applied disturbance is returned separately: it is
for scoring only.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ndp_cli.logs.streams import BatteryStream, EscStream, ImuStream, OdometryStream, VehicleStreams
from ndp_cli.model.dynamics import rigid_body_derivative, rk4_step, thrust_axis_world
from ndp_cli.model.frames import E_Z, quat_conjugate, quat_rotate, quat_to_rotmat
from ndp_cli.model.vehicle import Vehicle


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


def _references(t: float, o: SyntheticFlightOptions) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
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


def _control(x: np.ndarray, refs: tuple, vehicle: Vehicle) -> np.ndarray:
    """Geometric position/attitude controller: rotor speeds (2, 4) kRPM."""
    p_ref, v_ref, a_ref = refs
    p, v, q, w = x[:, 0:3], x[:, 3:6], x[:, 6:10], x[:, 10:13]
    m, g = vehicle.mass_kg, vehicle.gravity_mps2
    a_cmd = a_ref - 6.0 * (p - p_ref) - 4.0 * (v - v_ref) + g * E_Z
    f_c = m * np.sum(a_cmd * thrust_axis_world(q), axis=1)
    z_des = a_cmd / np.linalg.norm(a_cmd, axis=1, keepdims=True)
    y_des = np.cross(z_des, np.array([1.0, 0.0, 0.0]))
    y_des /= np.linalg.norm(y_des, axis=1, keepdims=True)
    x_des = np.cross(y_des, z_des)
    R_des = np.stack([x_des, y_des, z_des], axis=2)
    R = quat_to_rotmat(q)
    E = np.einsum("nji,njk->nik", R_des, R) - np.einsum("nji,njk->nik", R, R_des)
    e_R = 0.5 * np.stack([E[:, 2, 1], E[:, 0, 2], E[:, 1, 0]], axis=1)
    tau = -np.array([0.8, 1.1, 0.6]) * e_R - np.array([0.12, 0.16, 0.12]) * w
    wrench = np.concatenate([f_c[:, None], tau], axis=1)
    speeds = vehicle.rotor_speeds_from_wrench(wrench)
    return np.clip(speeds, vehicle.rotor_speed_min_krpm, vehicle.rotor_speed_max_krpm)


def simulate_flight(vehicle: Vehicle, options: SyntheticFlightOptions = SyntheticFlightOptions()) -> SyntheticFlight:
    """Simulate, sample and add sensor noise; return the two vehicles' streams and the truth."""
    o = options
    rng = np.random.default_rng(o.seed)
    true_vehicle = vehicle.replace(k_t_n_per_krpm2=vehicle.k_t_n_per_krpm2 * (1 + o.k_t_bias))
    dt = 1.0 / o.sim_rate_hz
    every = int(round(o.sim_rate_hz / o.log_rate_hz))
    n_steps = int(round(o.duration_s * o.sim_rate_hz))
    p0, _, _ = _references(0.0, o)
    x = np.zeros((2, 13))
    x[:, 0:3] = p0
    x[:, 6] = 1.0
    log: dict[str, list] = {k: [] for k in ("t", "x", "rotor", "f_d", "xdot")}

    def deriv(xs: np.ndarray, rotor: np.ndarray, f_d: np.ndarray) -> np.ndarray:
        return rigid_body_derivative(xs, rotor, true_vehicle, f_d)  # both vehicles at once

    for k in range(n_steps + 1):
        t = k * dt
        refs = _references(t, o)
        rotor = _control(x, refs, vehicle)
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
