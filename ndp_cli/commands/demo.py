"""``ndp demo``: campaign -> ingest -> label -> train -> fly NMPC, NMPC-observer, NDP-NMPC and NDP-NMPC-adaptive
-> RMSE tables -> report."""

from __future__ import annotations

import time
from pathlib import Path

import typer

from ndp_cli.commands._common import apply_deterministic, console, deterministic_option, stage_errors


def register(app: typer.Typer) -> None:
    @app.command("demo")
    @stage_errors
    def demo(
        out: Path = typer.Option(None, "--out", help="Output folder for every stage (default: runs/demo)."),
        campaign_s: float = typer.Option(None, "--campaign-s", help="SITL campaign length (s; default 300)."),
        rounds: int = typer.Option(None, "--rounds", help="Rounds per controller (default 3)."),
        seed: int = typer.Option(None, "--seed", help="Seed of the campaign and of the flights (default 1)."),
        plan: Path = typer.Option(None, "--plan", help="Experiment plan the campaign covers and the controllers fly "
                                  "(default: the [demo] table's, pipelines/paper_experiment.toml)."),
        config: Path = typer.Option(None, "--config", help="Pipeline TOML with a [demo] table "
                                    "(default: pipelines/demo.toml)."),
        scenario: Path = typer.Option(None, "--scenario", help="SITL scenario TOML that every stage flies in, "
                                      "campaign and flights (default: the [demo] table's, else the built-in air; "
                                      "pipelines/air/ holds a family of downwash fields)."),
        inputs: str = typer.Option(None, "--inputs", help="The network's inputs: 'paper' (neighbour - ego position "
                                   "and velocity), 'air' (and the ego's own velocity) or 'wake' (the air columns as "
                                   "the paper's six, the position where the neighbour's wake left it; default: the "
                                   "[demo] "
                                   "table's train_inputs, else paper)."),
        deterministic: bool = deterministic_option(),
    ) -> None:
        """Run the whole chain on the built-in defaults and print the RMSE table and the report path."""
        apply_deterministic(deterministic)
        from ndp_cli.commands.fly import print_comparison, print_run_table
        from ndp_cli.pipeline.demo import PIPELINES, DemoOptions, load_demo_options, run_demo

        cfg = config or (PIPELINES / "demo.toml")
        overrides = {"out": out, "campaign_s": campaign_s, "rounds": rounds, "seed": seed, "plan": plan,
                     "scenario": scenario, "train_inputs": inputs}
        options = (load_demo_options(cfg, **overrides) if cfg.is_file()
                   else DemoOptions(**{k: v for k, v in overrides.items() if v is not None}))
        t0 = time.perf_counter()

        def progress(stage: str, message: str) -> None:
            console.print(f"[{time.perf_counter() - t0:6.1f} s] {stage}: {message}")

        if console.is_terminal:  # a bar on a terminal; a line per quarter of the campaign otherwise
            from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn

            with Progress(TextColumn("campaign"), BarColumn(), TextColumn("{task.completed:.0f}/{task.total:.0f} s"),
                          TimeRemainingColumn(), console=console, transient=True) as bar:
                task = bar.add_task("campaign", total=1.0)
                result = run_demo(options, progress,
                                  lambda t, total: bar.update(task, completed=t, total=total))
        else:
            quarters: set[int] = set()

            def campaign_lines(t_s: float, total_s: float) -> None:
                q = int(4 * t_s / max(total_s, 1e-9))
                if 0 < q < 4 and q not in quarters:
                    quarters.add(q)
                    progress("campaign", f"{t_s:.0f} / {total_s:.0f} s simulated")

            result = run_demo(options, progress, campaign_lines)
        console.print("")
        for summary in result.summaries.values():
            print_run_table(summary)
        print_comparison(result.comparison)
        for key, c in result.comparisons.items():
            if key != "ndp-nmpc vs nmpc":
                print_comparison(c)
        if result.diagnosis is not None:
            d = result.diagnosis
            console.print(f"diagnose (campaign flights): {d['verdict']}; labels are the residual beyond "
                          f"{d['augmented_model'] or 'the nominal model'}", soft_wrap=True)
            for controller, vehicles in (d.get("before_after") or {}).items():
                for veh, v in vehicles.items():
                    console.print(f"  {controller} {veh}: z RMSE {100 * v['z_m_before']:.2f} -> "
                                  f"{100 * v['z_m_after']:.2f} cm, 3-D {100 * v['xyz_m_before']:.2f} -> "
                                  f"{100 * v['xyz_m_after']:.2f} cm with the augmented model", soft_wrap=True)
        if result.coverage is not None:
            from ndp_cli.plan.coverage import Coverage, CoverageOptions

            cov = Coverage(**(result.coverage | {"options": CoverageOptions(**result.coverage["options"])}))
            console.print(f"coverage of the plan by the labels: {cov.describe()}", soft_wrap=True)
        console.print(f"total {time.perf_counter() - t0:.1f} s; artifacts in {result.out}")
        console.print(f"report: {result.report_html}")
