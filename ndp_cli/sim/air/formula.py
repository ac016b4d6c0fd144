"""The SITL's built-in downwash formula (``shape = "formula"``, the default).

``dz`` = height of the upper vehicle's delayed position above a point, ``r`` = horizontal offset::

    peak(dz) = c * W_lower * s_upper * (0.5^2 + d0^2) / (dz^2 + d0^2) * onset(dz) * taper(dz)
    f_z      = -peak(dz) * exp(-r^2 / (2 sigma(dz)^2)) * taper_r(r),  sigma = sqrt(w0^2 + (k dz)^2)
    f_xy     = lateral * peak * exp(...) * r_vec / sigma             (outward from the jet axis)

``c`` (``peak_fraction_at_half_m``) is the peak fraction at dz = 0.5 m, set to the paper's measured
figures (a third of the weight and more at 0.5 m); ``s_upper`` the upper vehicle's thrust over its hover
thrust; ``d0`` (``core_m``) a core that removes the 1/dz^2 singularity; ``onset(dz) = 1 - exp(-(dz/h0)^2)``
makes the field vanish continuously at and above the upper vehicle. The source is the upper vehicle as it
was ``dz / v_i`` ago (advection at momentum theory's induced velocity, 9 m/s for Table I's vehicle at hover).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ndp_cli.sim.air.base import AirContext, Pairs, induced_velocity_mps, smooth_cutoff

NAME = "formula"


def peak_n(dz: np.ndarray, thrust_ratio: np.ndarray, lower_weight_n: float, opts: Any) -> np.ndarray:
    """The field on the jet axis (N, magnitude) ``dz`` below the source; 0 at and above it."""
    core2 = opts.core_m**2
    return (
        opts.peak_fraction_at_half_m
        * lower_weight_n
        * np.asarray(thrust_ratio, dtype=float)
        * (0.25 + core2)
        / (dz * dz + core2)
        * (1.0 - np.exp(-((dz / opts.onset_m) ** 2)))
        * smooth_cutoff(dz, 0.8 * opts.max_vertical_m, opts.max_vertical_m)
    )


def sigma_m(dz: np.ndarray, opts: Any) -> np.ndarray:
    """The Gaussian width of the field ``dz`` below the source (m)."""
    return np.sqrt(opts.width_base_m**2 + (opts.width_growth * dz) ** 2)


def radial_cutoff(r: np.ndarray, opts: Any) -> np.ndarray:
    return smooth_cutoff(r, 0.8 * opts.max_horizontal_m, opts.max_horizontal_m)


def mean_force(rel_W_m: np.ndarray, thrust_ratio: np.ndarray, lower_weight_n: float, opts: Any) -> np.ndarray:
    """Mean downwash force (N, world) at points ``rel_W_m`` = point - source, shape (..., 3).

    Zero at and above the source; bounded for every separation.
    """
    rel = np.asarray(rel_W_m, dtype=float)
    dz = np.maximum(-rel[..., 2], 0.0)
    r_vec = rel[..., :2]
    r = np.sqrt(np.add.reduce(r_vec * r_vec, axis=-1))  # np.sum's reduction, without its wrapper
    peak = peak_n(dz, thrust_ratio, lower_weight_n, opts)
    sigma = sigma_m(dz, opts)
    radial = np.exp(-0.5 * (r / sigma) ** 2) * radial_cutoff(r, opts)
    mag = peak * radial
    out = np.empty(rel.shape)
    out[..., :2] = (opts.lateral_fraction * mag / sigma)[..., None] * r_vec
    out[..., 2] = -mag
    return out


def delayed_source(pairs: Pairs, air: AirContext):
    """The upper vehicles ``dz / v_i`` ago (advection at the induced velocity)."""
    v_ind = induced_velocity_mps(air.downwash, pairs.upper.thrust_ratio)
    return pairs.past(pairs.height_m / v_ind)


def rotor_forces(pairs: Pairs, air: AirContext) -> np.ndarray:
    """Mean force (P, 4, 3) on each rotor of each lower vehicle (a quarter of the field there)."""
    src = delayed_source(pairs, air)
    return 0.25 * mean_force(pairs.rotors_W_m - src.p_W_m[:, None, :], src.thrust_ratio[:, None], air.weight_n,
                             air.downwash)
