"""``ndp demo``: campaign -> ingest -> label -> train -> fly NMPC and NDP-NMPC -> RMSE table -> report."""

from __future__ import annotations

import time
from pathlib import Path

import typer

from ndp_cli.commands._common import console, stage_errors


def register(app: typer.Typer) -> None:
    @app.command("demo")
    @stage_errors
    def demo(
        out: Path = typer.Option(None, "--out", help="Output folder for every stage (default: runs/demo)."),
        campaign_s: float = typer.Option(None, "--campaign-s", help="SITL campaign length (s; default 240)."),
        rounds: int = typer.Option(None, "--rounds", help="Rounds per controller (default 3)."),
        config: Path = typer.Option(None, "--config", help="Pipeline TOML with a [demo] table "
                                    "(default: pipelines/demo.toml)."),
    ) -> None:
        """Run the whole chain on the built-in defaults and print the RMSE table and the report path."""
        from ndp_cli.commands.fly import print_comparison, print_run_table
        from ndp_cli.fly.demo import PIPELINES, DemoOptions, load_demo_options, run_demo

        cfg = config or (PIPELINES / "demo.toml")
        overrides = {"out": out, "campaign_s": campaign_s, "rounds": rounds}
        options = (load_demo_options(cfg, **overrides) if cfg.is_file()
                   else DemoOptions(**{k: v for k, v in overrides.items() if v is not None}))
        t0 = time.perf_counter()

        def progress(stage: str, message: str) -> None:
            console.print(f"[{time.perf_counter() - t0:6.1f} s] {stage}: {message}")

        result = run_demo(options, progress)
        console.print("")
        for summary in result.summaries.values():
            print_run_table(summary)
        print_comparison(result.comparison)
        console.print(f"total {time.perf_counter() - t0:.1f} s; artifacts in {result.out}")
        console.print(f"report: {result.report_html}")
