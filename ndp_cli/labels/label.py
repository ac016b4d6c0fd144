"""The label stage: flight tables + vehicle to disturbance labels, per vehicle and per ordered vehicle pair.

Input: one or more ``ndp ingest`` folders, or a folder of them (:mod:`ndp_cli.logs.flights`); every
flight is labelled on its own, so no filter, pairing or block runs across two flights.
Per flight, vehicle and segment: ``f_d = m dv/dt - f_n`` (:mod:`ndp_cli.labels.forces`; rotor
thrust from the table's per-rotor thrust, else ``k_t Omega^2`` of its rotor speeds), the first
``settle_taus`` time constants of each segment (and the last, for the zero-phase filter) dropped
while the filter settles. Samples in ground contact (:func:`ndp_cli.labels.contact.ground_contact`,
the rule ``ndp diagnose`` uses too) are not labelled: the floor's reaction is no disturbance to learn.
With an augmented model (``model_file``, e.g. ``augmented_model.toml`` from ``ndp diagnose``) the labels
are the residual beyond it: its effects join ``f_n`` (:mod:`ndp_cli.labels.model`), all but the
downwash, which stays in the labels (it is what the network learns).

Bias: the mean ``f_d`` over hover samples is subtracted per vehicle and flight (the vehicle's
hover samples of all flights when a flight has none). A hover sample is slow (below ``hover_speed_arms_per_s``
arm lengths per second, or four times the velocity noise of the data when that is larger), its
thrust within ``hover_thrust_fraction`` of the weight, at least ``hover_min_height_arms`` arm
lengths above the floor (clear of ground effect) and with no neighbour inside the interaction
region (horizontal distance below ``interaction_radius_arms``, height difference below
``interaction_height_arms`` arm lengths). Every threshold scales with the vehicle; metres
given explicitly override. The manifest says how many samples each criterion kept, and why
none was found when none was.

Output: with neighbours, for each ordered (ego, neighbour) of a flight, features ``[p_n - p_e,
v_n - v_e]`` (world ENU) and the ego's ``f_d``; both directions are kept (the paper's doubling).
Without (one vehicle in every flight), ``f_d`` per sample with the ego's own state and no pair
features. Splits: contiguous time blocks within each flight (default; the same blocks for every
pair, so the doubled samples never straddle train and test), whole flights, or the paper's
per-sample random 75/25.
"""

from __future__ import annotations

import dataclasses
import itertools
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from ndp_cli import tables
from ndp_cli.artifacts import (
    MANIFEST_NAME,
    atomic_dir,
    check_output_dir,
    file_stem,
    make_manifest,
    output_lock,
    sha256_file,
    write_json_atomic,
)
from ndp_cli.errors import InputDataError
from ndp_cli.labels.contact import ContactOptions, ground_contact
from ndp_cli.labels.forces import (
    THRUST_SOURCES,
    disturbance_tustin,
    lagged,
    nominal_force_from_thrusts_W_n,
    rotor_thrusts_n,
    thrust_source,
)
from ndp_cli.labels.limits import (
    MOTOR_LIMIT_HANDLING,
    LimitOptions,
    MotorLimits,
    modelled_thrusts_n,
    motor_limits,
    reach_samples,
    spread,
)
from ndp_cli.labels.model import LabelModel, load_label_model
from ndp_cli.labels.uncertainty import label_floor, robust_sigma
from ndp_cli.logs.flights import FlightDataset, load_flights
from ndp_cli.model.effects import GROUND_HEIGHT_M
from ndp_cli.model.vehicle import Vehicle, load_vehicle

STAGE = "label"
LABEL_TABLE_NAME = "labels.parquet"
SPLITS = ("blocks", "flights", "random")
BIAS_SOURCES = ("hover", "apart")
THRUST_LAG_GRID_S = tuple(0.01 * k for k in range(16))  # "auto" tries these (s)
THRUST_LAG_TOLERANCE = 0.02  # "auto" takes the shortest lag whose spread is within this share of the least
# Label filter time constant in sample periods: 10 keeps the velocity noise (sigma 0.01 m/s) in the causal
# label near 0.1 N; the differentiator's own default (4) is for low-noise signals.
LABEL_TAU_SAMPLES = 10.0
HOVER_NOISE_FACTOR = 4.0  # a hover sample's speed may reach this many velocity-noise sigmas


