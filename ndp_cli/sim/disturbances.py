"""The SITL's hidden disturbances: downwash, rotor drag, ground effect, wind.

This is scoring truth. Nothing that estimates, controls, labels or diagnoses
may import it; it reaches the outside only through the physics and through the
truth file the world writes beside the logs.

World ENU, body FLU, forces in N on the body's centre of mass (world frame),
torques in N m (body frame).

Downwash of an upper vehicle on a lower one, ``dz`` = height of the upper
vehicle's (delayed) position above the lower rotor, ``r`` = horizontal offset::

    peak(dz) = c * W_lower * s_upper * (0.5^2 + d0^2) / (dz^2 + d0^2) * onset(dz) * taper(dz)
    f_z      = -peak(dz) * exp(-r^2 / (2 sigma(dz)^2)) * taper_r(r),  sigma = sqrt(w0^2 + (k dz)^2)
    f_xy     = lateral * peak * exp(...) * r_vec / sigma             (outward from the jet axis)

``c`` is the peak fraction at dz = 0.5 m, ``s_upper`` the upper vehicle's
thrust over its hover thrust, ``d0`` a core that removes the 1/dz^2
singularity, ``onset(dz) = 1 - exp(-(dz/h0)^2)`` makes the field vanish
continuously at and above the upper vehicle. The field is evaluated at each
rotor of the lower vehicle (a quarter each), which gives the torque. The
source is the upper vehicle as it was ``dz / v_i`` ago (advection at the
induced velocity); the result is modulated by band-limited turbulence.

A scenario may scale the field (``downwash_scale``) or replace the formula by a
model bundle's network (``downwash_bundle``, ``ndp train``'s format: a field
learned elsewhere, e.g. from real flights): at each rotor of the lower vehicle a
quarter of ``net([p_upper - p_rotor, v_upper - v_lower])`` (now, not delayed:
a learned field holds its lag in its velocity dependence), faded out by the same
smooth cutoffs at ``max_horizontal_m`` and ``max_vertical_m``, with the same
turbulence.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ndp_cli.errors import ArtifactError
from ndp_cli.model.frames import quat_to_rotmat
from ndp_cli.model.vehicle import Vehicle
from ndp_cli.sim.scenario import DisturbanceOptions, DownwashOptions

AIR_DENSITY_KGPM3 = 1.225
COMPONENTS = ("downwash", "rotor_drag", "ground_effect", "wind")


def _smooth_cutoff(x: np.ndarray, start: float, stop: float) -> np.ndarray:
    """1 below ``start``, 0 above ``stop``, C1-smooth in between."""
    s = np.minimum(np.maximum((x - start) / max(stop - start, 1e-9), 0.0), 1.0)
    return 1.0 - s * s * (3.0 - 2.0 * s)


def downwash_mean_force(
    rel_W_m: np.ndarray, thrust_ratio: np.ndarray, lower_weight_n: float, opts: DownwashOptions
) -> np.ndarray:
    """Mean downwash force (N, world) at points ``rel_W_m`` = point - source, shape (..., 3).

    Zero at and above the source; bounded for every separation.
    """
    rel = np.asarray(rel_W_m, dtype=float)
    dz = np.maximum(-rel[..., 2], 0.0)
    r_vec = rel[..., :2]
    r = np.sqrt(np.sum(r_vec * r_vec, axis=-1))
    core2 = opts.core_m**2
    peak = (
        opts.peak_fraction_at_half_m
        * lower_weight_n
        * np.asarray(thrust_ratio, dtype=float)
        * (0.25 + core2)
        / (dz * dz + core2)
        * (1.0 - np.exp(-((dz / opts.onset_m) ** 2)))
        * _smooth_cutoff(dz, 0.8 * opts.max_vertical_m, opts.max_vertical_m)
    )
    sigma = np.sqrt(opts.width_base_m**2 + (opts.width_growth * dz) ** 2)
    radial = np.exp(-0.5 * (r / sigma) ** 2) * _smooth_cutoff(r, 0.8 * opts.max_horizontal_m, opts.max_horizontal_m)
    mag = peak * radial
    out = np.empty(rel.shape)
    out[..., :2] = (opts.lateral_fraction * mag / sigma)[..., None] * r_vec
    out[..., 2] = -mag
    return out


def load_field_bundle(path):
    """A model bundle usable as the true downwash field (features neighbour - ego position and velocity, world
    ENU -> force on the ego, N); raises an :class:`~ndp_cli.errors.NdpError` naming the file and field."""
    from ndp_cli.learn.bundle import load_bundle
    from ndp_cli.tables import LABEL_FEATURES, LABEL_TARGETS

    bundle = load_bundle(path)
    inputs = [d.get("name") for d in bundle.meta.get("inputs", [])] or list(LABEL_FEATURES)
    outputs = [d.get("name") for d in bundle.meta.get("outputs", [])] or list(LABEL_TARGETS)
    if list(inputs) != list(LABEL_FEATURES) or list(outputs) != list(LABEL_TARGETS):
        raise ArtifactError(f"inputs {inputs} and outputs {outputs}; expected {list(LABEL_FEATURES)} -> "
                            f"{list(LABEL_TARGETS)}", path=path, field="inputs")
    return bundle


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    out[..., 0] = a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1]
    out[..., 1] = a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2]
    out[..., 2] = a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]
    return out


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
        self._turb = _LowPassNoise(rng, (n, n, 3), dw.turbulence_bandwidth_hz, dt_s)
        wind = options.wind
        self._gust = _LowPassNoise(rng, (3,), 1.0 / (2 * np.pi * max(wind.gust_time_constant_s, 1e-3)), dt_s)
        max_delay_s = 1.0
        self._hist_len = int(np.ceil(max_delay_s / dt_s)) + 2
        self._hist_p = np.zeros((self._hist_len, n, 3))
        self._hist_s = np.zeros((self._hist_len, n))
        self._hist_count = 0
        self._hist_head = -1
        self._rotor_B = vehicle.rotor_positions_m  # (4, 3)

    def _push_history(self, p: np.ndarray, thrust_ratio: np.ndarray) -> None:
        self._hist_head = (self._hist_head + 1) % self._hist_len
        self._hist_p[self._hist_head] = p
        self._hist_s[self._hist_head] = thrust_ratio
        self._hist_count = min(self._hist_count + 1, self._hist_len)

    def _downwash(self, p_W_m: np.ndarray, v_W_mps: np.ndarray, R: np.ndarray, thrust_ratio: np.ndarray,
                  turb: np.ndarray, force_out: np.ndarray, torque_out: np.ndarray) -> None:
        """Sum, for every vehicle j, the downwash of every vehicle i above it (in range) into the outputs.

        Every (source i, vehicle j) pair in range at once: the pairs in j-major, i-minor order, each one's
        force added to vehicle j in that order.
        """
        dw = self.options.downwash
        reach_h = dw.max_horizontal_m + 2.0 * self.vehicle.arm_length_m
        dz_all = p_W_m[None, :, 2] - p_W_m[:, None, 2]  # [j, i]: height of i above j
        dxy_all = p_W_m[:, None, :2] - p_W_m[None, :, :2]  # [j, i]: j - i horizontally
        near = (dz_all > 0.0) & (dz_all <= dw.max_vertical_m + 0.5) & (
            dxy_all[..., 0] * dxy_all[..., 0] + dxy_all[..., 1] * dxy_all[..., 1] <= (reach_h + 0.5) ** 2)
        np.fill_diagonal(near, False)
        j, i = np.nonzero(near)  # row-major: j-major, i-minor
        if len(j) == 0:
            return
        rotors_W = p_W_m[j][:, None, :] + self._rotor_B @ R[j].transpose(0, 2, 1)  # (P, 4, 3)
        if self.bundle is not None:
            rel = (p_W_m[i][:, None, :] - rotors_W).reshape(-1, 3)
            rel_v = np.repeat(v_W_mps[i] - v_W_mps[j], 4, axis=0)
            f_rot = 0.25 * self._bundle_force(rel, rel_v, dw).reshape(len(j), 4, 3)
        else:
            v_ind = dw.induced_velocity_mps * np.sqrt(np.maximum(thrust_ratio[i], 1e-3))
            src_p, src_s = self._delayed_sources(i, dz_all[j, i] / v_ind / self.dt_s)
            f_rot = 0.25 * downwash_mean_force(rotors_W - src_p[:, None, :], src_s[:, None], self.vehicle.weight_n,
                                               dw)
        if self.downwash_scale != 1.0:
            f_rot = self.downwash_scale * f_rot
        f_mean = f_rot[:, 0] + f_rot[:, 1] + f_rot[:, 2] + f_rot[:, 3]  # (P, 3), the rotors in order
        t = turb[j, i]  # (P, 3)
        mod_z = 1.0 + dw.turbulence_fraction * t[:, 2]
        buffet = dw.turbulence_fraction * 3.0 * dw.lateral_fraction * np.abs(f_mean[:, 2])
        f_rot_B = (f_rot * mod_z[:, None, None]) @ R[j]  # rows: R^T f
        tau = _cross(self._rotor_B[None], f_rot_B)
        tau_sum = tau[:, 0] + tau[:, 1] + tau[:, 2] + tau[:, 3]
        inc = np.column_stack([f_mean[:, 0] + buffet * t[:, 0], f_mean[:, 1] + buffet * t[:, 1], f_mean[:, 2] * mod_z])
        np.add.at(force_out, j, inc)  # in pair order, as the forces of several sources add up on one vehicle
        np.add.at(torque_out, j, tau_sum)

    def _delayed_sources(self, i: np.ndarray, delay_frames: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Vehicles ``i``' positions (P, 3) and thrust ratios (P,) ``delay_frames`` ago (linear interpolation)."""
        d = np.minimum(np.maximum(delay_frames, 0.0), self._hist_count - 1)
        k0 = d.astype(np.intp)
        k1 = np.minimum(k0 + 1, self._hist_count - 1)
        w = d - k0
        i0 = (self._hist_head - k0) % self._hist_len
        i1 = (self._hist_head - k1) % self._hist_len
        p = (1 - w)[:, None] * self._hist_p[i0, i] + w[:, None] * self._hist_p[i1, i]
        s = (1 - w) * self._hist_s[i0, i] + w * self._hist_s[i1, i]
        return p, s

    def _bundle_force(self, rel_W_m: np.ndarray, rel_v_W_mps: np.ndarray, dw: DownwashOptions) -> np.ndarray:
        """The bundle's force (4, 3) at points whose neighbour is ``rel_W_m`` (4, 3) away (neighbour - point),
        faded out towards the field's range."""
        x = np.empty((len(rel_W_m), 6))
        x[:, 0:3] = rel_W_m
        x[:, 3:6] = rel_v_W_mps
        f = self.bundle.predict(x)
        r = np.hypot(rel_W_m[:, 0], rel_W_m[:, 1])
        fade = (_smooth_cutoff(r, 0.8 * dw.max_horizontal_m, dw.max_horizontal_m)
                * _smooth_cutoff(rel_W_m[:, 2], 0.8 * dw.max_vertical_m, dw.max_vertical_m) * (rel_W_m[:, 2] > 0))
        return f * fade[:, None]

    def _delayed_source(self, i: int, delay_frames: float) -> tuple[np.ndarray, float]:
        """Vehicle i's position and thrust ratio ``delay_frames`` ago (linear interpolation)."""
        d = min(max(delay_frames, 0.0), self._hist_count - 1)
        k0 = int(d)
        k1 = min(k0 + 1, self._hist_count - 1)
        w = d - k0
        i0 = (self._hist_head - k0) % self._hist_len
        i1 = (self._hist_head - k1) % self._hist_len
        p = (1 - w) * self._hist_p[i0, i] + w * self._hist_p[i1, i]
        s = (1 - w) * self._hist_s[i0, i] + w * self._hist_s[i1, i]
        return p, float(s)

    def evaluate(
        self, p_W_m: np.ndarray, v_W_mps: np.ndarray, R_WB: np.ndarray, rotor_speed_krpm: np.ndarray
    ) -> DisturbanceSample:
        """Disturbances for the current frame given each vehicle's true state, shape (n, ...).

        ``R_WB`` (n, 3, 3): attitudes as rotation matrices body -> world (or quaternions, shape (n, 4)).
        """
        o, veh, n = self.options, self.vehicle, self.n
        R = R_WB if R_WB.shape[-1] == 3 else quat_to_rotmat(R_WB)
        thrust_n = veh.k_t_n_per_krpm2 * np.sum(rotor_speed_krpm**2, axis=-1)
        thrust_ratio = thrust_n / veh.weight_n
        self._push_history(p_W_m, thrust_ratio)
        zeros = np.zeros((n, 3))
        forces = {c: zeros.copy() for c in COMPONENTS}
        torques = {c: zeros.copy() for c in COMPONENTS}
        turb = self._turb.step()
        gust = self._gust.step()

        if o.downwash.enabled and n > 1:
            self._downwash(p_W_m, v_W_mps, R, thrust_ratio, turb, forces["downwash"], torques["downwash"])

        wind_W = np.zeros(3)
        if o.wind.enabled:
            wind_W = np.asarray(o.wind.mean_mps) + o.wind.gust_sigma_mps * gust
        v_rel = v_W_mps - wind_W[None, :]

        if o.rotor_drag.enabled:
            rd = o.rotor_drag
            speed_ratio = np.mean(rotor_speed_krpm, axis=-1) / veh.hover_rotor_speed_krpm
            v_B = np.einsum("jba,jb->ja", R, v_rel)
            coeff = np.array([rd.horizontal_n_per_mps, rd.horizontal_n_per_mps, rd.vertical_n_per_mps])
            f_B = -coeff[None, :] * v_B * speed_ratio[:, None]
            forces["rotor_drag"] = np.einsum("jab,jb->ja", R, f_B)

        if o.ground_effect.enabled:
            ge = o.ground_effect
            h = np.maximum(p_W_m[:, 2] + ge.rotor_height_m, ge.rotor_radius_m)
            ratio = 1.0 / (1.0 - (ge.rotor_radius_m / (4.0 * h)) ** 2)
            excess = (ratio - 1.0) * _smooth_cutoff(h, 0.8 * ge.max_height_m, ge.max_height_m)
            forces["ground_effect"] = (excess * thrust_n)[:, None] * R[:, :, 2]

        if o.wind.enabled:
            speed = np.linalg.norm(v_rel, axis=-1, keepdims=True)
            forces["wind"] = -0.5 * AIR_DENSITY_KGPM3 * o.wind.frame_drag_area_m2 * speed * v_rel

        return DisturbanceSample(forces, torques)
