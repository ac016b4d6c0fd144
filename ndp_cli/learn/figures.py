"""The Fig. 6 analogue: predicted F_z over XY around the ego, a row per γ, a column per height.

Each panel shows F_z (N, world ENU, negative = pushed down) predicted on the ego
for a neighbour at relative position (dx, dy, h), zero relative velocity, over
a rectangle centred on the ego. The rectangle and the heights come from the
training data (:func:`map_layout`): it covers 95 % of the offsets in x and in y at
which the neighbour was above (y at least a quarter of x), the heights are
quantiles of those heights, so a 32 g vehicle's maps show where its data are, as
the paper vehicle's do; cells with no training row near them (at that height) are
greyed out. Heights with fewer than ``NO_DATA_ROWS`` training rows within the
height band are marked "no data". One colour scale, shared by all panels: the
range of the training targets' F_z (1st to 99th percentile, and zero), so that
the colours mean the forces the vehicle met; predictions beyond it saturate (the
colour bar's arrows).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from ndp_cli.artifacts import atomic_path

DEFAULT_HEIGHTS_M: tuple[float, ...] = ()  # empty: from the training data (map_layout)
HEIGHT_QUANTILES = (0.1, 0.3, 0.5, 0.7, 0.9)
COVER_QUANTILE = 0.95
NO_DATA_ROWS = 20


@dataclasses.dataclass(frozen=True)
class MapLayout:
    half_side_m: float  # the map spans [-half_side, half_side] in dx
    heights_m: tuple[float, ...]
    band_m: float  # rows within this of a height count as data at that height
    half_side_y_m: float = 0.0  # ... and [-half_side_y, half_side_y] in dy (0: as dx)

    @property
    def half_y(self) -> float:
        return self.half_side_y_m or self.half_side_m


def map_layout(x_train: np.ndarray, heights_m: Sequence[float] = ()) -> MapLayout:
    """The maps' extent and heights from the training inputs (neighbour - ego, m); given heights are kept."""
    x = np.asarray(x_train, dtype=float)
    above = x[x[:, 2] > 0] if np.any(x[:, 2] > 0) else x
    half = float(np.quantile(np.abs(above[:, 0]), COVER_QUANTILE)) if len(above) else 0.5
    half = half if half > 1e-6 else 0.5
    half_y = float(np.quantile(np.abs(above[:, 1]), COVER_QUANTILE)) if len(above) else half
    half_y = max(half_y, 0.25 * half)
    inside = (np.abs(above[:, 0]) <= half) & (np.abs(above[:, 1]) <= half_y)
    if len(heights_m) == 0:
        dz = above[:, 2][inside] if np.any(inside) else above[:, 2]
        heights = tuple(float(h) for h in np.round(np.quantile(dz, HEIGHT_QUANTILES), 3)) if len(dz) else (1.0,)
    else:
        heights = tuple(float(h) for h in heights_m)
    spacing = np.diff(sorted(heights)) if len(heights) > 1 else np.array([max(abs(heights[0]), 0.1)])
    band = float(max(0.5 * np.min(spacing[spacing > 0]) if np.any(spacing > 0) else 0.05, 1e-3))
    return MapLayout(half, heights, band, half_y)


def height_has_data(x_train: np.ndarray, height_m: float, layout: MapLayout | None = None) -> bool:
    x = np.asarray(x_train)
    layout = layout or map_layout(x, (height_m,))
    near = (
        (np.abs(x[:, 2] - height_m) <= layout.band_m)
        & (np.abs(x[:, 0]) <= layout.half_side_m)
        & (np.abs(x[:, 1]) <= layout.half_y)
    )
    return int(near.sum()) >= NO_DATA_ROWS


def supported_cells(x_train: np.ndarray, height_m: float, layout: MapLayout, bins: int = 31) -> np.ndarray:
    """(bins, bins) True where some training row lies in the cell or next to it, at about that height."""
    x = np.asarray(x_train, dtype=float)
    band = max(layout.band_m, 0.1 * abs(height_m))
    rows = x[np.abs(x[:, 2] - height_m) <= band]
    counts, _, _ = np.histogram2d(rows[:, 1], rows[:, 0], bins=bins,
                                  range=[[-layout.half_y, layout.half_y], [-layout.half_side_m, layout.half_side_m]])
    near = counts > 0
    grown = near.copy()
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            grown |= np.roll(np.roll(near, dy, axis=0), dx, axis=1)
    return grown


