"""Out-of-support check: the largest force a network predicts where no training data was.

The support is the bounding box of the training inputs, padded on every side by
``pad_fraction`` of its span. The check evaluates a regular grid of
``points_per_axis``^6 inputs over the box extended by ``reach_fraction`` of the
span on every side and keeps the points outside the padded box. It passes when
the largest predicted |F| there is at most ``limit_ratio`` times the largest
|F| in the training targets: a downwash force only decays away from the vehicle,
so a larger force outside the data is an extrapolation artefact.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import numpy as np


@dataclasses.dataclass(frozen=True)
class SupportOptions:
    pad_fraction: float = 0.1
    reach_fraction: float = 1.0
    points_per_axis: int = 5
    limit_ratio: float = 1.0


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

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


def support_grid(
    x_train: np.ndarray, options: SupportOptions = SupportOptions()
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Grid points outside the padded bounding box, and the padded box ``(lo, hi)``."""
    x_train = np.asarray(x_train, dtype=float)
    lo, hi = x_train.min(axis=0), x_train.max(axis=0)
    span = np.maximum(hi - lo, 1e-6)
    box_lo, box_hi = lo - options.pad_fraction * span, hi + options.pad_fraction * span
    axes = [
        np.linspace(l - options.reach_fraction * s, h + options.reach_fraction * s, options.points_per_axis)
        for l, h, s in zip(lo, hi, span, strict=True)
    ]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, x_train.shape[1])
    outside = np.any((grid < box_lo) | (grid > box_hi), axis=1)
    return grid[outside], box_lo, box_hi


def check_support(
    predict: Callable[[np.ndarray], np.ndarray],
    x_train: np.ndarray,
    y_train_n: np.ndarray,
    options: SupportOptions = SupportOptions(),
) -> SupportReport:
    grid, box_lo, box_hi = support_grid(x_train, options)
    force = np.linalg.norm(predict(grid), axis=1)
    k = int(np.argmax(force))
    train_max = float(np.max(np.linalg.norm(np.asarray(y_train_n, dtype=float), axis=1)))
    limit = options.limit_ratio * train_max
    return SupportReport(
        max_force_n=float(force[k]),
        at_input=tuple(float(v) for v in grid[k]),
        train_max_force_n=train_max,
        limit_n=limit,
        passed=bool(force[k] <= limit),
        n_points=len(grid),
        box_lo=tuple(float(v) for v in box_lo),
        box_hi=tuple(float(v) for v in box_hi),
    )
