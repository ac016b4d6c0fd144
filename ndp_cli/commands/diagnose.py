"""``ndp diagnose``: name the effect the model misses, add it, show the gap shrink."""

from __future__ import annotations

from pathlib import Path

import typer

from ndp_cli.commands._common import console, number_check, overwrite_option, stage_errors


def register(app: typer.Typer) -> None:
    @app.command("diagnose")
    @stage_errors
    def diagnose_cmd(
        flights: list[Path] = typer.Argument(
            ..., help="Flight tables: folders 'ndp ingest' wrote (one or several), their parquet files, or a folder "
            "of flight folders."
        ),
        vehicle: Path = typer.Option(None, "--vehicle", help="Vehicle TOML file (default: the paper's vehicle)."),
        out: Path = typer.Option(..., "--out", help="Output folder (replaced atomically)."),
        model: Path = typer.Option(None, "--model", help="Augmented model file from an earlier run, to iterate."),
        min_gain: float = typer.Option(0.05, "--min-gain", callback=number_check(at_least=0.0, below=1.0),
                                       help="Held-out residual fraction a candidate must remove."),
        candidate: list[str] = typer.Option(None, "--candidate", help="Test only these effects (repeatable)."),
        vehicle_name: str = typer.Option(None, "--vehicle-name", help="Diagnose only this vehicle of the flight "
                                         "table; every other vehicle stays a potential neighbour (default: all)."),
        no_figures: bool = typer.Option(False, "--no-figures", help="Skip the PNG figures."),
        overwrite: bool = overwrite_option(),
    ) -> None:
        """Measure the model-data gap, name the missing effect with its evidence, write an augmented model.

        Force and torque are scored apart (effects are chosen on the force channels, against noise floors from
        the flight's quiet segments); a named effect improves the held-out fifth, overall and where it acts, and
        sits strictly inside its parameter ranges; motor lag and latency are tested against the logged setpoints.
        """
        import dataclasses

        from ndp_cli.diagnose.select import SelectOptions
        from ndp_cli.diagnose.stage import DiagnoseOptions, diagnose

        opts = DiagnoseOptions(
            select=dataclasses.replace(SelectOptions(), min_gain=min_gain),
            figures=not no_figures,
            candidates=tuple(candidate) if candidate else None,
            vehicle_name=vehicle_name,
        )
        result = diagnose(flights if len(flights) > 1 else flights[0], vehicle, out, model, opts,
                          overwrite=overwrite)
        console.print(f"verdict: {result.verdict}")
        for e in result.named:
            params = ", ".join(
                f"{k} = {p['value']:.4g}" + (f" ± {p['ci95_halfwidth']:.2g}" if p["ci95_halfwidth"] is not None
                                             else "") + f" {p['unit']}" for k, p in e.parameters.items()
            )
            console.print(
                f"  {e.name}: {params}; held-out variance explained {e.heldout_variance_explained:.1%}, "
                f"acts in {e.regime}, margin over {e.runner_up} {e.margin_over_runner_up:.1%}"
            )
            for alt, vals in e.ambiguous_with.items():
                fitted = ", ".join(f"{k} = {v:.4g}" for k, v in vals.items())
                console.print(f"    ambiguous: {alt} ({fitted}) explains the same residual (one explanation)")
        torque = result.summary.get("torque_check", {})
        if torque.get("alarm"):
            console.print(f"  torque: {torque['message']}")
        for name, why in result.untestable.items():
            console.print(f"  cannot test {name}: {why}")
        console.print(f"wrote {result.out_dir} ({result.summary['wall_time_s']:.1f} s)")