def fz_maps(
    predict: Callable[[np.ndarray], np.ndarray], heights_m: Sequence[float], n_grid: int = 61,
    half_side_m: float = 0.5, half_side_y_m: float | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """``(axis_m, maps)``: maps[k, iy, ix] = predicted F_z (N) at (axis[ix], axis_y[iy], heights[k]); the y axis
    is ``axis * half_side_y_m / half_side_m``."""
    axis = np.linspace(-half_side_m, half_side_m, n_grid)
    gx, gy = np.meshgrid(axis, axis * ((half_side_y_m or half_side_m) / half_side_m), indexing="xy")
    maps = []
    for h in heights_m:
        x = np.zeros((gx.size, 6))
        x[:, 0], x[:, 1], x[:, 2] = gx.ravel(), gy.ravel(), h
        maps.append(predict(x)[:, 2].reshape(gx.shape))
    return axis, np.asarray(maps)


def colour_range(y_train: np.ndarray | None, maps: list[np.ndarray]) -> tuple[float, float]:
    """The shared colour scale: the training targets' F_z (1st-99th percentile, with zero), else the maps'."""
    if y_train is not None and len(y_train):
        fz = np.asarray(y_train, dtype=float)[:, 2]
        vmin, vmax = float(min(np.quantile(fz, 0.01), 0.0)), float(max(np.quantile(fz, 0.99), 0.0))
    else:
        vmin, vmax = min(float(m.min()) for m in maps), max(float(m.max()) for m in maps)
    if vmax - vmin < 1e-9:
        pad = max(abs(vmin), 1e-3)
        vmin, vmax = vmin - pad, vmax + pad
    return vmin, vmax


def write_fz_figure(
    target: str | Path,
    predictors: Sequence[tuple[float, Callable[[np.ndarray], np.ndarray]]],
    x_train: np.ndarray,
    heights_m: Sequence[float] = DEFAULT_HEIGHTS_M,
    y_train: np.ndarray | None = None,
) -> Path:
    """Write the PNG (atomically): one row per ``(γ, predict)``, one column per height."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    layout = map_layout(x_train, heights_m)
    heights = layout.heights_m
    rows = [(g, *fz_maps(p, heights, half_side_m=layout.half_side_m, half_side_y_m=layout.half_y))
            for g, p in predictors]
    masks = [supported_cells(x_train, h, layout) for h in heights]
    vmin, vmax = colour_range(y_train, [m for _, _, m in rows])
    n_rows, n_cols = len(rows), len(heights)
    fig, axes = plt.subplots(n_rows, n_cols, figsize=(2.3 * n_cols + 1.2, 2.2 * n_rows + 0.6), squeeze=False)
    image = None
    for r, (gamma, axis, maps) in enumerate(rows):
        for c, h in enumerate(heights):
            ax = axes[r, c]
            ext = [axis[0], axis[-1], -layout.half_y, layout.half_y]
            image = ax.imshow(maps[c], origin="lower", extent=ext, vmin=vmin, vmax=vmax, cmap="viridis",
                              aspect="auto")
            grey = np.zeros(masks[c].shape + (4,))
            grey[~masks[c]] = (0.85, 0.85, 0.85, 0.75)  # no training row near: extrapolation
            ax.imshow(grey, origin="lower", extent=ext, aspect="auto")
            if r == 0:
                tag = "" if height_has_data(x_train, h, layout) else " (no data)"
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
    cbar = fig.colorbar(image, cax=cax, extend="both")
    cbar.set_label("predicted F_z on the ego (N)")
    fig.suptitle("Predicted downwash F_z, neighbour above at height dz, zero relative velocity "
                 "(grey: no training data near)", fontsize=10)
    target = Path(target)
    with atomic_path(target) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)
    return target
