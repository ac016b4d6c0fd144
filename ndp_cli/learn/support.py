"""Out-of-support check: the largest force a network predicts where no training data was.

The support is the bounding box of the training inputs, padded on every side: the position
features (neighbour - ego, m) by ``pad_fraction`` of their span or ``pad_arms`` arm lengths of
the vehicle, whichever is larger (a neighbour within an arm length of where it flew is not
"elsewhere"), the velocity features by ``pad_fraction`` of their span. The check evaluates a
regular grid of ``points_per_axis``^6 inputs over the box extended by ``reach_arms`` arm lengths
(positions) and ``reach_fraction`` of the span (velocities) and keeps the points outside the
padded box. It passes when the largest predicted |F| there is at most ``limit_ratio`` times the
larger of the largest |F| in the training targets and ``min_force_fraction`` of the vehicle's
weight: a downwash force only decays away from the vehicle, so a larger force outside the data
is an extrapolation artefact. Every length scales with the vehicle, every force with the data
(and the weight), so the check means the same for a 32 g vehicle as for the paper's 1.5 kg one;
the vehicle is the one the labels name (:func:`vehicle_scale`), else the paper's.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Callable
from pathlib import Path

import numpy as np

from ndp_cli.tables import LABEL_FEATURES

N_POSITION_FEATURES = 3  # the first three features are relative positions (m); the rest velocities (m/s)
# Beyond the relative features (the "air" inputs' own velocity) the grid has OWN_POINTS_PER_AXIS points per axis
N_RELATIVE_FEATURES = len(LABEL_FEATURES)
OWN_POINTS_PER_AXIS = 3  # 5^6 3^3 = 421875 points for the air inputs (evaluated in chunks)
CHUNK_ROWS = 65536


@dataclasses.dataclass(frozen=True)
class SupportOptions:
    pad_fraction: float = 0.1
    pad_arms: float = 1.0
    reach_arms: float = 8.0  # 1.1 m on the paper's vehicle
    reach_fraction: float = 1.0  # of the velocity features' span
    points_per_axis: int = 5
    limit_ratio: float = 1.0
    min_force_fraction: float = 0.05  # of the weight: forces below this are within the labels' noise
    arm_length_m: float | None = None  # None: the paper's vehicle (see :func:`vehicle_scale`)
    weight_n: float | None = None

    def for_labels(self, label_table: str | Path) -> SupportOptions:
        """These options with the vehicle scale of the labels' vehicle file, where not given."""
        if self.arm_length_m is not None and self.weight_n is not None:
            return self
        arm, weight = vehicle_scale(label_table)
        return dataclasses.replace(self, arm_length_m=self.arm_length_m or arm, weight_n=self.weight_n or weight)


@dataclasses.dataclass(frozen=True)
class SupportReport:
    max_force_n: float  # largest predicted |F| outside the padded box
    at_input: tuple[float, ...]  # where (features, m and m/s)
    train_max_force_n: float  # largest |F| in the training targets
    limit_n: float
    passed: bool
    n_points: int
    box_lo: tuple[float, ...]  # padded box
    box_hi: tuple[float, ...]
    arm_length_m: float = 0.0
    weight_n: float = 0.0

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


def vehicle_scale(label_table: str | Path | None) -> tuple[float, float]:
    """(arm length m, weight N) of the vehicle file a label table's manifest names (else the paper's)."""
    from ndp_cli.errors import NdpError
    from ndp_cli.model.vehicle import load_vehicle

    path = None
    if label_table is not None:
        manifest = Path(label_table).parent / "manifest.json"
        try:
            entry = json.loads(manifest.read_text()).get("vehicle_file") if manifest.is_file() else None
            path = entry.get("path") if isinstance(entry, dict) else None
        except (OSError, json.JSONDecodeError, AttributeError):
            path = None
    try:
        v = load_vehicle(path) if path and Path(path).is_file() else load_vehicle()
    except NdpError:
        v = load_vehicle()
    return v.arm_length_m, v.weight_n


def _scale(options: SupportOptions) -> tuple[float, float]:
    if options.arm_length_m is not None and options.weight_n is not None:
        return options.arm_length_m, options.weight_n
    arm, weight = vehicle_scale(None)
    return options.arm_length_m or arm, options.weight_n or weight


def support_pad(x_train: np.ndarray, options: SupportOptions = SupportOptions()) -> tuple[np.ndarray, ...]:
    """``(lo, hi, pad, span)`` per feature: the training inputs' bounding box and the padding around it."""
    x_train = np.asarray(x_train, dtype=float)
    arm, _ = _scale(options)
    lo, hi = x_train.min(axis=0), x_train.max(axis=0)
    span = np.maximum(hi - lo, 1e-6)
    is_pos = np.arange(x_train.shape[1]) < N_POSITION_FEATURES
    pad = np.where(is_pos, np.maximum(options.pad_fraction * span, options.pad_arms * arm), options.pad_fraction * span)
    return lo, hi, pad, span


def support_grid(
    x_train: np.ndarray, options: SupportOptions = SupportOptions()
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Grid points outside the padded bounding box, and the padded box ``(lo, hi)``."""
    x_train = np.asarray(x_train, dtype=float)
    arm, _ = _scale(options)
    lo, hi, pad, span = support_pad(x_train, options)
    is_pos = np.arange(x_train.shape[1]) < N_POSITION_FEATURES
    reach = np.where(is_pos, options.reach_arms * arm, options.reach_fraction * span)
    box_lo, box_hi = lo - pad, hi + pad
    axes = [np.linspace(l - p - r, h + p + r,
                        options.points_per_axis if k < N_RELATIVE_FEATURES else OWN_POINTS_PER_AXIS)
            for k, (l, h, p, r) in enumerate(zip(lo, hi, pad, reach, strict=True))]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, x_train.shape[1])
    outside = np.any((grid < box_lo) | (grid > box_hi), axis=1)
    return grid[outside], box_lo, box_hi


def check_support(
    predict: Callable[[np.ndarray], np.ndarray],
    x_train: np.ndarray,
    y_train_n: np.ndarray,
    options: SupportOptions = SupportOptions(),
) -> SupportReport:
    arm, weight = _scale(options)
    grid, box_lo, box_hi = support_grid(x_train, dataclasses.replace(options, arm_length_m=arm, weight_n=weight))
    force = np.concatenate([np.linalg.norm(predict(grid[i:i + CHUNK_ROWS]), axis=1)
                            for i in range(0, len(grid), CHUNK_ROWS)]) if len(grid) else np.zeros(0)
    k = int(np.argmax(force))
    train_max = float(np.max(np.linalg.norm(np.asarray(y_train_n, dtype=float), axis=1)))
    limit = options.limit_ratio * max(train_max, options.min_force_fraction * weight)
    return SupportReport(
        max_force_n=float(force[k]),
        at_input=tuple(float(v) for v in grid[k]),
        train_max_force_n=train_max,
        limit_n=limit,
        passed=bool(force[k] <= limit),
        n_points=len(grid),
        box_lo=tuple(float(v) for v in box_lo),
        box_hi=tuple(float(v) for v in box_hi),
        arm_length_m=arm,
        weight_n=weight,
    )
