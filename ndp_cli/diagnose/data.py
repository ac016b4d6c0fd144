"""Flight tables in, contiguous pieces out: what the diagnosis fits and replays.

A flight table (``ndp ingest``'s parquet, columns of :mod:`ndp_cli.tables`) is
split per vehicle and segment, and again wherever samples are missing, into
evenly sampled pieces. Each piece carries its neighbour's relative position
(world ENU, neighbour minus ego), interpolated from the same table onto the
ego vehicle's clock.

Samples where a vehicle is on the floor or touching it are left out
(:func:`ndp_cli.labels.contact.ground_contact`, the same rule ``ndp label`` uses):
the nominal model knows no floor reaction.

Several flight tables (or a folder of them, :mod:`ndp_cli.logs.flights`) are read as one
dataset; pieces and neighbours never cross a flight. A table with per-rotor thrust
(``rotor{i}_thrust_n``) instead of rotor speeds is read as the rotor speeds that give that
thrust through the vehicle's ``k_t`` (so the nominal model reproduces it exactly).
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pandas as pd

from ndp_cli import tables as T
from ndp_cli.errors import InputDataError
from ndp_cli.labels.contact import CONTACT_REASONS, ContactOptions, ground_contact, split_even
from ndp_cli.labels.forces import lagged
from ndp_cli.labels.label import ThrustModel, thrust_model
from ndp_cli.model.dynamics import wrench_from_rotor_speeds
from ndp_cli.model.effects import GROUND_HEIGHT_M, EffectInputs
from ndp_cli.model.frames import quat_normalize
from ndp_cli.model.vehicle import Vehicle

GAP_FACTOR = 1.5  # a step this many sample periods long splits a piece


@dataclasses.dataclass(frozen=True)
class Piece:
    vehicle: str
    segment: str
    inputs: EffectInputs
    command_thrust: np.ndarray | None = None  # (n,) the commanded normalized collective thrust, NaN where none
    # (n,) the thrust made as the IMU measures it (m a_z), where the rotors' thrust is their command
    measured_thrust_n: np.ndarray | None = None
    # (n,) a motor at a command limit (ndp_cli.labels.limits, per vehicle and flight): its thrust least certain
    at_motor_limit: np.ndarray | None = None


    @property
    def duration_s(self) -> float:
        return float(self.inputs.t_s[-1] - self.inputs.t_s[0])


@dataclasses.dataclass(frozen=True)
class FlightData:
    path: Path
    table_file: Path
    pieces: tuple[Piece, ...]
    has_rotor_speed: bool
    has_specific_force: bool
    has_battery: bool
    vehicles: tuple[str, ...]  # every vehicle in the table (the diagnosed ones and their potential neighbours)
    dropped_s: float  # time in pieces too short to use
    excluded: dict[str, int] = dataclasses.field(default_factory=dict)  # ground-contact samples left out, by reason
    diagnosed: tuple[str, ...] = ()  # the vehicles whose pieces these are
    rotor_thrust_commanded: bool = False  # the rotors' thrust is their command through a thrust curve, not measured
    # per diagnosed vehicle (and flight): the labels' thrust model (ndp_cli.labels.label.thrust_model), where the
    # table carries motor commands; empty: the rotor thrusts as the table gives them
    thrust_model: dict[str, dict] = dataclasses.field(default_factory=dict)

    @property
    def has_setpoints(self) -> bool:
        return any(p.command_thrust is not None and np.isfinite(p.command_thrust).any() for p in self.pieces)

    @property
    def duration_s(self) -> float:
        return sum(p.duration_s for p in self.pieces)

    @property
    def available(self) -> frozenset[str]:
        have = set()
        if self.has_rotor_speed:
            have.add("rotor_speed")
        if self.has_battery:
            have.add("battery")
        if any("neighbor" in p.inputs.available for p in self.pieces):
            have.add("neighbor")
        return frozenset(have)


def find_flight_table(path: str | Path) -> Path:
    """The parquet file of a flight-table folder (as ``ndp ingest`` writes it) or the file itself."""
    path = Path(path)
    if path.is_file():
        return path
    if not path.is_dir():
        raise InputDataError("no such file or folder; expected a flight table (parquet) or its folder", path=path)
    manifest = path / "manifest.json"
    if manifest.is_file():
        try:
            named = json.loads(manifest.read_text()).get("tables", {})
        except json.JSONDecodeError as exc:
            raise InputDataError(f"unreadable manifest ({exc.msg})", path=manifest) from exc
        if isinstance(named, dict):
            for key in ("flights", "flight"):
                if key in named and (path / named[key]).is_file():
                    return path / named[key]
    files = sorted(path.glob("*.parquet"))
    preferred = [f for f in files if "flight" in f.name]
    if len(preferred) == 1 or (len(files) == 1 and (preferred := files)):
        return preferred[0]
    raise InputDataError(
        f"expected one flight-table parquet (e.g. flights.parquet), found {[f.name for f in files]}", path=path
    )


def read_flight_table(path: str | Path | list[str | Path]) -> tuple[pd.DataFrame, Path]:
    if isinstance(path, (list, tuple)) and len(path) == 1:
        path = path[0]
    if isinstance(path, (list, tuple)) or (Path(path).is_dir() and not (Path(path) / "manifest.json").is_file()
                                           and not list(Path(path).glob("*.parquet"))):
        from ndp_cli.logs.flights import load_flights

        data = load_flights(path if isinstance(path, (list, tuple)) else [path])
        return data.table, data.table_files[0]
    table_file = find_flight_table(path)
    try:
        df = pd.read_parquet(table_file)
    except Exception as exc:  # noqa: BLE001 - pyarrow raises many kinds
        raise InputDataError(f"not a readable parquet table ({type(exc).__name__})", path=table_file) from exc
    for col in T.FLIGHT_REQUIRED:
        if col not in df.columns:
            raise InputDataError(
                f"missing column (a flight table needs {list(T.FLIGHT_REQUIRED)})", path=table_file, field=col
            )
    present = [c for c in T.ROTOR_SPEED if c in df.columns]
    if present and len(present) != 4:
        missing = [c for c in T.ROTOR_SPEED if c not in df.columns]
        raise InputDataError("rotor speeds need all four columns", path=table_file, field=missing[0])
    imu = [c for c in T.SPECIFIC_FORCE if c in df.columns]
    if imu and len(imu) != 3:
        missing = [c for c in T.SPECIFIC_FORCE if c not in df.columns]
        raise InputDataError("IMU specific force needs all three columns", path=table_file, field=missing[0])
    return df, table_file


def _free_runs(slices: list[slice], free: np.ndarray) -> list[slice]:
    """``slices`` cut again wherever ``free`` is False (runs of at least 3 samples)."""
    out = []
    for sl in slices:
        f = free[sl]
        edges = np.flatnonzero(np.diff(np.concatenate([[0], f.astype(np.int8), [0]])))
        for a, b in zip(edges[::2], edges[1::2], strict=True):
            if b - a >= 3:
                out.append(slice(sl.start + a, sl.start + b))
    return out


def _neighbor_dp(df: pd.DataFrame, ego: str, t_s: np.ndarray, p_W: np.ndarray) -> np.ndarray | None:
    """Nearest other vehicle above (else nearest in plan) minus ego, world ENU; NaN where none is logged."""
    others = [v for v in df["vehicle"].unique() if v != ego]
    if not others:
        return None
    best = np.full((len(t_s), 3), np.nan)
    best_score = np.full(len(t_s), np.inf)
    for other in others:
        o = df[df["vehicle"] == other].sort_values("t_s")
        to = o["t_s"].to_numpy(float)
        if len(to) < 2:
            continue
        po = o[list(T.POSITION)].to_numpy(float)
        rel = np.stack([np.interp(t_s, to, po[:, i]) for i in range(3)], axis=-1) - p_W
        # no interpolation across the other vehicle's gaps or outside its log
        idx = np.clip(np.searchsorted(to, t_s), 1, len(to) - 1)
        period = float(np.median(np.diff(to)))
        valid = (t_s >= to[0]) & (t_s <= to[-1]) & (to[idx] - to[idx - 1] <= GAP_FACTOR * period)
        score = np.hypot(rel[:, 0], rel[:, 1]) + np.where(rel[:, 2] > 0, 0.0, 100.0)
        take = valid & (score < best_score)
        best[take], best_score[take] = rel[take], score[take]
    return best


def _motor_limits(vehicle_rows: pd.DataFrame, g: pd.DataFrame) -> np.ndarray:
    """(len(g),) a motor at a command limit, judged over the vehicle's whole flight (its thrust ceiling)."""
    from ndp_cli.labels.limits import motor_limits

    rows = vehicle_rows.sort_values("t_s").drop_duplicates("t_s")
    flags = motor_limits(rows, rows[list(T.ROTOR_THRUST)].to_numpy(float)).at_limit
    return pd.Series(flags, index=rows["t_s"].to_numpy()).reindex(g["t_s"].to_numpy()).fillna(False).to_numpy(bool)


