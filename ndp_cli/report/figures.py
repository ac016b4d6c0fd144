"""Report figures (matplotlib Agg, PNG): the paper's Fig. 7 and Fig. 6 analogues, errors, solver times.

Figures are drawn on :class:`matplotlib.figure.Figure` objects (no pyplot state) and saved
without a timestamp or software tag, so the same inputs give the same bytes.
Positions world ENU (m), forces N, times s, solver times µs.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from ndp_cli.errors import ArtifactError
from ndp_cli.fly import metrics as m
from ndp_cli.report.analysis import RunResult, lower_vehicle

PALETTE = ("#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#8c564b", "#e377c2", "#17becf")
ZONE_COLOR = "#f2c14e"
DPI = 110


def _figure(width_in: float, height_in: float):
    import matplotlib

    matplotlib.use("Agg", force=False)
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width_in, height_in), dpi=DPI, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def save_png(fig, path: Path) -> Path:
    """Save without metadata that changes between runs (byte-stable output)."""
    fig.savefig(path, format="png", dpi=DPI, metadata={"Software": None})
    return path


def _intervals(t: np.ndarray, mask: np.ndarray) -> list[tuple[float, float]]:
    """Contiguous ``(start, end)`` spans of ``t`` where ``mask`` holds."""
    out = []
    mask = np.asarray(mask, dtype=bool)
    if not mask.any():
        return out
    edges = np.flatnonzero(np.diff(np.concatenate([[0], mask.astype(np.int8), [0]])))
    for a, b in zip(edges[::2], edges[1::2], strict=True):
        out.append((float(t[a]), float(t[b - 1])))
    return out


def _grid(runs: Sequence[RunResult], vehicle: str) -> np.ndarray:
    spans = [tr.t_s for r in runs if vehicle in r.vehicles for tr in r.vehicles[vehicle].tracks.values()]
    t_end = max(float(t[-1]) for t in spans)
    dt = min(float(np.median(np.diff(t))) for t in spans)
    return np.linspace(0.0, t_end, int(round(t_end / dt)) + 1)


def _band(result: RunResult, vehicle: str, grid: np.ndarray, what: str) -> m.Band:
    tracks = result.vehicles[vehicle].tracks.values()
    if what == "flown":
        return m.band_over_rounds([(tr.t_s, tr.flown_m) for tr in tracks], grid)
    if what == "error":
        series = []
        for tr in tracks:
            e = tr.flown_m - tr.reference_m
            series.append((tr.t_s, np.column_stack([e, np.linalg.norm(e, axis=1)])))
        return m.band_over_rounds(series, grid)
    raise ValueError(what)


def _reference(runs: Sequence[RunResult], vehicle: str):
    for r in runs:
        if vehicle in r.vehicles:
            return next(iter(r.vehicles[vehicle].tracks.values()))
    raise ArtifactError(f"no run has vehicle '{vehicle}'")


def _label(r: RunResult) -> str:
    return r.name if r.name == r.run.controller else f"{r.run.controller} ({r.name})"


def _monotonic_segments(x: np.ndarray) -> list[slice]:
    """Index ranges over which ``x`` runs one way (for shading a band in the x-z plane)."""
    d = np.sign(np.diff(x))
    segs, start, direction = [], 0, 0.0
    for k, s in enumerate(d):
        if not np.isfinite(s) or (s != 0 and direction != 0 and s != direction):
            segs.append(slice(start, k + 1))
            start = k
        if np.isfinite(s) and s != 0:
            direction = s
    segs.append(slice(start, len(x)))
    return segs


def _band_polygons(x: np.ndarray, low: np.ndarray, high: np.ndarray, color: str):
    """The band between ``low`` and ``high`` over ``x`` as one collection: a polygon per stretch where ``x`` runs
    one way (a hovering vehicle's x turns back and forth dozens of times in a flight)."""
    from matplotlib.collections import PolyCollection

    polygons = []
    for seg in _monotonic_segments(x):
        xs, lo, hi = x[seg], low[seg], high[seg]
        ok = np.isfinite(xs) & np.isfinite(lo) & np.isfinite(hi)
        if np.count_nonzero(ok) >= 2:
            xs, lo, hi = xs[ok], lo[ok], hi[ok]
            polygons.append(np.column_stack([np.concatenate([xs, xs[::-1]]), np.concatenate([hi, lo[::-1]])]))
    return PolyCollection(polygons, facecolors=color, alpha=0.25, linewidths=0)


def fig7_tracking(runs: Sequence[RunResult], vehicle: str, path: Path) -> Path:
    """Fig. 7 analogue: x-z and t-z of each run against the reference, mean over rounds, min-max band."""
    fig = _figure(11.0, 4.2)
    ax_xz, ax_tz = fig.subplots(1, 2, gridspec_kw={"width_ratios": [1.0, 1.4]})
    grid = _grid(runs, vehicle)
    ref = _reference(runs, vehicle)
    for a, b in _intervals(ref.t_s, ref.in_zone):
        ax_tz.axvspan(a, b, color=ZONE_COLOR, alpha=0.3, lw=0)
    for a, b in _intervals(ref.t_s, ref.in_zone):
        x = ref.reference_m[(ref.t_s >= a) & (ref.t_s <= b), 0]
        ax_xz.axvspan(float(x.min()), float(x.max()), color=ZONE_COLOR, alpha=0.3, lw=0)
    ax_xz.plot(ref.reference_m[:, 0], ref.reference_m[:, 2], "k--", lw=1.2, label="reference")
    ax_tz.plot(ref.t_s, ref.reference_m[:, 2], "k--", lw=1.2, label="reference")
    for i, r in enumerate(runs):
        if vehicle not in r.vehicles:
            continue
        color = PALETTE[i % len(PALETTE)]
        b = _band(r, vehicle, grid, "flown")
        n = len(r.vehicles[vehicle].tracks)
        ax_tz.fill_between(grid, b.min[:, 2], b.max[:, 2], color=color, alpha=0.25, lw=0)
        ax_tz.plot(grid, b.mean[:, 2], color=color, lw=1.4, label=f"{_label(r)} (mean of {n})")
        ax_xz.add_collection(_band_polygons(b.mean[:, 0], b.min[:, 2], b.max[:, 2], color))
        ax_xz.plot(b.mean[:, 0], b.mean[:, 2], color=color, lw=1.4)
    ax_xz.set_xlabel("x (m)")
    ax_xz.set_ylabel("z (m)")
    ax_xz.set_title(f"{vehicle}: x-z")
    ax_tz.set_xlabel("t (s)")
    ax_tz.set_ylabel("z (m)")
    ax_tz.set_title(f"{vehicle}: t-z (shaded: downwash zone; band: min-max over rounds)")
    ax_tz.legend(loc="best", fontsize=8)
    for ax in (ax_xz, ax_tz):
        ax.grid(True, alpha=0.3)
    return save_png(fig, path)


def tracking_error(runs: Sequence[RunResult], vehicle: str, path: Path) -> Path:
    """z error and 3-D error over time per run: mean over rounds with the min-max band, zone shaded."""
    fig = _figure(11.0, 4.6)
    ax_z, ax_n = fig.subplots(2, 1, sharex=True)
    grid = _grid(runs, vehicle)
    ref = _reference(runs, vehicle)
    for ax in (ax_z, ax_n):
        for a, b in _intervals(ref.t_s, ref.in_zone):
            ax.axvspan(a, b, color=ZONE_COLOR, alpha=0.3, lw=0)
        ax.grid(True, alpha=0.3)
    ax_z.axhline(0.0, color="k", lw=0.8)
    for i, r in enumerate(runs):
        if vehicle not in r.vehicles:
            continue
        color = PALETTE[i % len(PALETTE)]
        b = _band(r, vehicle, grid, "error")
        for ax, col in ((ax_z, 2), (ax_n, 3)):
            ax.fill_between(grid, b.min[:, col], b.max[:, col], color=color, alpha=0.25, lw=0)
            ax.plot(grid, b.mean[:, col], color=color, lw=1.2, label=_label(r))
    ax_z.set_ylabel("z - z_ref (m)")
    ax_n.set_ylabel("|p - p_ref| (m)")
    ax_n.set_xlabel("t (s)")
    ax_z.set_title(f"{vehicle}: tracking error (shaded: downwash zone)")
    ax_z.legend(loc="best", fontsize=8)
    return save_png(fig, path)


def solver_histogram(runs: Sequence[RunResult], path: Path, deadline_us: float | None = None) -> Path | None:
    """Histogram of solver times per run (all vehicles and rounds); None when no run logged any."""
    data = []
    for r in runs:
        t = np.concatenate([tr.solve_time_us for vr in r.vehicles.values() for tr in vr.tracks.values()])
        t = t[np.isfinite(t)]
        if t.size:
            data.append((r, t))
    if not data:
        return None
    fig = _figure(7.5, 3.6)
    ax = fig.subplots()
    hi = max(float(np.percentile(t, 99.9)) for _, t in data)
    if deadline_us is not None:
        hi = max(hi, 1.05 * deadline_us)
    bins = np.linspace(0.0, hi if hi > 0 else 1.0, 60)
    for i, (r, t) in enumerate(data):
        ax.hist(
            np.clip(t, 0, bins[-1]),
            bins=bins,
            histtype="step",
            lw=1.4,
            color=PALETTE[i % len(PALETTE)],
            label=f"{_label(r)} (median {np.median(t):.0f} µs)",
        )
    if deadline_us is not None:
        ax.axvline(deadline_us, color="k", ls="--", lw=1.0, label=f"deadline {deadline_us:.0f} µs")
    ax.set_xlabel("solver time per control step (µs)")
    ax.set_ylabel("steps")
    ax.set_yscale("log")
    ax.legend(fontsize=8)
    ax.grid(True, alpha=0.3)
    return save_png(fig, path)


def fig6_maps(bundles: dict[str, Path], path: Path, title: str = "") -> Path | None:
    """Fig. 6 analogue: predicted F_z on the ego vehicle over the neighbour's relative x and z, per γ.

    A side view beside the sweep's own top views: relative velocity zero, relative y zero;
    one panel per bundle (``gamma_<γ>/`` read with :func:`ndp_cli.model.bundle.load_bundle`),
    one shared colour scale.
    """
    if not bundles:
        return None
    dx = np.linspace(-1.5, 1.5, 121)
    dz = np.linspace(-1.0, 2.0, 121)
    gx, gz = np.meshgrid(dx, dz)
    feats = np.zeros((gx.size, 6))
    feats[:, 0] = gx.ravel()
    feats[:, 2] = gz.ravel()

    def order(label: str) -> tuple[float, str]:
        try:
            return (float(label), label)
        except ValueError:
            return (float("inf"), label)

    labels = sorted(bundles, key=order)
    from ndp_cli.model.bundle import load_bundle

    loaded = [load_bundle(bundles[g]) for g in labels]  # the air inputs' maps: of an ego at rest
    maps = [b.predict(b.features(feats, np.zeros(3)))[:, 2].reshape(gx.shape) for b in loaded]
    lim = max(float(np.max(np.abs(z))) for z in maps) or 1.0
    fig = _figure(3.2 * len(maps) + 0.8, 3.3)
    axes = np.atleast_1d(fig.subplots(1, len(maps), sharey=True))
    im = None
    for ax, g, z in zip(axes, labels, maps, strict=True):
        im = ax.pcolormesh(dx, dz, z, cmap="RdBu_r", vmin=-lim, vmax=lim, shading="auto")
        ax.set_title(f"γ = {g}")
        ax.set_xlabel("neighbour - ego, x (m)")
    axes[0].set_ylabel("neighbour - ego, z (m)")
    fig.colorbar(im, ax=list(axes), label="predicted F_z on ego (N)")
    if title:
        fig.suptitle(title)
    return save_png(fig, path)


ADAPT_GAINS = ("adapt_gain_x", "adapt_gain_y", "adapt_gain_z")


def adapted_runs(runs: Sequence[RunResult]) -> list[RunResult]:
    """The runs whose tracking tables log adapted gains (``ndp fly --controller ndp-nmpc-adaptive``)."""
    out = []
    for r in runs:
        tables = [rnd.table for rnd in r.run.rounds]
        if tables and all(c in t.columns for t in tables for c in ADAPT_GAINS) and any(
                np.isfinite(t[list(ADAPT_GAINS)].to_numpy(float)).any() for t in tables):
            out.append(r)
    return out


def adaptation(runs: Sequence[RunResult], path: Path) -> Path | None:
    """The adapted gains per axis over time (each round a line) and the offset and drag beneath, per vehicle,
    for every run that adapts; zone shaded. None when no run adapts."""
    runs = adapted_runs(runs)
    if not runs:
        return None
    vehicles = sorted({v for r in runs for v in r.vehicles}, key=lambda v: (v != lower_vehicle(runs[0]), v))
    fig = _figure(5.2 * len(vehicles) + 0.6, 2.6 * 2 * len(runs) + 0.4)
    axes = np.atleast_2d(fig.subplots(2 * len(runs), len(vehicles), sharex=True, squeeze=False))
    styles = {"x": ":", "y": "--", "z": "-"}
    for k, r in enumerate(runs):
        for j, veh in enumerate(vehicles):
            ax_g, ax_b = axes[2 * k, j], axes[2 * k + 1, j]
            for n, rnd in enumerate(r.run.rounds):
                rows = rnd.table[rnd.table["vehicle"] == veh]
                if len(rows) < 2:
                    continue
                t = rows["t_s"].to_numpy(float)
                if n == 0 and "in_downwash_zone" in rows:
                    for ax in (ax_g, ax_b):
                        for a, b in _intervals(t, rows["in_downwash_zone"].to_numpy(bool)):
                            ax.axvspan(a, b, color=ZONE_COLOR, alpha=0.3, lw=0)
                color = PALETTE[n % len(PALETTE)]
                for axis, ls in styles.items():
                    ax_g.plot(t, rows[f"adapt_gain_{axis}"].to_numpy(float), color=color, ls=ls, lw=1.1,
                              label=f"{rnd.name} {axis}" if j == 0 else None)
                ax_b.plot(t, rows["adapt_offset_z_n"].to_numpy(float), color=color, lw=1.1,
                          label=f"{rnd.name} offset z (N)" if j == 0 else None)
                ax_b.plot(t, rows["adapt_drag_x_nspm"].to_numpy(float), color=color, ls="--", lw=1.1,
                          label=f"{rnd.name} drag x (N s/m)" if j == 0 else None)
            ax_g.axhline(1.0, color="k", lw=0.8)
            ax_g.set_title(f"{_label(r)}: {veh}", fontsize=9)
            ax_g.set_ylabel("gain")
            ax_b.set_ylabel("offset z (N), drag x (N s/m)")
            ax_b.axhline(0.0, color="k", lw=0.8)
            for ax in (ax_g, ax_b):
                ax.grid(True, alpha=0.3)
        axes[2 * k, 0].legend(loc="best", fontsize=7, ncol=3)
        axes[2 * k + 1, 0].legend(loc="best", fontsize=7, ncol=2)
    for ax in axes[-1]:
        ax.set_xlabel("t (s)")
    return save_png(fig, path)
