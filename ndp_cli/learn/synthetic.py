"""Synthetic label tables from a known downwash-like field, for tests, benchmarks and demos.

The field has the form of the authors' simulator: for a neighbour ``dz`` above
the ego (``dz = pz_neighbour - pz_ego`` > 0) at horizontal distance ``r``,

    f_z = -4000 (r_p / (4 dz))^2 exp(-0.5 (r / (0.65 dz - 0.10))^2)    [N]

with ``r_p = 0.0775`` m, plus a small outward horizontal push on the ego. Near
``dz = 0`` the closed form is singular; ``dz`` is clipped below at
``DZ_CLIP_M`` and the force ramps smoothly to zero over ``0 < dz < DZ_CLIP_M``.
The ego feels nothing from a neighbour below it. Relative velocity does not
enter the field. This field is the generator's own; it is not the SITL's.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pandas as pd

from ndp_cli.artifacts import atomic_path, make_manifest, write_json_atomic
from ndp_cli.tables import LABEL_COLUMNS, LABEL_FEATURES, LABEL_TABLE_SCHEMA_VERSION, LABEL_TARGETS

ROTOR_RADIUS_M = 0.0775
DZ_CLIP_M = 0.25
LATERAL_GAIN = 0.2  # outward push magnitude as a fraction of |f_z| at one wake width


def downwash_force_n(rel_position_m: np.ndarray) -> np.ndarray:
    """Force (N, world ENU) on the ego from a neighbour at ``rel_position_m`` (neighbour - ego, (..., 3))."""
    d = np.asarray(rel_position_m, dtype=float)
    dx, dy, dz = d[..., 0], d[..., 1], d[..., 2]
    dz_c = np.maximum(dz, DZ_CLIP_M)
    width = 0.65 * dz_c - 0.10
    r2 = dx * dx + dy * dy
    ramp = np.clip(dz / DZ_CLIP_M, 0.0, 1.0)
    ramp = ramp * ramp * (3.0 - 2.0 * ramp)  # smoothstep: zero force for a neighbour below
    fz = -4000.0 * (ROTOR_RADIUS_M / (4.0 * dz_c)) ** 2 * np.exp(-0.5 * r2 / width**2) * ramp
    # The ego sits at -d from the neighbour: push it outward, along -d_xy.
    fx = LATERAL_GAIN * np.abs(fz) * (-dx) / width
    fy = LATERAL_GAIN * np.abs(fz) * (-dy) / width
    return np.stack([fx, fy, fz], axis=-1)


@dataclasses.dataclass(frozen=True)
class SyntheticOptions:
    """Straight crossing passes of the neighbour over the ego, sampled at ``rate_hz``.

    Each pass crosses the XY disk of radius ``half_length_m`` at a random heading
    and offset, at a height drawn from ``dz_bands_m`` (m above the ego), at a
    speed in ``speed_mps``. Every pass gives both ordered pairs: the lower
    vehicle as ego (feels the field) and the upper one as ego (feels nothing).
    Every ``test_every``-th pass is the test split.
    """

    n_passes: int = 60
    rate_hz: float = 30.0
    half_length_m: float = 0.8
    max_offset_m: float = 0.4
    speed_mps: tuple[float, float] = (0.3, 1.0)
    dz_bands_m: tuple[tuple[float, float], ...] = ((0.4, 1.6),)
    vertical_speed_mps: float = 0.1
    noise_n: float = 0.1
    test_every: int = 5
    seed: int = 0


def synthetic_labels(options: SyntheticOptions = SyntheticOptions()) -> pd.DataFrame:
    """A label table (columns of :data:`ndp_cli.tables.LABEL_COLUMNS`) from the known field."""
    rng = np.random.default_rng(options.seed)
    bands = np.asarray(options.dz_bands_m, dtype=float)
    widths = bands[:, 1] - bands[:, 0]
    frames = []
    t0 = 0.0
    for k in range(options.n_passes):
        band = bands[rng.choice(len(bands), p=widths / widths.sum())]
        dz0 = rng.uniform(band[0], band[1])
        heading = rng.uniform(0.0, 2.0 * np.pi)
        speed = rng.uniform(*options.speed_mps)
        offset = rng.uniform(-options.max_offset_m, options.max_offset_m)
        u = np.array([np.cos(heading), np.sin(heading)])
        n = np.array([-u[1], u[0]])
        duration = 2.0 * options.half_length_m / speed
        t = np.arange(0.0, duration, 1.0 / options.rate_hz)
        s = -options.half_length_m + speed * t
        xy = s[:, None] * u + offset * n
        vxy = np.broadcast_to(speed * u, xy.shape)
        amp = min(options.vertical_speed_mps / (2.0 * np.pi * 0.3), 0.5 * (band[1] - band[0]))
        dz = np.clip(dz0 + amp * np.sin(2.0 * np.pi * 0.3 * t), band[0], band[1])
        vz = amp * 2.0 * np.pi * 0.3 * np.cos(2.0 * np.pi * 0.3 * t)
        rel_p = np.column_stack([xy, dz])
        rel_v = np.column_stack([vxy, vz])
        split = "test" if (k % options.test_every) == options.test_every - 1 else "train"
        for ego, nbr, sign in ((1, 0, 1.0), (0, 1, -1.0)):
            p = sign * rel_p
            f = downwash_force_n(p) + rng.normal(0.0, options.noise_n, size=p.shape)
            frame = pd.DataFrame(np.column_stack([p, sign * rel_v, f]), columns=list(LABEL_FEATURES + LABEL_TARGETS))
            frame.insert(0, "t_s", t0 + t)
            frame.insert(1, "vehicle", ego)
            frame.insert(2, "neighbor", nbr)
            frame["split"] = split
            frames.append(frame)
        t0 += duration + 1.0
    table = pd.concat(frames, ignore_index=True)
    return table[list(LABEL_COLUMNS)]


def write_synthetic_labels(folder: str | Path, options: SyntheticOptions = SyntheticOptions()) -> Path:
    """Write ``labels.parquet`` and ``manifest.json`` into ``folder`` (atomically); return the folder."""
    folder = Path(folder)
    table = synthetic_labels(options)
    folder.mkdir(parents=True, exist_ok=True)
    with atomic_path(folder / "labels.parquet") as tmp:
        table.to_parquet(tmp, index=False)
    manifest = make_manifest(
        "label",
        LABEL_TABLE_SCHEMA_VERSION,
        parameters={"synthetic": dataclasses.asdict(options)},
        table="labels.parquet",
        rows=len(table),
    )
    write_json_atomic(folder / "manifest.json", manifest)
    return folder