def _on_rows(t_model: np.ndarray, values: np.ndarray, t_s: np.ndarray) -> np.ndarray:
    """``values`` (per time ``t_model``, sorted) on the times ``t_s`` (each one of ``t_model``)."""
    return values[np.clip(np.searchsorted(t_model, t_s), 0, len(t_model) - 1)]


def _labels_thrusts(df: pd.DataFrame, vehicle: Vehicle, table_file: Path,
                    vehicle_name: str | None) -> tuple[pd.DataFrame, dict[tuple, ThrustModel]]:
    """The table with the rotor thrusts of every diagnosed vehicle as the labels model them (a motor at its floor
    makes none); each one's thrust model (its fitted lag), by (flight, vehicle)."""
    models: dict[tuple, ThrustModel] = {}
    thrust = df[list(T.ROTOR_THRUST)].to_numpy(float).copy()
    for (flight, name), rows in df.groupby([T.FLIGHT, "vehicle"], sort=False):
        if vehicle_name is not None and str(name) != vehicle_name:
            continue
        try:
            model = thrust_model(rows, str(name), vehicle, table_file)
        except InputDataError:  # too little of it to label: its thrusts as logged
            continue
        models[(flight, name)] = model
        at = df.index.get_indexer(rows.index)
        thrust[at] = _on_rows(model.t_s, model.thrusts_n, rows["t_s"].to_numpy(float))
    return df.assign(**{c: thrust[:, i] for i, c in enumerate(T.ROTOR_THRUST)}), models


