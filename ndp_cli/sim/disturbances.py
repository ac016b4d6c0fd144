"""The SITL's hidden disturbances: downwash, rotor drag, ground effect, wind.

Rotor drag and ground effect come in two forms each (the centre of mass's, or every rotor's:
:mod:`ndp_cli.sim.rotor_aero`), gusts in two spectra (first-order, or Dryden's: :mod:`ndp_cli.sim.gusts`).

This is scoring truth. Nothing that estimates, controls, labels or diagnoses
may import it; it reaches the outside only through the physics and through the
truth file the world writes beside the logs.

World ENU, body FLU, forces in N on the body's centre of mass (world frame),
torques in N m (body frame).

Downwash of every upper vehicle on every lower one: the field of the scenario's shape
(``[disturbances.downwash] shape``, one module each in :mod:`ndp_cli.sim.air`; the default is the
formula of :mod:`ndp_cli.sim.air.formula`), evaluated at each rotor of the lower vehicle (a quarter
each, which gives the torque) from the upper vehicle's state now and as it was (the wake takes time to
descend), modulated by band-limited zero-mean turbulence. A scenario may scale the field
(``downwash_scale``) or make a model bundle's network the field (``downwash_bundle``, ``ndp train``'s
format: a field learned elsewhere, e.g. from real flights; :mod:`ndp_cli.sim.air.bundle`).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ndp_cli.model.bundle import load_field_bundle
from ndp_cli.model.frames import quat_to_rotmat
from ndp_cli.model.vehicle import Vehicle
from ndp_cli.sim import rotor_aero
from ndp_cli.sim.air import SHAPES, AirContext, Pairs, Source
from ndp_cli.sim.air.base import AIR_DENSITY_KGPM3
from ndp_cli.sim.air.base import smooth_cutoff as _smooth_cutoff
from ndp_cli.sim.air.formula import mean_force as downwash_mean_force  # noqa: F401 (the formula, re-exported)
from ndp_cli.sim.gusts import DrydenGusts
from ndp_cli.sim.scenario import DisturbanceOptions

COMPONENTS = ("downwash", "rotor_drag", "ground_effect", "wind")
MAX_WAKE_AGE_S = 2.0  # the longest a wake may take to reach a vehicle below (the history kept)


_YZX = [1, 2, 0]  # a cross product's components as two products of permuted vectors:
_ZXY = [2, 0, 1]  # (a x b) = a[YZX] b[ZXY] - a[ZXY] b[YZX], each component the same products in the same order


@dataclasses.dataclass
class DisturbanceSample:
    """Forces (world, N) and torques (body, N m) per vehicle, shape (n, 3) each, by component."""

    force_W_n: dict[str, np.ndarray]
    torque_B_nm: dict[str, np.ndarray]

    @property
    def total_force_W_n(self) -> np.ndarray:
        return sum(self.force_W_n.values())

    @property
    def total_torque_B_nm(self) -> np.ndarray:
        return sum(self.torque_B_nm.values())


class _LowPassNoise:
    """Unit-variance first-order low-pass (Ornstein-Uhlenbeck) noise, sampled every ``dt_s``."""

    def __init__(self, rng: np.random.Generator, shape: tuple[int, ...], bandwidth_hz: float, dt_s: float):
        self._rng = rng
        self._a = float(np.exp(-2.0 * np.pi * bandwidth_hz * dt_s))
        self._b = float(np.sqrt(1.0 - self._a**2))
        self.value = rng.standard_normal(shape)

    def step(self) -> np.ndarray:
        self.value = self._a * self.value + self._b * self._rng.standard_normal(self.value.shape)
        return self.value


class DisturbanceField:
    """Stateful disturbance generator for ``n`` vehicles, updated once per frame of ``dt_s``."""

    def __init__(self, options: DisturbanceOptions, vehicle: Vehicle, n: int, dt_s: float, seed: int,
                 downwash_scale: float = 1.0, downwash_bundle=None):
        self.options = options
        self.downwash_scale = float(downwash_scale)
        self.bundle = load_field_bundle(downwash_bundle) if downwash_bundle is not None else None
        self.vehicle = vehicle
        self.n = n
        self.dt_s = dt_s
        rng = np.random.default_rng([seed, 7])
        dw = options.downwash
        self.shape = SHAPES["bundle" if self.bundle is not None else dw.shape]
        self._air = AirContext(dw, vehicle.weight_n, options.ground_effect.rotor_radius_m, self.bundle)
        self._turb = _LowPassNoise(rng, (n, n, 3), dw.turbulence_bandwidth_hz, dt_s)
        wind = options.wind
        self._gust = _LowPassNoise(rng, (3,), 1.0 / (2 * np.pi * max(wind.gust_time_constant_s, 1e-3)), dt_s)
        # Dryden gusts draw from a generator of their own (the others' draws stay as they are)
        self._dryden = (DrydenGusts(np.random.default_rng([seed, 9]), wind.gust_sigma_mps, wind.turbulence_length_m,
                                    wind.vertical_turbulence_length_m, wind.mean_mps, dt_s)
                        if wind.enabled and wind.gust_spectrum == "dryden" else None)
        # a shape's own turbulence draws from a generator of its own (the others' draws stay as they are)
        self._shape_noise = (_LowPassNoise(np.random.default_rng([seed, 8]), (n, n), dw.turbulence_bandwidth_hz, dt_s)
                             if self.shape.sample is not None else None)
        self._hist_len = int(np.ceil(MAX_WAKE_AGE_S / dt_s)) + 2
        # each frame's sources side by side: position (0:3), velocity (3:6), thrust axis (6:9), thrust ratio (9)
        self._hist = np.zeros((self._hist_len, n, 10))
        self._hist_count = 0
        self._hist_head = -1
        self._rotor_B = vehicle.rotor_positions_m  # (4, 3)
        self._rotor_B_yzx = np.ascontiguousarray(self._rotor_B[:, _YZX])[None]
        self._rotor_B_zxy = np.ascontiguousarray(self._rotor_B[:, _ZXY])[None]

    def _push_history(self, p: np.ndarray, v: np.ndarray, R: np.ndarray, thrust_ratio: np.ndarray) -> None:
        self._hist_head = h = (self._hist_head + 1) % self._hist_len
        row = self._hist[h]
        row[:, 0:3] = p
        row[:, 3:6] = v
        row[:, 6:9] = R[:, :, 2]
        row[:, 9] = thrust_ratio
        self._hist_count = min(self._hist_count + 1, self._hist_len)

    def _downwash(self, p_W_m: np.ndarray, v_W_mps: np.ndarray, R: np.ndarray, thrust_ratio: np.ndarray,
                  turb: np.ndarray, shape_noise: np.ndarray | None, force_out: np.ndarray,
                  torque_out: np.ndarray) -> None:
        """Sum, for every vehicle j, the downwash of every vehicle i above it (in range) into the outputs.

        Every (source i, vehicle j) pair in range at once: the pairs in j-major, i-minor order, each one's
        force added to vehicle j in that order.
        """
        found = self._pair_forces(p_W_m, v_W_mps, R, thrust_ratio, shape_noise)
        if found is None:
            return
        j, i, f_rot = found
        dw = self.options.downwash
        f_mean = f_rot[:, 0] + f_rot[:, 1] + f_rot[:, 2] + f_rot[:, 3]  # (P, 3), the rotors in order
        t = turb[j, i]  # (P, 3)
        mod_z = 1.0 + dw.turbulence_fraction * t[:, 2]
        buffet = dw.turbulence_fraction * 3.0 * dw.lateral_fraction * np.abs(f_mean[:, 2])
        f_rot_B = (f_rot * mod_z[:, None, None]) @ R[j]  # rows: R^T f
        tau = self._rotor_B_yzx * f_rot_B[..., _ZXY] - self._rotor_B_zxy * f_rot_B[..., _YZX]  # rotor_B x f_rot_B
        tau_sum = tau[:, 0] + tau[:, 1] + tau[:, 2] + tau[:, 3]
        inc = np.empty((len(j), 3))
        inc[:, 0:2] = f_mean[:, 0:2] + buffet[:, None] * t[:, 0:2]
        inc[:, 2] = f_mean[:, 2] * mod_z
        np.add.at(force_out, j, inc)  # in pair order, as the forces of several sources add up on one vehicle
        np.add.at(torque_out, j, tau_sum)

    def _pair_forces(self, p_W_m: np.ndarray, v_W_mps: np.ndarray, R: np.ndarray, thrust_ratio: np.ndarray,
                     shape_noise: np.ndarray | None) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """The pairs in range, lower j and upper i (row-major: j-major, i-minor), and the shape's mean force on
        each rotor of each lower vehicle (P, 4, 3), scaled; None when no pair is in range."""
        dw = self.options.downwash
        reach_h = dw.max_horizontal_m + 2.0 * self.vehicle.arm_length_m
        dz_all = p_W_m[None, :, 2] - p_W_m[:, None, 2]  # [j, i]: height of i above j
        dxy_all = p_W_m[:, None, :2] - p_W_m[None, :, :2]  # [j, i]: j - i horizontally
        near = (dz_all > 0.0) & (dz_all <= dw.max_vertical_m + 0.5) & (
            dxy_all[..., 0] * dxy_all[..., 0] + dxy_all[..., 1] * dxy_all[..., 1] <= (reach_h + 0.5) ** 2)
        np.fill_diagonal(near, False)
        j, i = np.nonzero(near)
        if len(j) == 0:
            return None
        rotors_W = p_W_m[j][:, None, :] + self._rotor_B @ R[j].transpose(0, 2, 1)  # (P, 4, 3)
        pairs = Pairs(rotors_W, p_W_m[j], v_W_mps[j], Source(p_W_m[i], v_W_mps[i], R[i][:, :, 2], thrust_ratio[i]),
                      lambda delay_s: self._delayed_sources(i, delay_s / self.dt_s))
        if shape_noise is not None:
            f_rot = self.shape.sample(pairs, self._air, shape_noise[j, i])
        else:
            f_rot = self.shape.rotor_forces(pairs, self._air)
        if self.downwash_scale != 1.0:
            f_rot = self.downwash_scale * f_rot
        return j, i, f_rot

    def _delayed_sources(self, i: np.ndarray, delay_frames: np.ndarray) -> Source:
        """Vehicles ``i`` as they were ``delay_frames`` ago (linear interpolation; the thrust axis renormalised)."""
        d = np.minimum(np.maximum(delay_frames, 0.0), self._hist_count - 1)
        k0 = d.astype(np.intp)
        k1 = np.minimum(k0 + 1, self._hist_count - 1)
        w = d - k0
        i0 = (self._hist_head - k0) % self._hist_len
        i1 = (self._hist_head - k1) % self._hist_len
        past = (1 - w)[:, None] * self._hist[i0, i] + w[:, None] * self._hist[i1, i]
        axis = past[:, 6:9]
        axis /= np.maximum(np.sqrt(np.add.reduce(axis * axis, axis=-1, keepdims=True)), 1e-9)  # linalg.norm's sum
        return Source(past[:, 0:3], past[:, 3:6], axis, past[:, 9])

    def evaluate(
        self, p_W_m: np.ndarray, v_W_mps: np.ndarray, R_WB: np.ndarray, rotor_speed_krpm: np.ndarray,
        omega_B_radps: np.ndarray | None = None,
    ) -> DisturbanceSample:
        """Disturbances for the current frame given each vehicle's true state, shape (n, ...).

        ``R_WB`` (n, 3, 3): attitudes as rotation matrices body -> world (or quaternions, shape (n, 4));
        ``omega_B_radps`` (n, 3) the body rates (the per-rotor drag's hub velocities; None: at rest).
        """
        o, veh, n = self.options, self.vehicle, self.n
        R = R_WB if R_WB.shape[-1] == 3 else quat_to_rotmat(R_WB)
        thrust_n = veh.k_t_n_per_krpm2 * np.add.reduce(rotor_speed_krpm**2, axis=-1)
        thrust_ratio = thrust_n / veh.weight_n
        self._push_history(p_W_m, v_W_mps, R, thrust_ratio)
        zeros = np.zeros((n, 3))
        forces = {c: zeros.copy() for c in COMPONENTS}
        torques = {c: zeros.copy() for c in COMPONENTS}
        turb = self._turb.step()
        gust = self._gust.step()
        shape_noise = self._shape_noise.step() if self._shape_noise is not None else None

        if o.downwash.enabled and n > 1:
            self._downwash(p_W_m, v_W_mps, R, thrust_ratio, turb, shape_noise, forces["downwash"],
                           torques["downwash"])

        wind_W = np.zeros(3)
        if o.wind.enabled:
            wind_W = np.asarray(o.wind.mean_mps) + (self._dryden.step() if self._dryden is not None
                                                    else o.wind.gust_sigma_mps * gust)
        v_rel = v_W_mps - wind_W[None, :]

        if o.rotor_drag.enabled and o.rotor_drag.form == "per_rotor":
            omega = np.zeros((n, 3)) if omega_B_radps is None else np.asarray(omega_B_radps, dtype=float)
            forces["rotor_drag"], torques["rotor_drag"] = rotor_aero.per_rotor_drag(
                v_rel, R, omega, rotor_speed_krpm, veh, o.rotor_drag.horizontal_n_per_mps,
                o.rotor_drag.vertical_n_per_mps)
        elif o.rotor_drag.enabled:
            rd = o.rotor_drag
            mean_krpm = np.add.reduce(rotor_speed_krpm, axis=-1) / rotor_speed_krpm.shape[-1]  # np.mean's arithmetic
            speed_ratio = mean_krpm / veh.hover_rotor_speed_krpm
            v_B = np.einsum("jba,jb->ja", R, v_rel)
            coeff = np.array([rd.horizontal_n_per_mps, rd.horizontal_n_per_mps, rd.vertical_n_per_mps])
            f_B = -coeff[None, :] * v_B * speed_ratio[:, None]
            forces["rotor_drag"] = np.einsum("jab,jb->ja", R, f_B)

        if o.ground_effect.enabled and o.ground_effect.form == "image_rotors":
            ge = o.ground_effect
            h = p_W_m[:, 2] + ge.rotor_height_m
            fade = _smooth_cutoff(h, 0.8 * ge.max_height_m, ge.max_height_m)
            forces["ground_effect"], torques["ground_effect"] = rotor_aero.image_rotor_ground_effect(
                p_W_m, R, rotor_speed_krpm, veh, ge.rotor_radius_m, ge.rotor_height_m, ge.body_lift_factor, fade)
        elif o.ground_effect.enabled:
            ge = o.ground_effect
            h = np.maximum(p_W_m[:, 2] + ge.rotor_height_m, ge.rotor_radius_m)
            ratio = 1.0 / (1.0 - (ge.rotor_radius_m / (4.0 * h)) ** 2)
            excess = (ratio - 1.0) * _smooth_cutoff(h, 0.8 * ge.max_height_m, ge.max_height_m)
            forces["ground_effect"] = (excess * thrust_n)[:, None] * R[:, :, 2]

        if o.wind.enabled:
            speed = np.linalg.norm(v_rel, axis=-1, keepdims=True)
            forces["wind"] = -0.5 * AIR_DENSITY_KGPM3 * o.wind.frame_drag_area_m2 * speed * v_rel

        return DisturbanceSample(forces, torques)
