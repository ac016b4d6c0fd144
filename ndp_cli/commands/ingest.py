"""``ndp ingest``: flight logs (.bag, ROS2 bag folders, .db3, .mcap, .ulg, .csv) to flight tables."""

from __future__ import annotations

from pathlib import Path

import typer

from ndp_cli.commands._common import console, overwrite_option, stage_errors


def register(app: typer.Typer) -> None:
    @app.command("ingest")
    @stage_errors
    def ingest_command(
        logs: list[Path] = typer.Argument(..., help="Log files or ROS2 bag folders (format detected from content)."),
        out: Path = typer.Option(..., "--out", help="Output folder (flight.parquet + manifest.json)."),
        vehicle: Path | None = typer.Option(None, "--vehicle", help="Vehicle TOML file recorded in the manifest."),
        topics: Path | None = typer.Option(None, "--topics", help="TOML file overriding the MAVROS topic names."),
        csv_map: Path | None = typer.Option(None, "--csv-map", help="TOML column map for CSV logs."),
        rate_hz: float = typer.Option(100.0, "--rate-hz", help="Common time base rate (Hz)."),
        max_gap_periods: float = typer.Option(3.0, "--max-gap", help="Split into segments at gaps above this."),
        refine_clock: bool = typer.Option(
            False, "--refine-clock", help="Refine vehicle clock offsets by cross-correlating their velocities."
        ),
        overwrite: bool = overwrite_option(),
    ) -> None:
        """Read flight logs into the canonical per-vehicle flight table on a common time base."""
        from ndp_cli.logs.ingest import IngestOptions, ingest

        options = IngestOptions(
            rate_hz=rate_hz,
            max_gap_periods=max_gap_periods,
            refine_clock=refine_clock,
            topics_file=topics,
            csv_map=csv_map,
            vehicle_file=vehicle,
        )
        result = ingest(logs, out, options, overwrite=overwrite)
        m = result.manifest
        console.print(f"wrote {result.out} ({len(result.flight.table)} rows)")
        for ns, info in m["vehicles"].items():
            console.print(
                f"  {ns}: {info['rows']} rows, {info['segments']} segment(s), streams {', '.join(info['streams'])},"
                f" clock offset {info['clock_offset_s']:+.4f} s"
            )
        dropped = {k: v for k, v in m["dropped_total"].items() if v}
        console.print(f"  time {m['time_range_s'][0]:.3f} .. {m['time_range_s'][1]:.3f} s; dropped {dropped or 'none'}")
        for src in result.sources:
            for note in src.notes:
                console.print(f"  note: {src.path}: {note}")