def _rotor_speeds(rows: pd.DataFrame, t_s: np.ndarray, vehicle: Vehicle, model: ThrustModel | None) -> np.ndarray:
    """(n, 4) rotor speeds (kRPM) of one evenly sampled piece; with the labels' thrust model, the speeds of its
    thrusts after its lag (from the piece's start, as the labels' pieces)."""
    if model is None or model.thrust_lag_s <= 0:
        return rows[list(T.ROTOR_SPEED)].to_numpy(float)
    thrust = lagged(t_s, rows[list(T.ROTOR_THRUST)].to_numpy(float), model.thrust_lag_s)
    return np.sqrt(np.clip(thrust, 0.0, None) / vehicle.k_t_n_per_krpm2)


def floor_height_m(t_s: np.ndarray, p_W: np.ndarray, v_W: np.ndarray, thrust_n: np.ndarray | None,
                   vehicle: Vehicle, contact: ContactOptions) -> float:
    """Where a vehicle's frame puts the floor, from the height it rests at (0: the model's ground plane).

    Resting: on rotor thrust that cannot lift it, neither moving nor accelerating (ground contact's rule, at
    any height). A frame whose resting height lies within ``contact_height`` of the ground plane keeps it.
    """
    if thrust_n is None or not contact.enabled or len(t_s) < 3:
        return 0.0
    far_below = dataclasses.replace(contact, contact_height_m=-np.inf, margin_s=0.0)  # "near the floor" never
    resting = ground_contact(t_s, p_W, v_W, thrust_n, vehicle, far_below) == 1 + CONTACT_REASONS.index("resting")
    if resting.sum() < 10:
        return 0.0
    floor = float(np.median(p_W[resting, 2])) - GROUND_HEIGHT_M
    return floor if abs(floor) > contact.height_m(vehicle) else 0.0