@dataclasses.dataclass(frozen=True)
class LabelOptions:
    tau_s: float | None = None  # None: LABEL_TAU_SAMPLES sample periods
    zero_phase: bool = False
    split: str = "blocks"
    test_fraction: float = 0.25
    block_s: float = 10.0
    seed: int = 0
    hover_speed_mps: float | None = None  # None: hover_speed_arms_per_s (or the data's noise, when larger)
    hover_speed_arms_per_s: float = 1.0
    hover_thrust_fraction: float = 0.2  # collective thrust within this fraction of the weight
    hover_min_height_m: float | None = None  # None: hover_min_height_arms
    hover_min_height_arms: float = 4.0  # ground effect has faded to a fraction of a percent (4 rotor radii and more)
    contact: ContactOptions = ContactOptions()
    interaction_radius_m: float | None = None  # None: interaction_radius_arms
    interaction_radius_arms: float = 6.0  # 0.8 m on the paper's vehicle
    interaction_height_m: float | None = None  # None: interaction_height_arms
    interaction_height_arms: float = 15.0  # 2 m on the paper's vehicle
    settle_taus: float = 5.0
    plots: bool = True
    # The motors' (and the state estimate's) lag behind rotor thrusts that come from motor commands: the thrusts
    # pass a first-order lag of this time constant (s) before they meet the motion; "auto": per vehicle and flight
    # the lag of THRUST_LAG_GRID_S giving the least spread of f_d,z. 0 for measured rotor speeds.
    thrust_lag_s: float | str = 0.0
    # Samples with a motor at its command limit (ndp_cli.labels.limits): "model" (no thrust from a motor at its
    # floor; the top flagged), "drop" (left out of the labels) or "keep" (flagged); at_motor_limit says which
    motor_limits: str = "model"
    limits: LimitOptions = LimitOptions()
    # The bias removed per vehicle and flight: the mean over its hover samples ("hover"), or over every sample
    # with no neighbour in the interaction region and no motor at a limit ("apart": flights that never hover)
    bias: str = "hover"


@dataclasses.dataclass(frozen=True)
class LabelResult:
    out: Path
    labels: pd.DataFrame
    manifest: dict[str, Any]
    forces: pd.DataFrame  # per vehicle sample: vehicle, flight, t_s, fdx_n.. (bias removed), p, v


@dataclasses.dataclass(frozen=True)
class _Scale:
    """The options' thresholds in metres for one vehicle."""

    hover_speed_mps: float | None
    hover_min_height_m: float
    interaction_radius_m: float
    interaction_height_m: float

    @classmethod
    def of(cls, o: LabelOptions, v: Vehicle) -> _Scale:
        arm = v.arm_length_m
        return cls(
            o.hover_speed_mps,
            o.hover_min_height_m if o.hover_min_height_m is not None else o.hover_min_height_arms * arm,
            o.interaction_radius_m if o.interaction_radius_m is not None else o.interaction_radius_arms * arm,
            o.interaction_height_m if o.interaction_height_m is not None else o.interaction_height_arms * arm,
        )


def _interaction(dp: np.ndarray, sc: _Scale) -> np.ndarray:
    return (np.hypot(dp[:, 0], dp[:, 1]) < sc.interaction_radius_m) & (np.abs(dp[:, 2]) < sc.interaction_height_m)


def _velocity_noise_mps(rows: pd.DataFrame) -> float:
    """White-noise sigma of the velocity (m/s), from its sample-to-sample differences (largest axis)."""
    v = rows[list(tables.VELOCITY)].to_numpy(float)
    dv = np.diff(v, axis=0)
    dv = dv[np.all(np.isfinite(dv), axis=1)]
    if len(dv) < 10:
        return 0.0
    # second differences remove the smooth motion; their sigma is sqrt(6) times the noise sigma
    d2 = np.diff(dv, axis=0)
    return float(np.max(robust_sigma(d2)) / np.sqrt(6.0))


def _pieces(rows: pd.DataFrame, vehicle: Vehicle, o: LabelOptions, source: Path, model: LabelModel | None,
            thrust_lag_s: float) -> tuple[list[pd.DataFrame], float, float]:
    """The labels of every evenly sampled piece of one vehicle's rows, the filter's tau and its removed delay."""
    out = []
    tau = removed = 0.0
    for _, seg in rows.groupby("segment", sort=True):
        seg = seg[seg["_ok"].to_numpy()]
        # thrust gaps leave NaN rows: split there too so every piece is evenly sampled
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
            thrusts = lagged(part["t_s"].to_numpy(), part[[f"_rotor{i}" for i in range(4)]].to_numpy(), thrust_lag_s)
            f_n = nominal_force_from_thrusts_W_n(q, thrusts, vehicle)
            if model is not None:  # the augmented model's effects are part of the model, not of the label
                f_n = f_n + model.force_W(part, thrusts, source)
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
            frame["thrust_n"] = thrusts.sum(axis=1)[keep]
            limit = part["_limit"].to_numpy()
            if o.motor_limits == "drop":  # the label filter carries a sample's thrust error this far
                limit = spread(limit, reach_samples(tau_s, period, o.limits))
            frame["at_motor_limit"] = limit[keep]
            out.append(frame)
    return out, tau, removed


def _modelled_thrusts(rows: pd.DataFrame, vehicle: Vehicle, o: LabelOptions) -> tuple[np.ndarray, MotorLimits]:
    """(n, 4) rotor thrusts (N) of one vehicle's sorted rows as the labels model them, and its motor limits."""
    thrusts = rotor_thrusts_n(rows, vehicle)
    limits = motor_limits(rows, thrusts, o.limits)
    if o.motor_limits == "model":
        thrusts = modelled_thrusts_n(thrusts, limits)
    return thrusts, limits


