"""The label stage: flight tables + vehicle to disturbance labels for each ordered vehicle pair.

Per vehicle and segment: ``f_d = m dv/dt - f_n`` (:mod:`ndp_cli.labels.forces`),
the first ``settle_taus`` time constants of each segment (and the last, for the
zero-phase filter) dropped while the filter settles. Bias: the mean ``f_d``
over hover samples (speed below ``hover_speed_mps``, at least ``hover_min_height_m``
above the floor, i.e. clear of ground effect) with no neighbour inside
the interaction region (horizontal distance below ``interaction_radius_m`` and
height difference below ``interaction_height_m``) is subtracted per vehicle.
Samples in ground contact (:func:`ndp_cli.labels.contact.ground_contact`, the
rule ``ndp diagnose`` uses too) are not labelled: the floor's reaction is no
disturbance to learn.
Pairs: for each ordered (ego, neighbour), features ``[p_n - p_e, v_n - v_e]``
(world ENU) and the ego's ``f_d``; both directions are kept (the paper's
doubling). Splits: contiguous time blocks (default; the same blocks for every
pair, so the doubled samples never straddle train and test) or the paper's
per-sample random 75/25.
"""

from __future__ import annotations

import dataclasses
import itertools
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from ndp_cli import tables
from ndp_cli.artifacts import (
    MANIFEST_NAME,
    atomic_dir,
    check_output_dir,
    make_manifest,
    sha256_file,
    write_json_atomic,
)
from ndp_cli.errors import InputDataError
from ndp_cli.labels.contact import ContactOptions, ground_contact
from ndp_cli.labels.forces import disturbance_tustin, nominal_force_W_n
from ndp_cli.logs.ingest import FLIGHT_TABLE_NAME, read_flight_table
from ndp_cli.model.effects import GROUND_HEIGHT_M
from ndp_cli.model.vehicle import Vehicle, load_vehicle

STAGE = "label"
LABEL_TABLE_NAME = "labels.parquet"
SPLITS = ("blocks", "random")
# Label filter time constant in sample periods: 10 keeps the velocity noise (sigma 0.01 m/s) in the causal
# label near 0.1 N; the differentiator's own default (4) is for low-noise signals.
LABEL_TAU_SAMPLES = 10.0


@dataclasses.dataclass(frozen=True)
class LabelOptions:
    tau_s: float | None = None  # None: LABEL_TAU_SAMPLES sample periods
    zero_phase: bool = False
    split: str = "blocks"
    test_fraction: float = 0.25
    block_s: float = 10.0
    seed: int = 0
    hover_speed_mps: float = 0.1
    hover_min_height_m: float = 0.5
    contact: ContactOptions = ContactOptions()
    interaction_radius_m: float = 0.8
    interaction_height_m: float = 2.0
    settle_taus: float = 5.0
    plots: bool = True


@dataclasses.dataclass(frozen=True)
class LabelResult:
    out: Path
    labels: pd.DataFrame
    manifest: dict[str, Any]
    forces: pd.DataFrame  # per vehicle sample: vehicle, t_s, fdx_n.. (bias removed)


def _interaction(dp: np.ndarray, o: LabelOptions) -> np.ndarray:
    return (np.hypot(dp[:, 0], dp[:, 1]) < o.interaction_radius_m) & (np.abs(dp[:, 2]) < o.interaction_height_m)