def load_flight_data(
    path: str | Path, vehicle: Vehicle, min_piece_s: float = 1.0, contact: ContactOptions = ContactOptions(),
    vehicle_name: str | None = None,
) -> FlightData:
    """Read and split a flight table; ground contact is left out and pieces shorter than ``min_piece_s``
    are dropped (both counted). ``vehicle_name``: only that vehicle's pieces (every other vehicle stays a
    potential neighbour); None: every vehicle's."""
    df, table_file = read_flight_table(path)
    names = [str(v) for v in df["vehicle"].unique()]
    if vehicle_name is not None and vehicle_name not in names:
        raise InputDataError(f"no vehicle {vehicle_name!r} in the flight table (it holds {names})",
                             path=table_file, field="vehicle")
    commanded = not all(c in df.columns for c in T.ROTOR_SPEED) and all(c in df.columns for c in T.ROTOR_THRUST)
    if T.FLIGHT not in df.columns:
        df = df.assign(**{T.FLIGHT: 0})
    thrust_models: dict[tuple, ThrustModel] = {}
    if commanded and all(c in df.columns for c in T.ROTOR_COMMAND):
        df, thrust_models = _labels_thrusts(df, vehicle, table_file, vehicle_name)
    if commanded:
        thrust = df[list(T.ROTOR_THRUST)].to_numpy(float)
        df = df.assign(**{c: np.sqrt(np.clip(thrust[:, i], 0.0, None) / vehicle.k_t_n_per_krpm2)
                          for i, c in enumerate(T.ROTOR_SPEED)})
    has_rotor = all(c in df.columns for c in T.ROTOR_SPEED) and bool(df[list(T.ROTOR_SPEED)].notna().any().all())
    has_imu = all(c in df.columns for c in T.SPECIFIC_FORCE) and bool(df[list(T.SPECIFIC_FORCE)].notna().any().all())
    has_battery = "vbat_v" in df.columns and bool(df["vbat_v"].notna().any())
    needed = list(T.FLIGHT_REQUIRED[2:]) + (list(T.ROTOR_SPEED) if has_rotor else [])
    needed += list(T.SPECIFIC_FORCE) if has_imu else []
    needed += ["vbat_v"] if has_battery else []
    empty = [c for c in needed if c in df.columns and not df[c].notna().any()]
    if empty:
        raise InputDataError(f"no value in {', '.join(empty)} (NaN in every row); expected the measured state",
                             path=table_file, field=empty[0])
    df = df.dropna(subset=needed)  # missing samples become gaps
    for col in needed:
        if not pd.api.types.is_numeric_dtype(df[col]):
            raise InputDataError("expected numbers", path=table_file, field=col)
    pieces: list[Piece] = []
    dropped = 0.0
    excluded = dict.fromkeys(CONTACT_REASONS, 0)
    vehicles = tuple(str(v) for v in df["vehicle"].unique())
    has_cmd = T.SETPOINT[0] in df.columns and bool(df[T.SETPOINT[0]].notna().any())
    for (flight, name, segment), g in df.groupby([T.FLIGHT, "vehicle", "segment"], sort=False):
        if vehicle_name is not None and str(name) != vehicle_name:
            continue
        same_flight = df[df[T.FLIGHT] == flight]
        segment = f"{flight}:{segment}" if df[T.FLIGHT].nunique() > 1 else segment
        g = g.sort_values("t_s").drop_duplicates("t_s")
        t_all = g["t_s"].to_numpy(float)
        thrust_all = (
            np.asarray(wrench_from_rotor_speeds(g[list(T.ROTOR_SPEED)].to_numpy(float), vehicle)[0])
            if has_rotor
            else None
        )
        p_all = g[list(T.POSITION)].to_numpy(float)
        floor = floor_height_m(t_all, p_all, g[list(T.VELOCITY)].to_numpy(float), thrust_all, vehicle, contact)
        if floor:  # its frame's floor is not the model's ground plane (PX4 on GPS and baro): heights from its floor
            g = g.assign(pz_m=g["pz_m"] - floor)
            p_all = g[list(T.POSITION)].to_numpy(float)
        reason = ground_contact(t_all, p_all, g[list(T.VELOCITY)].to_numpy(float), thrust_all, vehicle, contact)
        model = thrust_models.get((flight, name))
        if model is not None:  # the labels' flags: a motor at its floor is modelled, the top flagged
            limit_all = _on_rows(model.t_s, model.flagged, g["t_s"].to_numpy(float))
        else:
            limit_all = _motor_limits(same_flight[same_flight["vehicle"] == name], g) if commanded else None
        for k, key in enumerate(CONTACT_REASONS):
            excluded[key] += int(np.sum(reason == k + 1))
        for sl in _free_runs(split_even(t_all), reason == 0):
            t = t_all[sl]
            if t[-1] - t[0] < min_piece_s:
                dropped += float(t[-1] - t[0])
                continue
            rows = g.iloc[sl]
            p = rows[list(T.POSITION)].to_numpy(float)
            thrust = None
            if not has_rotor and has_imu:
                thrust = vehicle.mass_kg * rows["az_mps2"].to_numpy(float)
            inputs = EffectInputs(
                vehicle=vehicle,
                t_s=t,
                p_W=p,
                v_W=rows[list(T.VELOCITY)].to_numpy(float),
                q=quat_normalize(rows[list(T.QUATERNION)].to_numpy(float)),
                omega_B=rows[list(T.BODY_RATE)].to_numpy(float),
                rotor_speed_krpm=_rotor_speeds(rows, t, vehicle, model) if has_rotor else None,
                vbat_v=rows["vbat_v"].to_numpy(float) if has_battery else None,
                neighbor_dp_W=_neighbor_dp(same_flight, name, t, p),
                thrust_override_n=thrust,
            )
            cmd = rows[T.SETPOINT[0]].to_numpy(float) if has_cmd else None
            made = vehicle.mass_kg * rows["az_mps2"].to_numpy(float) if commanded and has_imu else None
            pieces.append(Piece(str(name), str(segment), inputs, cmd, made,
                                None if limit_all is None else limit_all[sl]))
    if not has_rotor and not has_imu:
        raise InputDataError(
            "neither rotor speeds (ESC telemetry) nor IMU specific force: the model's thrust cannot be evaluated",
            path=table_file,
            field=T.ROTOR_SPEED[0],
        )
    first = Path(path[0]) if isinstance(path, (list, tuple)) else Path(path)
    diagnosed = tuple(dict.fromkeys(p.vehicle for p in pieces))
    return FlightData(
        first, table_file, tuple(pieces), has_rotor, has_imu, has_battery, vehicles, dropped, excluded, diagnosed,
        commanded, {f"{name}" if df[T.FLIGHT].nunique() == 1 else f"{flight}:{name}": {
            "thrust_lag_s": m.thrust_lag_s, "how": m.how, "floor_samples": m.floor_samples,
            "flagged_samples": int(m.flagged.sum())} for (flight, name), m in thrust_models.items()},
    )