def _vehicle_forces(
    rows: pd.DataFrame, ns: str, vehicle: Vehicle, o: LabelOptions, source: Path, model: LabelModel | None = None
) -> tuple[pd.DataFrame, float, float]:
    """Disturbance (bias not yet removed) of one vehicle in one flight; returns it, tau and the removed delay."""
    rows = rows.sort_values("t_s").drop_duplicates("t_s")
    src = thrust_source(rows)
    if src is None:
        raise InputDataError(
            f"vehicle '{ns}' has no rotor speeds or rotor thrusts (rotor1_krpm.. / rotor1_thrust_n..): the log had "
            "no ESC data (mavros esc_status / PX4 esc_status), no per-rotor thrust, and no motor commands with a "
            "[thrust_curve] in the vehicle file given to 'ndp ingest'; the nominal thrust needs one of them",
            path=source,
        )
    thrusts_all, limits = _modelled_thrusts(rows, vehicle, o)
    contact = ground_contact(
        rows["t_s"].to_numpy(), rows[list(tables.POSITION)].to_numpy(), rows[list(tables.VELOCITY)].to_numpy(),
        np.nansum(thrusts_all, axis=1), vehicle, o.contact,
    )
    in_contact = pd.Series(contact != 0, index=rows["t_s"].to_numpy())
    rows = rows.assign(_thrust=np.nansum(thrusts_all, axis=1), _ok=np.all(np.isfinite(thrusts_all), axis=1),
                       _limit=limits.at_limit if o.motor_limits != "model" else limits.top,
                       **{f"_rotor{i}": thrusts_all[:, i] for i in range(4)})
    lags = THRUST_LAG_GRID_S if o.thrust_lag_s == "auto" else (float(o.thrust_lag_s),)
    tried = []
    for lag in lags:
        out, tau, removed = _pieces(rows, vehicle, o, source, model, lag)
        spread_z = robust_sigma(np.concatenate([f["fdz_n"].to_numpy() for f in out])[:, None])[0] if out else np.inf
        tried.append((float(spread_z), lag, out, tau, removed))
    least = min(r[0] for r in tried)  # the shortest lag within THRUST_LAG_TOLERANCE of the least spread
    spread_z, lag, out, tau, removed = next(r for r in tried if r[0] <= least * (1.0 + THRUST_LAG_TOLERANCE))
    if not out:
        raise InputDataError(f"vehicle '{ns}': no segment long enough to label", path=source)
    frame = pd.concat(out, ignore_index=True)
    frame.insert(0, "vehicle", ns)
    on_ground = in_contact.reindex(frame["t_s"].to_numpy(), fill_value=False).to_numpy(dtype=bool)
    frame = frame[~on_ground].reset_index(drop=True)
    flagged = frame["at_motor_limit"].to_numpy()
    frame.attrs["motor_limits"] = limits.summary() | {
        "flagged_samples": int(flagged.sum()), "labelled_samples": int(len(flagged)),
        ("dropped_samples" if o.motor_limits == "drop" else "kept_flagged_samples"): int(flagged.sum())}
    frame.attrs["on_ground_samples"] = int(on_ground.sum())
    frame.attrs["thrust_source"] = src
    frame.attrs["thrust_lag"] = {"thrust_lag_s": lag, "how": "as given" if len(lags) == 1 else (
        f"the shortest lag of {lags[0]:g} .. {lags[-1]:g} s whose spread of f_d,z ({spread_z * 1e3:.2f} mN, robust "
        f"sigma) is within {THRUST_LAG_TOLERANCE:.0%} of the least")}
    frame.attrs["velocity_noise_mps"] = _velocity_noise_mps(rows)
    return frame, tau, removed


@dataclasses.dataclass(frozen=True)
class ThrustModel:
    """The rotor thrusts the labels put in the nominal model of one vehicle in one flight."""

    t_s: np.ndarray  # (n,) the vehicle's rows, sorted, one per time
    thrusts_n: np.ndarray  # (n, 4) the map's rotor thrusts (N), none from a motor at its floor ("model" handling)
    flagged: np.ndarray  # (n,) the samples the labels flag as at a motor limit
    thrust_lag_s: float  # the lag the thrusts pass before they meet the motion (fitted under "auto")
    how: str
    floor_samples: int = 0  # samples with a motor at its floor


def thrust_model(rows: pd.DataFrame, ns: str, vehicle: Vehicle, source: Path,
                 o: LabelOptions = LabelOptions(zero_phase=True, thrust_lag_s="auto", plots=False)) -> ThrustModel:
    """The labels' thrust model for one vehicle's rows of one flight: its motor limits handled as ``o`` says and
    its thrust lag as the labels choose it (fitted on the labels' spread under ``"auto"``)."""
    rows = rows.sort_values("t_s").drop_duplicates("t_s")
    thrusts, limits = _modelled_thrusts(rows, vehicle, o)
    forces, _, _ = _vehicle_forces(rows, ns, vehicle, o, source)
    lag = forces.attrs["thrust_lag"]
    return ThrustModel(rows["t_s"].to_numpy(float), thrusts, limits.top if o.motor_limits == "model"
                       else limits.at_limit, float(lag["thrust_lag_s"]), str(lag["how"]), int(limits.floor.sum()))