def _vehicle_forces(
    table: pd.DataFrame, ns: str, vehicle: Vehicle, o: LabelOptions, source: Path
) -> tuple[pd.DataFrame, float, float]:
    """Disturbance (bias not yet removed) of one vehicle; returns it, tau and the removed delay."""
    rows = table[table["vehicle"] == ns].sort_values("t_s")
    missing = [c for c in tables.ROTOR_SPEED if c not in rows.columns or rows[c].isna().all()]
    if missing:
        raise InputDataError(
            f"vehicle '{ns}' has no rotor speeds ({', '.join(missing)}): the log had no ESC data "
            f"(mavros esc_status / PX4 esc_status); the nominal thrust needs them",
            path=source,
        )
    out = []
    tau = removed = 0.0
    rows = rows.drop_duplicates("t_s")
    contact = ground_contact(
        rows["t_s"].to_numpy(), rows[list(tables.POSITION)].to_numpy(), rows[list(tables.VELOCITY)].to_numpy(),
        np.nansum(vehicle.rotor_thrusts_n(rows[list(tables.ROTOR_SPEED)].to_numpy()), axis=1), vehicle, o.contact,
    )
    in_contact = pd.Series(contact != 0, index=rows["t_s"].to_numpy())
    for _, seg in rows.groupby("segment", sort=True):
        seg = seg[seg[list(tables.ROTOR_SPEED)].notna().all(axis=1)]
        # ESC gaps leave NaN rows: split there too so every piece is evenly sampled
        t = seg["t_s"].to_numpy()
        if len(t) < 3:
            continue
        period = float(np.median(np.diff(t)))
        pieces = np.split(np.arange(len(t)), np.flatnonzero(np.diff(t) > 1.5 * period) + 1)
        for piece in pieces:
            part = seg.iloc[piece]
            tau_s = o.tau_s if o.tau_s is not None else LABEL_TAU_SAMPLES * period
            settle = int(np.ceil(o.settle_taus * tau_s / period))
            if len(part) <= 2 * settle + 3:
                continue
            q = part[list(tables.QUATERNION)].to_numpy()
            f_n = nominal_force_W_n(q, part[list(tables.ROTOR_SPEED)].to_numpy(), vehicle)
            d = disturbance_tustin(
                part["t_s"].to_numpy(), part[list(tables.VELOCITY)].to_numpy(), f_n, vehicle, tau_s, o.zero_phase
            )
            tau, removed = d.tau_s, d.removed_delay_s
            keep = slice(settle, len(part) - settle if o.zero_phase else len(part))
            frame = pd.DataFrame(d.values[keep], columns=list(tables.DISTURBANCE_FORCE))
            frame.insert(0, "t_s", part["t_s"].to_numpy()[keep])
            for c in tables.POSITION + tables.VELOCITY:
                frame[c] = part[c].to_numpy()[keep]
            frame["height_m"] = frame["pz_m"] - GROUND_HEIGHT_M
            out.append(frame)
    if not out:
        raise InputDataError(f"vehicle '{ns}': no segment long enough to label", path=source)
    frame = pd.concat(out, ignore_index=True)
    frame.insert(0, "vehicle", ns)
    on_ground = in_contact.reindex(frame["t_s"].to_numpy(), fill_value=False).to_numpy(dtype=bool)
    frame = frame[~on_ground].reset_index(drop=True)
    frame.attrs["on_ground_samples"] = int(on_ground.sum())
    return frame, tau, removed


def _check_columns(table: pd.DataFrame, source: Path) -> None:
    """Refuse a flight table whose state columns are NaN throughout for a vehicle (nothing could be labelled)."""
    state = list(tables.POSITION + tables.VELOCITY + tables.QUATERNION)
    for ns, rows in table.groupby("vehicle", sort=True):
        empty = [c for c in state if c in rows.columns and not np.isfinite(rows[c].to_numpy(dtype=float)).any()]
        if empty:
            raise InputDataError(
                f"vehicle '{ns}': no finite value in {', '.join(empty)} ({len(rows)} rows); "
                "re-run 'ndp ingest' on a log with that state",
                path=source,
                field=empty[0],
            )


def _assign_split(t_s: np.ndarray, o: LabelOptions, t0: float) -> tuple[np.ndarray, dict[str, Any]]:
    rng = np.random.default_rng(o.seed)
    if o.split == "random":
        test = rng.random(len(t_s)) < o.test_fraction
        return np.where(test, "test", "train"), {"method": "random", "test_fraction": o.test_fraction, "seed": o.seed}
    block = np.floor((t_s - t0) / o.block_s).astype(np.int64)
    blocks = np.unique(block)
    n_test = max(1, int(round(o.test_fraction * len(blocks)))) if len(blocks) > 1 else 0
    test_blocks = rng.choice(blocks, size=n_test, replace=False) if n_test else np.array([], dtype=np.int64)
    test = np.isin(block, test_blocks)
    info = {
        "method": "blocks",
        "block_s": o.block_s,
        "test_fraction": o.test_fraction,
        "seed": o.seed,
        "blocks": int(len(blocks)),
        "test_blocks": sorted(int(b) for b in test_blocks),
    }
    return np.where(test, "test", "train"), info


