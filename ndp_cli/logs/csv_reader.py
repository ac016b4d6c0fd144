"""CSV logs from other stacks, read through a TOML column map.

The map names, for each canonical field (the flight-table column names), the
CSV column, its unit and its frame, and the time column's unit::

    [time]
    column = "time"
    unit = "ms"                     # s, ms, us, ns

    [vehicle]
    name = "uav0"                   # or: column = "id" (one vehicle per value)

    [fields]
    px_m = { column = "north", unit = "mm", frame = "ned" }  # position: enu | ned
    vx_mps = { column = "vx", unit = "m/s", frame = "frd" } # velocity: enu | ned (world), flu | frd (body)
    qw = { column = "qw", frame = "ned_frd" }             # attitude: enu_flu | ned_frd
    wx_radps = { column = "p", unit = "deg/s", frame = "frd" }
    rotor1_krpm = { column = "m1", unit = "rpm" }           # rpm | krpm | rad/s
    ax_mps2 = { column = "ax", unit = "g", frame = "frd" }  # IMU specific force: flu | frd
    vbat_v = { column = "vbat", unit = "mV" }

Position, velocity, attitude and body rate are required; the three (four)
components of a vector share one frame, and the ``x, y, z`` keys name that
frame's axes: with ``frame = "ned"``, ``px_m`` is the north column, ``py_m``
east, ``pz_m`` down (converted to ENU on reading).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from ndp_cli import tables
from ndp_cli.errors import InputDataError
from ndp_cli.logs.source import LogSource, TopicUse
from ndp_cli.logs.streams import BatteryStream, EscStream, ImuStream, OdometryStream, VehicleStreams
from ndp_cli.model.frames import frd_to_flu, ned_to_enu, quat_conjugate, quat_ned_frd_to_enu_flu, quat_rotate

TIME_UNITS = {"s": 1.0, "ms": 1e-3, "us": 1e-6, "ns": 1e-9}
_LENGTH = {"m": 1.0, "cm": 1e-2, "mm": 1e-3}
_SPEED = {"m/s": 1.0, "mps": 1.0, "cm/s": 1e-2, "mm/s": 1e-3}
_RATE = {"rad/s": 1.0, "radps": 1.0, "deg/s": math.pi / 180.0}
_ROTOR = {"rpm": 1.0, "krpm": 1000.0, "rad/s": 60.0 / (2.0 * math.pi)}  # to rpm
_ACCEL = {"m/s^2": 1.0, "m/s2": 1.0, "mps2": 1.0, "g": 9.80665}
_VOLT = {"v": 1.0, "mv": 1e-3}
_UNITLESS = {"": 1.0, "1": 1.0}

# group -> (columns, units, frames, default unit, default frame)
GROUPS: dict[str, tuple[tuple[str, ...], dict[str, float], tuple[str, ...], str, str]] = {
    "position": (tables.POSITION, _LENGTH, ("enu", "ned"), "m", "enu"),
    "velocity": (tables.VELOCITY, _SPEED, ("enu", "ned", "flu", "frd"), "m/s", "enu"),
    "quaternion": (tables.QUATERNION, _UNITLESS, ("enu_flu", "ned_frd"), "", "enu_flu"),
    "body_rate": (tables.BODY_RATE, _RATE, ("flu", "frd"), "rad/s", "flu"),
    "rotor": (tables.ROTOR_SPEED, _ROTOR, ("",), "krpm", ""),
    "specific_force": (tables.SPECIFIC_FORCE, _ACCEL, ("flu", "frd"), "m/s^2", "flu"),
    "battery": (tables.BATTERY, _VOLT, ("",), "v", ""),
}
REQUIRED_GROUPS = ("position", "velocity", "quaternion", "body_rate")
_FIELD_GROUP = {c: g for g, (cols, *_rest) in GROUPS.items() for c in cols}


def _load_map(map_path: Path) -> dict[str, Any]:
    from ndp_cli.model.tomlio import read_toml

    doc = read_toml(map_path, InputDataError)
    for key in doc:
        if key not in ("time", "vehicle", "fields"):
            raise InputDataError(f"unknown table '{key}'; expected time, vehicle, fields", path=map_path, field=key)
    if "time" not in doc or "column" not in doc["time"]:
        raise InputDataError("missing the time column ([time] column = ...)", path=map_path, field="time.column")
    unit = str(doc["time"].get("unit", "s"))
    if unit not in TIME_UNITS:
        raise InputDataError(
            f"unit '{unit}' not known; expected one of {list(TIME_UNITS)}", path=map_path, field="time.unit"
        )
    fields = doc.get("fields", {})
    for name, spec in fields.items():
        if name not in _FIELD_GROUP:
            raise InputDataError(
                f"unknown field '{name}'; expected flight-table columns {list(_FIELD_GROUP)}", path=map_path, field=name
            )
        if not isinstance(spec, dict) or "column" not in spec:
            raise InputDataError("expected a table with a 'column' key", path=map_path, field=f"fields.{name}")
        for key in spec:
            if key not in ("column", "unit", "frame"):
                raise InputDataError(f"unknown key '{key}'; expected column, unit, frame", path=map_path, field=name)
    for group in REQUIRED_GROUPS:
        cols = GROUPS[group][0]
        missing = [c for c in cols if c not in fields]
        if missing:
            raise InputDataError(f"required fields missing: {missing}", path=map_path, field="fields")
    return doc


def _group_values(frame: Any, fields: dict, group: str, map_path: Path) -> tuple[np.ndarray, str] | None:
    cols, units, frames, unit0, frame0 = GROUPS[group]
    present = [c for c in cols if c in fields]
    if not present:
        return None
    if len(present) != len(cols):
        raise InputDataError(f"a {group} needs all of {list(cols)}, got {present}", path=map_path, field="fields")
    specs = [fields[c] for c in cols]
    frame_names = {str(s.get("frame", frame0)).lower() for s in specs}
    if len(frame_names) != 1:
        raise InputDataError(f"{group} components in different frames {sorted(frame_names)}", path=map_path)
    frame_name = frame_names.pop()
    if frame_name not in frames:
        raise InputDataError(
            f"frame '{frame_name}' not known for {group}; expected one of {list(frames)}", path=map_path, field=cols[0]
        )
    out = []
    for c, s in zip(cols, specs, strict=True):
        unit = str(s.get("unit", unit0))
        key = unit.lower() if group == "battery" else unit
        if key not in units:
            raise InputDataError(
                f"unit '{unit}' not known for {c}; expected one of {list(units)}",
                path=map_path,
                field=f"fields.{c}.unit",
            )
        column = s["column"]
        out.append(frame[column].to_numpy(dtype=np.float64) * units[key])
    return np.stack(out, axis=1), frame_name


def read_csv_log(path: str | Path, map_path: str | Path) -> LogSource:
    """Read a CSV log through its column map; returns one vehicle per name/value."""
    import pandas as pd

    path, map_path = Path(path), Path(map_path)
    doc = _load_map(map_path)
    try:
        frame = pd.read_csv(path)
    except Exception as exc:  # noqa: BLE001 - pandas parse errors of many kinds
        raise InputDataError(f"cannot read CSV ({type(exc).__name__}: {exc})", path=path) from exc
    if frame.empty:
        raise InputDataError("no data rows (only a header); expected one row per sample", path=path)
    fields = doc.get("fields", {})
    vcfg = doc.get("vehicle", {})
    named = [doc["time"]["column"]] + [s["column"] for s in fields.values()]
    if "column" in vcfg:
        named.append(vcfg["column"])
    unknown = [c for c in named if c not in frame.columns]
    if unknown:
        raise InputDataError(
            f"columns {unknown} named in {map_path} are not in the CSV; columns present: {list(frame.columns)}",
            path=path,
        )
    if "column" in vcfg:
        groups = [(str(k), g) for k, g in frame.groupby(vcfg["column"], sort=True)]
    else:
        groups = [(str(vcfg.get("name", path.stem)), frame)]
    scale = TIME_UNITS[str(doc["time"].get("unit", "s"))]
    streams, used, notes = [], [], []
    for ns, g in groups:
        g, unsorted = _time_sorted(g, doc["time"]["column"], path)
        if unsorted:
            notes.append(f"vehicle '{ns}': {unsorted} of {len(g)} rows out of time order, sorted by time")
        t = g[doc["time"]["column"]].to_numpy(dtype=np.float64) * scale
        values = {grp: _group_values(g, fields, grp, map_path) for grp in GROUPS}
        p, pf = values["position"]
        if pf == "ned":
            p = ned_to_enu(p)
        q, qf = values["quaternion"]
        if qf == "ned_frd":
            q = quat_ned_frd_to_enu_flu(q)
        q = q / np.linalg.norm(q, axis=1, keepdims=True)
        v, vf = values["velocity"]
        if vf == "ned":
            v = ned_to_enu(v)
        if vf in ("enu", "ned"):
            v = quat_rotate(quat_conjugate(q), v)  # world -> body FLU, the odometry stream's frame
        elif vf == "frd":
            v = frd_to_flu(v)
        w, wf = values["body_rate"]
        if wf == "frd":
            w = frd_to_flu(w)
        esc = imu = battery = None
        if values["rotor"] is not None:
            esc = EscStream(t, values["rotor"][0])
        if values["specific_force"] is not None:
            f, ff = values["specific_force"]
            imu = ImuStream(t, q, w, frd_to_flu(f) if ff == "frd" else f)
        if values["battery"] is not None:
            battery = BatteryStream(t, values["battery"][0][:, 0])
        streams.append(VehicleStreams(ns, OdometryStream(t, p, q, v, w), esc=esc, imu=imu, battery=battery))
        for grp, val in values.items():
            if val is not None:
                stream = {"rotor": "esc", "specific_force": "imu", "battery": "battery"}.get(grp, "odometry")
                cols = [fields[c]["column"] for c in GROUPS[grp][0]]
                used.append(TopicUse(",".join(cols), f"csv:{grp}", ns, stream, len(t)))
    return LogSource(path, "csv", tuple(streams), tuple(used), tuple(frame.columns), tuple(notes))


def _time_sorted(rows: Any, column: str, path: Path) -> tuple[Any, int]:
    """Rows in time order (stable) and how many were out of order (below the running maximum before)."""
    try:
        t = rows[column].to_numpy(dtype=np.float64)
    except (TypeError, ValueError):
        raise InputDataError("expected numbers in the time column", path=path, field=column) from None
    finite = t[np.isfinite(t)]
    running = np.maximum.accumulate(finite) if len(finite) else finite
    unsorted = int(np.sum(finite[1:] < running[:-1]))
    if not unsorted:
        return rows, 0
    return rows.iloc[np.argsort(t, kind="stable")], unsorted