def _check_columns(table: pd.DataFrame, source: Path) -> None:
    """Refuse a flight table whose state columns are NaN throughout for a vehicle (nothing could be labelled)."""
    if table.empty:
        raise InputDataError("the flight table has no rows; re-run 'ndp ingest'", path=source)
    state = list(tables.POSITION + tables.VELOCITY + tables.QUATERNION)
    for ns, rows in table.groupby("vehicle", sort=True):
        t = rows["t_s"].to_numpy(dtype=float)
        if not np.isfinite(t).all():
            raise InputDataError(f"vehicle '{ns}': t_s is not finite on {int((~np.isfinite(t)).sum())} of {len(t)} "
                                 "rows; expected the time of every row (re-run 'ndp ingest')", path=source, field="t_s")
        empty = [c for c in state if c in rows.columns and not np.isfinite(rows[c].to_numpy(dtype=float)).any()]
        if empty:
            raise InputDataError(
                f"vehicle '{ns}': no finite value in {', '.join(empty)} ({len(rows)} rows); "
                "re-run 'ndp ingest' on a log with that state",
                path=source,
                field=empty[0],
            )


def _isolated(f: pd.DataFrame, others: list[pd.DataFrame], sc: _Scale) -> np.ndarray:
    """Samples of ``f`` with every neighbour known and none inside the interaction region."""
    isolated = np.ones(len(f), dtype=bool)
    p = f.set_index("t_s")[list(tables.POSITION)]
    for other in others:
        q = other.set_index("t_s")[list(tables.POSITION)].reindex(p.index)
        dp = (q - p).to_numpy()
        near = _interaction(np.nan_to_num(dp, nan=np.inf), sc)
        isolated &= ~near & np.all(np.isfinite(dp), axis=1)  # the neighbour's place must be known
    return isolated


def _apart(f: pd.DataFrame, others: list[pd.DataFrame], sc: _Scale) -> tuple[np.ndarray, dict[str, Any]]:
    """Samples with no neighbour in the interaction region and no motor at a limit, with their count."""
    keep = _isolated(f, others, sc) & ~f["at_motor_limit"].to_numpy(dtype=bool)
    info = {"labelled_samples": len(f), "criteria": [{"criterion": "no neighbour in the interaction region and no "
                                                      "motor at a command limit", "alone": int(keep.sum()),
                                                      "together": int(keep.sum())}]}
    if not keep.any():
        info["why_none"] = f"of {len(f)} labelled samples, none is apart from every neighbour and within its limits"
    return keep, info


def _hover(f: pd.DataFrame, others: list[pd.DataFrame], vehicle: Vehicle, o: LabelOptions,
           sc: _Scale) -> tuple[np.ndarray, dict[str, Any]]:
    """Which labelled samples of one vehicle in one flight are hover samples, with the count each criterion kept."""
    noise = f.attrs.get("velocity_noise_mps", 0.0)
    v_max = sc.hover_speed_mps if sc.hover_speed_mps is not None else max(
        o.hover_speed_arms_per_s * vehicle.arm_length_m, HOVER_NOISE_FACTOR * noise)
    speed = np.linalg.norm(f[list(tables.VELOCITY)].to_numpy(), axis=1)
    criteria = [
        (f"slower than {v_max:.3g} m/s", speed < v_max),
        (f"thrust within {o.hover_thrust_fraction:.0%} of the weight",
         np.abs(f["thrust_n"].to_numpy() / vehicle.weight_n - 1.0) < o.hover_thrust_fraction),
        (f"at least {sc.hover_min_height_m:.3g} m above the floor", f["height_m"].to_numpy() >= sc.hover_min_height_m),
    ]
    isolated = _isolated(f, others, sc)
    if others:
        criteria.append((f"no neighbour within {sc.interaction_radius_m:.3g} m horizontally and "
                         f"{sc.interaction_height_m:.3g} m vertically", isolated))
    limited = f["at_motor_limit"].to_numpy(dtype=bool)
    if limited.any():
        criteria.append(("no motor at a command limit", ~limited))
    keep = np.ones(len(f), dtype=bool)
    counts = []
    for name, mask in criteria:
        keep &= mask
        counts.append({"criterion": name, "alone": int(mask.sum()), "together": int(keep.sum())})
    info = {"labelled_samples": len(f), "hover_speed_mps": v_max, "velocity_noise_mps": noise, "criteria": counts}
    if not keep.any():
        if len(f) == 0:
            info["why_none"] = "no labelled sample"
        else:
            first = next(c for c in counts if c["together"] == 0)
            prior = counts.index(first)
            before = counts[prior - 1]["together"] if prior else len(f)
            info["why_none"] = (f"of {len(f)} labelled samples, {before} passed the earlier criteria and none of them "
                                f"was {first['criterion']} ({first['alone']} samples alone were)")
    return keep, info


