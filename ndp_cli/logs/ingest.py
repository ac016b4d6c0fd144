"""The ingest stage: flight logs of any supported format to the canonical flight table.

Output folder: ``flight.parquet`` (columns from :mod:`ndp_cli.tables`, all
vehicles, sorted by vehicle and time) and ``manifest.json`` (each source with
its sha256 and format, the topics used, measured rates, samples dropped by
reason, time ranges, clock offsets, the vehicle file). The folder is written
beside the target and renamed into place.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import pandas as pd

from ndp_cli import tables
from ndp_cli.artifacts import (
    MANIFEST_NAME,
    atomic_dir,
    check_output_dir,
    make_manifest,
    read_manifest,
    sha256_file,
    write_json_atomic,
)
from ndp_cli.errors import ArtifactError, InputDataError
from ndp_cli.logs import detect
from ndp_cli.logs.canonical import CanonicalOptions, FlightTable, build_flight_table
from ndp_cli.logs.source import LogSource
from ndp_cli.logs.topics import TopicLayout, load_topic_layout

STAGE = "ingest"
FLIGHT_TABLE_NAME = "flight.parquet"


@dataclasses.dataclass(frozen=True)
class IngestOptions:
    rate_hz: float = 100.0
    max_gap_periods: float = 3.0
    refine_clock: bool = False
    max_clock_lag_s: float = 0.5
    topics_file: Path | None = None  # TOML overriding MAVROS topic names
    csv_map: Path | None = None  # TOML column map for CSV logs
    vehicle_file: Path | None = None  # recorded in the manifest (None: the default vehicle)


@dataclasses.dataclass(frozen=True)
class IngestResult:
    out: Path
    flight: FlightTable
    sources: tuple[LogSource, ...]
    manifest: dict[str, Any]


def read_log(path: str | Path, layout: TopicLayout | None = None, csv_map: Path | None = None) -> LogSource:
    """Read one log of any supported format (detected from its content)."""
    path = Path(path)
    fmt = detect.detect_format(path)
    if fmt in (detect.ROS1, detect.ROS2_FOLDER, detect.DB3, detect.MCAP):
        from ndp_cli.logs.rosbag_reader import read_rosbag

        return read_rosbag(path, fmt, layout)
    if fmt == detect.ULOG:
        from ndp_cli.logs.ulog_reader import read_ulog

        return read_ulog(path)
    from ndp_cli.logs.csv_reader import read_csv_log

    if csv_map is None:
        raise InputDataError("a CSV log needs a column map (--csv-map FILE)", path=path)
    return read_csv_log(path, csv_map)


def _vehicle_entry(vehicle_file: Path | None) -> dict[str, Any]:
    from ndp_cli.model.vehicle import load_vehicle

    load_vehicle(vehicle_file)  # refuse a bad vehicle file before doing any work
    if vehicle_file is None:
        return {"path": None, "sha256": None, "note": "default vehicle (the paper's Table I)"}
    return {"path": str(vehicle_file), "sha256": sha256_file(vehicle_file)}


def ingest(
    logs: list[str | Path], out: str | Path, options: IngestOptions = IngestOptions(), *, overwrite: bool = False
) -> IngestResult:
    """Read ``logs``, build the canonical flight table, write ``out/`` (atomically; see ``atomic_dir``)."""
    if not logs:
        raise InputDataError("no logs given")
    out = Path(out)
    inputs = [*logs, options.vehicle_file, options.topics_file, options.csv_map]
    check_output_dir(out, inputs, stage=STAGE, overwrite=overwrite)
    vehicle = _vehicle_entry(options.vehicle_file)
    layout = load_topic_layout(options.topics_file)
    sources = [read_log(p, layout, options.csv_map) for p in logs]
    seen: dict[str, Path] = {}
    streams = []
    for src in sources:
        for vs in src.streams:
            if vs.ns in seen:
                raise InputDataError(f"vehicle '{vs.ns}' is also in {seen[vs.ns]}", path=src.path)
            seen[vs.ns] = src.path
            streams.append(vs)
    canon = CanonicalOptions(options.rate_hz, options.max_gap_periods, options.refine_clock, options.max_clock_lag_s)
    flight = build_flight_table(streams, canon)

    manifest = make_manifest(
        STAGE,
        tables.FLIGHT_TABLE_SCHEMA_VERSION,
        inputs=[s.path for s in sources],
        parameters={
            "rate_hz": options.rate_hz,
            "max_gap_periods": options.max_gap_periods,
            "refine_clock": options.refine_clock,
            "max_clock_lag_s": options.max_clock_lag_s,
            "topics_file": None if options.topics_file is None else str(options.topics_file),
            "csv_map": None if options.csv_map is None else str(options.csv_map),
        },
        table=FLIGHT_TABLE_NAME,
        columns=list(flight.table.columns),
        vehicle_file=vehicle,
        sources=[
            {
                "path": str(s.path),
                "format": s.format,
                "vehicles": [v.ns for v in s.streams],
                "topics_used": [dataclasses.asdict(u) for u in s.topics_used],
                "topics_present": list(s.topics_present),
                "notes": list(s.notes),
            }
            for s in sources
        ],
        streams=[dataclasses.asdict(r) for r in flight.streams],
        dropped_total={
            reason: sum(r.dropped.get(reason, 0) for r in flight.streams)
            for reason in sorted({k for r in flight.streams for k in r.dropped})
        },
        time_range_s=[flight.t_start_s, flight.t_end_s],
        vehicles={
            ns: {
                "rows": int((flight.table["vehicle"] == ns).sum()),
                "segments": flight.segments[ns],
                "clock_offset_s": flight.clock_offsets_s[ns],
                "streams": sorted(r.stream for r in flight.streams if r.vehicle == ns),
            }
            for ns in flight.segments
        },
    )
    with atomic_dir(out, inputs, stage=STAGE, overwrite=overwrite) as tmp:
        flight.table.to_parquet(tmp / FLIGHT_TABLE_NAME, index=False)
        write_json_atomic(tmp / MANIFEST_NAME, manifest)
    return IngestResult(out, flight, tuple(sources), manifest)


def read_flight_table(folder: str | Path) -> tuple[pd.DataFrame, dict[str, Any]]:
    """The flight table and manifest of an ``ndp ingest`` output folder."""
    folder = Path(folder)
    manifest = read_manifest(folder, STAGE, (tables.FLIGHT_TABLE_SCHEMA_VERSION,))
    path = folder / manifest.get("table", FLIGHT_TABLE_NAME)
    if not path.is_file():
        raise ArtifactError("flight table missing", path=path)
    table = pd.read_parquet(path)
    missing = [c for c in tables.FLIGHT_REQUIRED if c not in table.columns]
    if missing:
        raise ArtifactError(f"columns missing: {missing}", path=path)
    return table, manifest
