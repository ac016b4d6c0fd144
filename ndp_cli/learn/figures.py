"""The Fig. 6 analogue: predicted F_z over XY around the ego, a row per γ, a column per height.

Each panel shows F_z (N, world ENU, negative = pushed down) predicted on the ego
for a neighbour at relative position (dx, dy, h), zero relative velocity, over
a 1 m × 1 m square centred on the ego. Heights with fewer than
``NO_DATA_ROWS`` training rows within ±``HEIGHT_BAND_M`` are marked "no data".
One colour scale, shared by all panels.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from ndp_cli.artifacts import atomic_path

DEFAULT_HEIGHTS_M = (0.5, 0.8, 1.1, 1.3, 1.6)
HEIGHT_BAND_M = 0.05
NO_DATA_ROWS = 20
HALF_SIDE_M = 0.5


def height_has_data(x_train: np.ndarray, height_m: float) -> bool:
    x = np.asarray(x_train)
    near = (
        (np.abs(x[:, 2] - height_m) <= HEIGHT_BAND_M)
        & (np.abs(x[:, 0]) <= HALF_SIDE_M)
        & (np.abs(x[:, 1]) <= HALF_SIDE_M)
    )
    return int(near.sum()) >= NO_DATA_ROWS


def fz_maps(
    predict: Callable[[np.ndarray], np.ndarray], heights_m: Sequence[float], n_grid: int = 61
) -> tuple[np.ndarray, np.ndarray]:
    """``(axis_m, maps)``: maps[k, iy, ix] = predicted F_z (N) at (axis[ix], axis[iy], heights[k])."""
    axis = np.linspace(-HALF_SIDE_M, HALF_SIDE_M, n_grid)
    gx, gy = np.meshgrid(axis, axis, indexing="xy")
    maps = []
    for h in heights_m:
        x = np.zeros((gx.size, 6))
        x[:, 0], x[:, 1], x[:, 2] = gx.ravel(), gy.ravel(), h
        maps.append(predict(x)[:, 2].reshape(gx.shape))
    return axis, np.asarray(maps)


def write_fz_figure(
    target: str | Path,
    predictors: Sequence[tuple[float, Callable[[np.ndarray], np.ndarray]]],
    x_train: np.ndarray,
    heights_m: Sequence[float] = DEFAULT_HEIGHTS_M,
) -> Path:
    """Write the PNG (atomically): one row per ``(γ, predict)``, one column per height."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = [(g, *fz_maps(p, heights_m)) for g, p in predictors]
    vmin = min(float(m.min()) for _, _, m in rows)
    vmax = max(float(m.max()) for _, _, m in rows)
    if vmax - vmin < 1e-9:
        vmin, vmax = vmin - 0.5, vmax + 0.5
    n_rows, n_cols = len(rows), len(heights_m)
    fig, axes = plt.subplots(n_rows, n_cols, figsize=(2.3 * n_cols + 1.2, 2.2 * n_rows + 0.6), squeeze=False)
    image = None
    for r, (gamma, axis, maps) in enumerate(rows):
        for c, h in enumerate(heights_m):
            ax = axes[r, c]
            ext = [axis[0], axis[-1], axis[0], axis[-1]]
            image = ax.imshow(maps[c], origin="lower", extent=ext, vmin=vmin, vmax=vmax, cmap="viridis")
            if r == 0:
                tag = "" if height_has_data(x_train, h) else " (no data)"
                ax.set_title(f"dz = {h:g} m{tag}", fontsize=9)
            if c == 0:
                label = "γ = 0 (off)" if gamma == 0 else f"γ = {gamma:g}"
                ax.set_ylabel(f"{label}\ndy (m)", fontsize=9)
            else:
                ax.set_yticklabels([])
            if r == n_rows - 1:
                ax.set_xlabel("dx (m)", fontsize=9)
            else:
                ax.set_xticklabels([])
            ax.tick_params(labelsize=7)
    fig.subplots_adjust(right=0.86, wspace=0.08, hspace=0.12)
    cax = fig.add_axes((0.89, 0.15, 0.02, 0.7))
    cbar = fig.colorbar(image, cax=cax)
    cbar.set_label("predicted F_z on the ego (N)")
    fig.suptitle("Predicted downwash F_z, neighbour above at height dz, zero relative velocity", fontsize=10)
    target = Path(target)
    with atomic_path(target) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)
    return target