def _assign_split(keys: pd.DataFrame, o: LabelOptions, starts: dict[int, float]) -> tuple[np.ndarray, dict[str, Any]]:
    """Train/test per row of ``keys`` (columns ``flight``, ``t_s``); blocks never span two flights."""
    rng = np.random.default_rng(o.seed)
    flight = keys[tables.FLIGHT].to_numpy()
    if o.split == "random":
        test = rng.random(len(keys)) < o.test_fraction
        return np.where(test, "test", "train"), {"method": "random", "test_fraction": o.test_fraction, "seed": o.seed}
    if o.split == "flights":
        flights = np.unique(flight)
        n_test = max(1, int(round(o.test_fraction * len(flights)))) if len(flights) > 1 else 0
        test_flights = rng.choice(flights, size=n_test, replace=False) if n_test else np.array([], dtype=np.int64)
        info = {"method": "flights", "test_fraction": o.test_fraction, "seed": o.seed, "flights": int(len(flights)),
                "test_flights": sorted(int(f) for f in test_flights)}
        return np.where(np.isin(flight, test_flights), "test", "train"), info
    t0 = np.array([starts[int(k)] for k in flight]) if len(flight) else np.zeros(0)
    block = np.floor((keys["t_s"].to_numpy() - t0) / o.block_s).astype(np.int64)
    pairs = np.stack([flight.astype(np.int64), block], axis=1)
    blocks = np.unique(pairs, axis=0) if len(pairs) else np.zeros((0, 2), np.int64)
    n_test = max(1, int(round(o.test_fraction * len(blocks)))) if len(blocks) > 1 else 0
    chosen = blocks[rng.choice(len(blocks), size=n_test, replace=False)] if n_test else np.zeros((0, 2), np.int64)
    code = pairs[:, 0] * 1_000_000_007 + pairs[:, 1]
    test = np.isin(code, chosen[:, 0] * 1_000_000_007 + chosen[:, 1])
    info = {
        "method": "blocks",
        "block_s": o.block_s,
        "test_fraction": o.test_fraction,
        "seed": o.seed,
        "blocks": int(len(blocks)),
        "test_blocks": sorted([int(f), int(b)] for f, b in chosen) if len(starts) > 1 else sorted(
            int(b) for b in chosen[:, 1]),
    }
    return np.where(test, "test", "train"), info


def _unique(name: str, used: set[str]) -> str:
    """``name``, or ``name-2``, ``name-3``, ... when it is taken; the result is added to ``used``."""
    k, candidate = 1, name
    while candidate in used:
        k += 1
        candidate = f"{name}-{k}"
    used.add(candidate)
    return candidate


def _plot(path: Path, rows: pd.DataFrame, ego: str, nb: str | None) -> None:
    """One figure of a vehicle's (pair's) labels; the names are shown as plain text (no mathtext)."""
    ego = ego.replace("$", r"\$")
    nb = None if nb is None else nb.replace("$", r"\$")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(10, 4))
    if nb is None:
        for c, colour in zip(tables.DISTURBANCE_FORCE, ("tab:red", "tab:green", "tab:blue"), strict=True):
            ax.plot(rows["t_s"], rows[c], lw=0.8, color=colour, label=c)
        ax.set_ylabel("f_d (N, world ENU)")
        ax.legend(loc="upper right", fontsize=8)
        ax.set_title(f"disturbance on {ego}")
    else:
        ax.plot(rows["t_s"], rows["fdz_n"], lw=0.8, color="tab:blue", label=f"f_d,z on {ego}")
        ax.set_ylabel("f_d,z (N)", color="tab:blue")
        ax2 = ax.twinx()
        ax2.plot(rows["t_s"], rows["dpz_m"], lw=0.8, color="tab:orange", label=f"{nb} height above {ego}")
        ax2.set_ylabel(f"z_{nb} - z_{ego} (m)", color="tab:orange")
        ax.set_title(f"disturbance on {ego} with neighbour {nb}")
    ax.set_xlabel("t (s)")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def _remove_bias(forces: dict[tuple[int, str], pd.DataFrame], vehicle: Vehicle, o: LabelOptions,
                 sc: _Scale) -> dict[str, dict[str, Any]]:
    """Subtract the hover bias per vehicle and flight (the vehicle's pooled hover when a flight has none)."""
    masks, infos = {}, {}
    for (flight, ns), f in forces.items():
        others = [g for (fl, other), g in forces.items() if fl == flight and other != ns]
        if o.bias == "apart":
            masks[(flight, ns)], infos[(flight, ns)] = _apart(f, others, sc)
        else:
            masks[(flight, ns)], infos[(flight, ns)] = _hover(f, others, vehicle, o, sc)
    cols = list(tables.DISTURBANCE_FORCE)
    out: dict[str, dict[str, Any]] = {}
    for ns in sorted({k[1] for k in forces}):
        keys = sorted(k for k in forces if k[1] == ns)
        pooled = [forces[k].loc[masks[k], cols].to_numpy() for k in keys]
        pooled_all = np.concatenate(pooled) if pooled else np.zeros((0, 3))
        per_flight = {}
        for k in keys:
            f, mask, info = forces[k], masks[k], infos[k]
            what = "hover samples" if o.bias == "hover" else "samples apart from every neighbour"
            if mask.any():
                b, how = f.loc[mask, cols].mean().to_numpy(), f"from this flight's {what}"
            elif len(pooled_all):
                b, how = pooled_all.mean(axis=0), f"from the vehicle's {what} in its other flights"
            else:
                b, how = np.zeros(3), "none removed: no hover sample in any flight"
            forces[k].loc[:, cols] = f[cols].to_numpy() - b
            per_flight[str(k[0])] = {"bias_n": b.tolist(), "samples": int(mask.sum()), "source": how,
                                     "on_ground_samples_dropped": f.attrs.get("on_ground_samples", 0),
                                     "motor_limits": f.attrs.get("motor_limits", {}),
                                     "thrust_lag": f.attrs.get("thrust_lag", {}), o.bias: info}
        first = per_flight[str(keys[0][0])]
        out[ns] = {
            "bias_n": first["bias_n"],
            "samples": int(sum(v["samples"] for v in per_flight.values())),
            "removed": bool(len(pooled_all)),
            "on_ground_samples_dropped": int(sum(v["on_ground_samples_dropped"] for v in per_flight.values())),
            "thrust_source": THRUST_SOURCES[forces[keys[0]].attrs["thrust_source"]],
            "flights": per_flight,
        }
        limited = [v["motor_limits"] for v in per_flight.values() if v["motor_limits"]]
        out[ns]["motor_limits"] = {key: int(sum(v.get(key, 0) for v in limited)) for key in (
            "labelled_samples", "floor_samples", "top_samples", "flagged_samples")}
        if not len(pooled_all):
            out[ns]["why_no_hover"] = "; ".join(
                f"flight {fl}: {v[o.bias].get('why_none', '')}" for fl, v in per_flight.items())
    return out


