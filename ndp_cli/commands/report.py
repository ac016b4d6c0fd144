"""``ndp report``: RMSE reports (HTML, Markdown, JSON, figures) from fly runs, train sweeps and diagnoses."""

from __future__ import annotations

from pathlib import Path

import typer

from ndp_cli.commands._common import console, non_negative, overwrite_option, positive, stage_errors


def default_out(inputs: list[Path]) -> Path:
    """``reports/<name>``: the input names joined with '+' (a stable name for the same inputs)."""
    import re

    names = [re.sub(r"[^A-Za-z0-9_.-]+", "_", (p.stem if p.is_file() else p.resolve().name)) for p in inputs]
    name = "+".join(names)[:80].strip("+") or "report"
    return Path("reports") / name


def register(app: typer.Typer) -> None:
    @app.command("report")
    @stage_errors
    def report(
        inputs: list[Path] = typer.Argument(
            ..., help="ndp fly run folders, tracking tables (.parquet/.csv), ndp train or ndp diagnose folders."
        ),
        baseline: str = typer.Option(
            None, "--baseline", help="Run name or controller to compare against (default: the 'nmpc' run)."
        ),
        out: Path = typer.Option(None, "--out", help="Report folder (default: reports/<input names>)."),
        title: str = typer.Option("ndp report", "--title", help="Report title."),
        zone_radius_m: float = typer.Option(
            1.0, "--zone-radius-m", callback=positive, help="Downwash zone radius for logs without a zone column (m)."
        ),
        jump_window_s: float = typer.Option(1.0, "--jump-window-s", callback=positive,
            help="Window before zone entry for the jump (s)."),
        deadline_us: float = typer.Option(
            None, "--deadline-us", callback=positive, help="Control deadline for logs without deadline flags (µs)."
        ),
        reference: Path = typer.Option(
            None, "--reference", exists=True, help="Reference table for plain flight tables without ref_* columns."
        ),
        max_offset_s: float = typer.Option(
            0.0, "--max-offset-s", callback=non_negative,
                help="Clock offset searched when aligning a flight to --reference (s)."
        ),
        overwrite: bool = overwrite_option(),
    ) -> None:
        """Tables of RMSE, reductions, deviations and solver times, the Fig. 7 and Fig. 6 analogues."""
        from ndp_cli.report.stage import ReportOptions, build_report

        options = ReportOptions(
            out=out or default_out(inputs),
            baseline=baseline,
            title=title,
            zone_radius_m=zone_radius_m,
            jump_window_s=jump_window_s,
            deadline_us=deadline_us,
            reference=reference,
            max_offset_s=max_offset_s,
        )
        result = build_report(inputs, options, overwrite=overwrite)
        for h in result.headlines:
            console.print(
                f"{h.vehicle} z RMSE: {h.run} {h.z_rmse_m:.4f} m vs {h.baseline} {h.baseline_z_rmse_m:.4f} m "
                f"-> reduction {h.reduction_pct:.2f} % "
                f"(rounds {h.reduction_min_pct:.2f} to {h.reduction_max_pct:.2f} %)"
            )
        console.print(f"report: {result.html}")
        console.print(f"markdown: {result.markdown}")
        console.print(f"metrics: {result.metrics}")