def _plot(path: Path, pair: pd.DataFrame, ego: str, nb: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(10, 4))
    ax.plot(pair["t_s"], pair["fdz_n"], lw=0.8, color="tab:blue", label=f"f_d,z on {ego}")
    ax.set_xlabel("t (s)")
    ax.set_ylabel("f_d,z (N)", color="tab:blue")
    ax2 = ax.twinx()
    ax2.plot(pair["t_s"], pair["dpz_m"], lw=0.8, color="tab:orange", label=f"{nb} height above {ego}")
    ax2.set_ylabel(f"z_{nb} - z_{ego} (m)", color="tab:orange")
    ax.set_title(f"disturbance on {ego} with neighbour {nb}")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def label(
    flight_dir: str | Path,
    out: str | Path,
    vehicle_file: str | Path | None = None,
    options: LabelOptions = LabelOptions(),
    *,
    overwrite: bool = False,
) -> LabelResult:
    """Label the flight tables in ``flight_dir``; write ``out/`` (labels, manifest, plots) atomically."""
    o = options
    if o.split not in SPLITS:
        raise InputDataError(f"unknown split '{o.split}'; expected one of {list(SPLITS)}", field="split")
    if not 0 < o.test_fraction < 1:
        raise InputDataError("test fraction must be in (0, 1)", field="test_fraction")
    if not (np.isfinite(o.block_s) and o.block_s > 0):
        raise InputDataError(f"block length must be a positive number of seconds, got {o.block_s}", field="block_s")
    if o.tau_s is not None and not (np.isfinite(o.tau_s) and o.tau_s >= 0):
        raise InputDataError(f"time constant must be a number of seconds >= 0 (0: central differences), "
                             f"got {o.tau_s}", field="tau_s")
    flight_dir, out = Path(flight_dir), Path(out)
    check_output_dir(out, [flight_dir, vehicle_file], stage=STAGE, overwrite=overwrite)
    vehicle = load_vehicle(vehicle_file)
    table, flight_manifest = read_flight_table(flight_dir)
    _check_columns(table, flight_dir / flight_manifest.get("table", FLIGHT_TABLE_NAME))
    names = sorted(table["vehicle"].unique())
    if len(names) < 2:
        raise InputDataError(f"labels need at least two vehicles, the flight table has {names}", path=flight_dir)

    forces, taus, removed = {}, {}, {}
    for ns in names:
        forces[ns], taus[ns], removed[ns] = _vehicle_forces(table, ns, vehicle, o, flight_dir)

    # bias: hover samples with no neighbour inside the interaction region
    bias: dict[str, dict[str, Any]] = {}
    for ns in names:
        f = forces[ns]
        free = np.sqrt(np.sum(f[list(tables.VELOCITY)].to_numpy() ** 2, axis=1)) < o.hover_speed_mps
        free &= f["height_m"].to_numpy() >= o.hover_min_height_m
        p = f.set_index("t_s")[list(tables.POSITION)]
        for other in names:
            if other == ns:
                continue
            q = forces[other].set_index("t_s")[list(tables.POSITION)].reindex(p.index)
            dp = (q - p).to_numpy()
            near = _interaction(np.nan_to_num(dp, nan=np.inf), o)
            free &= ~near & np.all(np.isfinite(dp), axis=1)
        if free.any():
            b = f.loc[free, list(tables.DISTURBANCE_FORCE)].mean().to_numpy()
        else:
            b = np.zeros(3)
        forces[ns].loc[:, list(tables.DISTURBANCE_FORCE)] = f[list(tables.DISTURBANCE_FORCE)].to_numpy() - b
        bias[ns] = {"bias_n": b.tolist(), "samples": int(free.sum()), "removed": bool(free.any()),
                    "on_ground_samples_dropped": forces[ns].attrs.get("on_ground_samples", 0)}

    pairs = []
    for ego, nb in itertools.permutations(names, 2):
        e = forces[ego].set_index("t_s")
        n = forces[nb].set_index("t_s")
        joined = e.join(n[list(tables.POSITION + tables.VELOCITY)].add_suffix("_nb"), how="inner")
        if joined.empty:
            continue
        pair = pd.DataFrame({"t_s": joined.index.to_numpy(), "vehicle": ego, "neighbor": nb})
        for rel, col in zip(tables.REL_POSITION + tables.REL_VELOCITY, tables.POSITION + tables.VELOCITY, strict=True):
            pair[rel] = joined[f"{col}_nb"].to_numpy() - joined[col].to_numpy()
        for col in tables.DISTURBANCE_FORCE:
            pair[col] = joined[col].to_numpy()
        pairs.append(pair)
    if not pairs:
        raise InputDataError("no pair of vehicles has labelled samples at the same times", path=flight_dir)
    labels = pd.concat(pairs, ignore_index=True)
    labels = labels[np.all(np.isfinite(labels[list(tables.LABEL_FEATURES + tables.LABEL_TARGETS)]), axis=1)]
    if labels.empty:
        raise InputDataError("no finite labelled sample: every pair's features or forces are NaN", path=flight_dir)
    split, split_info = _assign_split(labels["t_s"].to_numpy(), o, float(table["t_s"].min()))
    labels = labels.assign(split=split).reset_index(drop=True)[list(tables.LABEL_COLUMNS)]
    for part in ("train", "test"):
        if not (labels.split == part).any():
            raise InputDataError(
                f"the {o.split} split leaves no {part} rows ({len(labels)} samples"
                + (f", {split_info['blocks']} block(s) of {o.block_s:g} s" if o.split == "blocks" else "")
                + "); use a shorter --block-s, another --test-fraction or a longer flight",
                path=flight_dir,
            )

    flight_path = flight_dir / flight_manifest.get("table", FLIGHT_TABLE_NAME)
    manifest = make_manifest(
        STAGE,
        tables.LABEL_TABLE_SCHEMA_VERSION,
        inputs=[flight_path] + ([Path(vehicle_file)] if vehicle_file else []),
        parameters={k: v for k, v in dataclasses.asdict(o).items()},
        table=LABEL_TABLE_NAME,
        columns=list(tables.LABEL_COLUMNS),
        features=list(tables.LABEL_FEATURES),
        targets=list(tables.LABEL_TARGETS),
        units={"dp": "m", "dv": "m/s", "fd": "N", "frame": "world ENU, neighbour minus ego"},
        flight_dir=str(flight_dir),
        flight_table_sha256=sha256_file(flight_path),
        vehicle_file=None if vehicle_file is None else {"path": str(vehicle_file), "sha256": sha256_file(vehicle_file)},
        differentiator={
            "method": "tustin s/(tau s + 1)" + (" zero-phase (forward-backward)" if o.zero_phase else " causal"),
            "tau_s": taus,
            "removed_delay_s": removed,
        },
        bias=bias,
        split=split_info,
        rows={
            f"{e}->{n}": int(((labels.vehicle == e) & (labels.neighbor == n)).sum())
            for e, n in itertools.permutations(names, 2)
        },
        rows_by_split={s: int((labels.split == s).sum()) for s in ("train", "test")},
    )
    with atomic_dir(out, [flight_dir, vehicle_file], stage=STAGE, overwrite=overwrite) as tmp:
        labels.to_parquet(tmp / LABEL_TABLE_NAME, index=False)
        if o.plots:
            (tmp / "plots").mkdir()
            for (ego, nb), pair in labels.groupby(["vehicle", "neighbor"]):
                _plot(tmp / "plots" / f"{ego}_{nb}.png", pair, ego, nb)
        write_json_atomic(tmp / MANIFEST_NAME, manifest)
    all_forces = pd.concat(forces.values(), ignore_index=True)
    return LabelResult(out, labels, manifest, all_forces)