def _floors(forces: dict[tuple[int, str], pd.DataFrame], sc: _Scale) -> dict[str, dict[str, Any]]:
    """Each vehicle's label floor per flight (:mod:`ndp_cli.labels.uncertainty`); sets ``fd_sigma_n``."""
    out: dict[str, dict[str, Any]] = {}
    for (flight, ns), f in sorted(forces.items()):
        others = [g for (fl, other), g in forces.items() if fl == flight and other != ns]
        limit = f["at_motor_limit"].to_numpy(dtype=bool)
        floor = label_floor(f[list(tables.DISTURBANCE_FORCE)].to_numpy(), f["thrust_n"].to_numpy(),
                            _isolated(f, others, sc), limit)
        f["fd_sigma_n"] = floor.sigma_n(f["thrust_n"].to_numpy(), limit)
        out.setdefault(ns, {})[str(flight)] = floor.to_dict()
    return out


def _pairs(forces: dict[tuple[int, str], pd.DataFrame], flights: list[int]) -> tuple[list[pd.DataFrame], int]:
    """Rows of every ordered (ego, neighbour) of each flight, at the times where the ego's every neighbour is
    known (a vehicle's force is the sum over all of them), and how many ego samples lacked one."""
    rows = []
    incomplete = 0
    for flight in flights:
        names = sorted(ns for fl, ns in forces if fl == flight)
        if len(names) < 2:
            continue
        times = {ns: pd.Index(forces[(flight, ns)]["t_s"]) for ns in names}
        complete = {}
        for ego in names:
            known = times[ego]
            for nb in names:
                if nb != ego:
                    known = known.intersection(times[nb])
            complete[ego] = known
            if len(names) > 2:
                incomplete += len(times[ego]) - len(known)
        for ego, nb in itertools.permutations(names, 2):
            e = forces[(flight, ego)].set_index("t_s")
            e = e.loc[e.index.isin(complete[ego])]
            n = forces[(flight, nb)].set_index("t_s")
            joined = e.join(n[list(tables.POSITION + tables.VELOCITY)].add_suffix("_nb"), how="inner")
            if joined.empty:
                continue
            pair = pd.DataFrame({"t_s": joined.index.to_numpy(), "vehicle": ego, "neighbor": nb})
            pair[tables.FLIGHT] = np.int64(flight)
            for rel, col in zip(tables.REL_POSITION + tables.REL_VELOCITY, tables.POSITION + tables.VELOCITY,
                                strict=True):
                pair[rel] = joined[f"{col}_nb"].to_numpy() - joined[col].to_numpy()
            for col in tables.LABEL_EGO_STATE + tables.DISTURBANCE_FORCE + tables.LABEL_QUALITY:
                pair[col] = joined[col].to_numpy()
            rows.append(pair)
    return rows, incomplete


def _singles(forces: dict[tuple[int, str], pd.DataFrame], flights: list[int], with_pairs: bool) -> list[pd.DataFrame]:
    """Rows of the vehicles that fly alone (every vehicle when no flight has two)."""
    rows = []
    for flight in flights:
        names = sorted(ns for fl, ns in forces if fl == flight)
        if with_pairs and len(names) > 1:
            continue
        for ns in names:
            f = forces[(flight, ns)]
            one = pd.DataFrame({"t_s": f["t_s"].to_numpy(), "vehicle": ns})
            one[tables.FLIGHT] = np.int64(flight)
            if with_pairs:  # alone in this flight, in a table of pairs: no neighbour, no pair features
                one["neighbor"] = ""
                for c in tables.LABEL_FEATURES:
                    one[c] = np.nan
            for c in tables.LABEL_EGO_STATE + tables.DISTURBANCE_FORCE + tables.LABEL_QUALITY:
                one[c] = f[c].to_numpy()
            rows.append(one)
    return rows


