"""``ndp sweep``: a grid over a pipeline stage on a local pool or a Ray cluster."""

from __future__ import annotations

from pathlib import Path

import typer

from ndp_cli.commands._common import console, number_check, overwrite_option, stage_errors


def register(app: typer.Typer) -> None:
    @app.command("sweep")
    @stage_errors
    def sweep(
        grid: Path = typer.Argument(..., help="Grid file (TOML) over a stage, e.g. pipelines/sweep_gamma_seeds.toml."),
        out: Path = typer.Option(
            ..., "--out", help="Output folder: tasks/, results.parquet, results.csv, summary.json."
        ),
        executor: str = typer.Option("local", "--executor", help="local (process pool) or ray."),
        ray_address: str | None = typer.Option(
            None, "--ray-address", help="Ray cluster to attach to (default with --executor ray: start one here)."
        ),
        workers: int | None = typer.Option(None, "--workers", callback=number_check(at_least=1),
            help="Processes (local) or CPUs of a new Ray instance."),
        retries: int = typer.Option(2, "--retries", callback=number_check(at_least=0),
            help="Tries again per failed task before recording it failed."),
        overwrite: bool = overwrite_option(),
    ) -> None:
        """Run a grid of stage tasks (e.g. γ x seed training, rounds x controllers flights) and tabulate them."""
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

        from ndp_cli.execution import make_executor
        from ndp_cli.execution.sweep import load_sweep, run_sweep

        spec = load_sweep(grid)
        runner = make_executor(executor, workers=workers, ray_address=ray_address, retries=retries)
        n = len(spec.points())
        console.print(f"sweep {spec.name}: {n} {spec.stage} tasks on the {executor} executor")
        with Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                      console=console, transient=False) as bar:
            job = bar.add_task(spec.stage, total=n)

            def advance(result) -> None:
                bar.advance(job)
                if result.status == "failed":
                    console.print(f"  {result.key} failed after {result.attempts} tries: {result.error}")

            result = run_sweep(spec, out, runner, progress=advance, overwrite=overwrite)
        done = sum(r["status"] == "done" for r in result.rows)
        skipped = sum(r["status"] == "skipped" for r in result.rows)
        console.print(f"{done} done, {skipped} skipped (already there), {result.failed} failed")
        console.print(f"wrote {out / 'results.parquet'}, {out / 'results.csv'}, {out / 'summary.json'}")
        if result.failed:
            raise typer.Exit(2)