def _columns(with_pairs: bool, several_flights: bool) -> list[str]:
    flight = [tables.FLIGHT] if several_flights else []
    if with_pairs:
        return (["t_s", "vehicle", "neighbor", *flight] + list(tables.LABEL_FEATURES) + list(tables.LABEL_EGO_STATE)
                + list(tables.LABEL_TARGETS) + ["split"] + list(tables.LABEL_QUALITY))
    return (["t_s", "vehicle", *flight] + list(tables.LABEL_EGO_STATE) + list(tables.LABEL_TARGETS) + ["split"]
            + list(tables.LABEL_QUALITY))


def label(
    flight_dir: str | Path | Sequence[str | Path],
    out: str | Path,
    vehicle_file: str | Path | None = None,
    options: LabelOptions = LabelOptions(),
    *,
    overwrite: bool = False,
    model_file: str | Path | None = None,
) -> LabelResult:
    """Label the flights in ``flight_dir`` (one or more ingest folders, or a folder of them); write ``out/``.

    ``model_file``: an augmented vehicle file whose effects (but the downwash) are subtracted from the labels.
    """
    o = options
    if o.split not in SPLITS:
        raise InputDataError(f"unknown split '{o.split}'; expected one of {list(SPLITS)}", field="split")
    if not 0 < o.test_fraction < 1:
        raise InputDataError("test fraction must be in (0, 1)", field="test_fraction")
    if not (np.isfinite(o.block_s) and o.block_s > 0):
        raise InputDataError(f"block length must be a positive number of seconds, got {o.block_s}", field="block_s")
    if not isinstance(o.seed, int) or o.seed < 0:
        raise InputDataError(f"the seed must be an integer >= 0, got {o.seed}", field="seed")
    if o.motor_limits not in MOTOR_LIMIT_HANDLING:
        raise InputDataError(f"unknown motor-limit handling '{o.motor_limits}'; expected one of "
                             f"{list(MOTOR_LIMIT_HANDLING)}", field="motor_limits")
    if o.thrust_lag_s != "auto" and (isinstance(o.thrust_lag_s, (str, bool)) or not (
            np.isfinite(o.thrust_lag_s) and 0 <= o.thrust_lag_s <= 1.0)):
        raise InputDataError(f"the thrust lag must be 'auto' or a number of seconds in [0, 1], got {o.thrust_lag_s!r}",
                             field="thrust_lag_s")
    if o.bias not in BIAS_SOURCES:
        raise InputDataError(f"unknown bias source '{o.bias}'; expected one of {list(BIAS_SOURCES)}", field="bias")
    if o.tau_s is not None and not (np.isfinite(o.tau_s) and o.tau_s >= 0):
        raise InputDataError(f"time constant must be a number of seconds >= 0 (0: central differences), "
                             f"got {o.tau_s}", field="tau_s")
    paths = [Path(flight_dir)] if isinstance(flight_dir, (str, Path)) else [Path(p) for p in flight_dir]
    if not paths:
        raise InputDataError("no flight folders given")
    out = Path(out)
    check_output_dir(out, [*paths, vehicle_file, model_file], stage=STAGE, overwrite=overwrite)
    with output_lock(out, STAGE):
        return _label(paths, out, vehicle_file, o, overwrite, model_file)


def _label(paths: list[Path], out: Path, vehicle_file: str | Path | None, o: LabelOptions, overwrite: bool,
           model_file: str | Path | None) -> LabelResult:
    """:func:`label` after its options are checked, under the output's lock."""
    model = load_label_model(model_file, vehicle_file) if model_file is not None else None
    vehicle = model.vehicle if model is not None else load_vehicle(vehicle_file)
    data: FlightDataset = load_flights(paths)
    table = data.table
    source = paths[0] if len(paths) == 1 else Path(data.flights[0]["table"])
    _check_columns(table, source)
    sc = _Scale.of(o, vehicle)

    forces: dict[tuple[int, str], pd.DataFrame] = {}
    taus: dict[str, float] = {}
    removed: dict[str, float] = {}
    flights = sorted(int(f) for f in table[tables.FLIGHT].unique())
    for flight in flights:
        rows_f = table[table[tables.FLIGHT] == flight]
        src = Path(data.flights[flight]["table"])
        for ns in sorted(rows_f["vehicle"].unique()):
            f, taus[ns], removed[ns] = _vehicle_forces(rows_f[rows_f["vehicle"] == ns], ns, vehicle, o, src, model)
            f.insert(1, tables.FLIGHT, np.int64(flight))
            forces[(flight, ns)] = f
    bias = _remove_bias(forces, vehicle, o, sc)
    floors = _floors(forces, sc)

    with_pairs = any(len({ns for fl, ns in forces if fl == flight}) > 1 for flight in flights)
    pairs, incomplete = _pairs(forces, flights)
    parts = pairs + _singles(forces, flights, with_pairs)
    if not parts:
        raise InputDataError("no vehicle has labelled samples", path=source)
    labels = pd.concat(parts, ignore_index=True)
    ok = np.all(np.isfinite(labels[list(tables.LABEL_TARGETS)].to_numpy(float)), axis=1)
    if o.motor_limits == "drop":  # out of the labels; a neighbour at its limit still gives its place
        ok &= ~labels["at_motor_limit"].to_numpy(dtype=bool)
    if with_pairs:
        paired = labels["neighbor"].to_numpy() != ""
        ok &= ~paired | np.all(np.isfinite(labels[list(tables.LABEL_FEATURES)].to_numpy(float)), axis=1)
    labels = labels[ok]
    if labels.empty:
        what = "pair's features or forces" if with_pairs else "sample's forces"
        raise InputDataError(f"no finite labelled sample: every {what} are NaN", path=source)
    starts = {k: float(table.loc[table[tables.FLIGHT] == k, "t_s"].min()) for k in flights}
    split, split_info = _assign_split(labels[[tables.FLIGHT, "t_s"]], o, starts)
    labels = labels.assign(split=split).reset_index(drop=True)
    labels = labels[_columns(with_pairs, len(flights) > 1)]
    for part in ("train", "test"):
        if not (labels.split == part).any():
            raise InputDataError(
                f"the {o.split} split leaves no {part} rows ({len(labels)} samples"
                + (f", {split_info['blocks']} block(s) of {o.block_s:g} s" if o.split == "blocks" else "")
                + (f", {split_info['flights']} flight(s)" if o.split == "flights" else "")
                + "); use a shorter --block-s, another --test-fraction or a longer flight",
                path=source,
            )

    if with_pairs:
        rows = {f"{e}->{n}": int(((labels.vehicle == e) & (labels.neighbor == n)).sum())
                for e, n in sorted({(e, n) for e, n in zip(labels.vehicle, labels.neighbor, strict=True) if n})}
        rows |= {f"{ns} (alone)": int(((labels.vehicle == ns) & (labels.neighbor == "")).sum())
                 for ns in sorted(set(labels.vehicle[labels.neighbor == ""]))}
    else:
        rows = {ns: int((labels.vehicle == ns).sum()) for ns in sorted(labels.vehicle.unique())}
    manifest = make_manifest(
        STAGE,
        tables.LABEL_TABLE_SCHEMA_VERSION,
        inputs=list(data.table_files) + [Path(p) for p in (vehicle_file, model_file) if p],
        parameters={k: v for k, v in dataclasses.asdict(o).items()},
        thresholds=dataclasses.asdict(sc) | {"contact": o.contact.resolved(vehicle)},
        table=LABEL_TABLE_NAME,
        columns=list(labels.columns),
        kind="pairs" if with_pairs else "single-vehicle",
        features=list(tables.LABEL_FEATURES) if with_pairs else [],
        targets=list(tables.LABEL_TARGETS),
        units={"dp": "m", "dv": "m/s", "fd": "N", "p": "m", "v": "m/s",
               "frame": "world ENU; dp, dv neighbour minus ego; p, v the ego's"},
        flight_dir=str(paths[0]) if len(paths) == 1 else [str(p) for p in paths],
        flight_table_sha256=sha256_file(data.table_files[0]) if len(data.table_files) == 1 else [
            sha256_file(p) for p in data.table_files],
        flights=list(data.flights),
        vehicle_file=None if vehicle_file is None else {"path": str(vehicle_file), "sha256": sha256_file(vehicle_file)},
        model=None if model is None else model.manifest(),
        differentiator={
            "method": "tustin s/(tau s + 1)" + (" zero-phase (forward-backward)" if o.zero_phase else " causal"),
            "tau_s": taus,
            "removed_delay_s": removed,
        },
        bias=bias,
        motor_limits={"handling": o.motor_limits, "per_vehicle": {ns: b["motor_limits"] for ns, b in bias.items()}},
        incomplete_ego_samples=incomplete,
        label_floor=floors,
        split=split_info,
        rows=rows,
        rows_by_split={s: int((labels.split == s).sum()) for s in ("train", "test")},
    )
    with atomic_dir(out, [*paths, vehicle_file, model_file], stage=STAGE, overwrite=overwrite) as tmp:
        labels.to_parquet(tmp / LABEL_TABLE_NAME, index=False)
        if o.plots:
            (tmp / "plots").mkdir()
            several = len(flights) > 1
            with_flight = labels if several else labels.assign(**{tables.FLIGHT: 0})
            neighbor = with_flight["neighbor"] if with_pairs else ""
            used: set[str] = set()
            for (flight, ego, nb), rows_k in with_flight.assign(neighbor=neighbor).groupby(
                    [tables.FLIGHT, "vehicle", "neighbor"]):
                name = (f"flight{flight}_" if several else "") + file_stem(ego) + (f"_{file_stem(nb)}" if nb else "")
                _plot(tmp / "plots" / f"{_unique(name, used)}.png", rows_k, ego, nb or None)
        write_json_atomic(tmp / MANIFEST_NAME, manifest)
    all_forces = pd.concat(forces.values(), ignore_index=True)
    return LabelResult(out, labels, manifest, all_forces)
