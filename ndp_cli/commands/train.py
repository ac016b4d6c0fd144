"""``ndp train``: the γ sweep of the spectrally normalized downwash network."""

from __future__ import annotations

import math
from pathlib import Path

import typer

from ndp_cli.commands._common import (
    apply_deterministic,
    console,
    deterministic_option,
    err_console,
    number_check,
    overwrite_option,
    stage_errors,
    variadic_command,
)
from ndp_cli.errors import NdpError


def _parse_gammas(values: list[float]) -> tuple[float, ...]:
    from ndp_cli.learn.network import check_gamma

    return tuple(check_gamma(v) for v in values)


def _table(rows: list[dict]) -> list[str]:
    head = (
        f"{'γ':>5} {'train MSE':>10} {'test MSE':>10} {'test x/y/z (N²)':>26} {'σ per layer':>27} "
        f"{'∏σ':>9} {'OOS max|F|':>10} {'OOS':>4} {'wall s':>7}"
    )
    lines = [head]
    for r in rows:
        t = r["test"]
        axes = f"{t['mse_x']:.4f}/{t['mse_y']:.4f}/{t['mse_z']:.4f}"
        sig = " ".join(f"{s:.2f}" for s in r["sigma"])
        oos = r["out_of_support"]
        lines.append(
            f"{r['gamma']:>5g} {r['train']['mse']:>10.5f} {t['mse']:>10.5f} {axes:>26} {sig:>27} "
            f"{r['lipschitz_bound']:>9.3g} {oos['max_force_n']:>10.3g} {'pass' if oos['passed'] else 'FAIL':>4} "
            f"{r['wall_s']:>7.1f}"
        )
    return lines


def register(app: typer.Typer) -> None:
    @app.command("train", cls=variadic_command("--gamma"))
    @stage_errors
    def train(
        labels: Path = typer.Argument(
            ..., help="Label folder from 'ndp label', its parquet table, or a folder of label folders."
        ),
        more_labels: list[Path] = typer.Option(
            [], "--labels", help="Further label folders or tables, trained on together with LABELS (repeatable)."
        ),
        test_labels: list[Path] = typer.Option(
            [], "--test-labels", help="Label folders or tables held out whole as the test set (repeatable; leave "
            "flights out): every row of LABELS and --labels then trains, whatever its split."
        ),
        gamma: list[float] = typer.Option(
            [0.0, 2.0, 4.0, 8.0], "--gamma", help="Spectral-norm limits to sweep: --gamma 0 2 4 8 (0 = off)."
        ),
        out: Path = typer.Option(..., "--out", help="Output folder: a bundle per γ, metrics.json, fz_maps.png."),
        paper: bool = typer.Option(False, "--paper", help="The paper's schedule: full batch, 20,000 epochs, lr 1e-4."),
        epochs: int | None = typer.Option(
            None, "--epochs", help="Run exactly this many epochs (overrides the schedule's count and minimum steps)."
        ),
        hidden: str = typer.Option("128,64,128", "--hidden", help="Hidden layer sizes, comma separated."),
        focus_weight: float = typer.Option(
            1.0, "--focus-weight", callback=number_check(at_least=1.0),
            help="Minibatches draw the rows in the interaction region (neighbour above, within 1 m horizontally) "
            "this many times as often as the rest; 1: plain shuffling ('ndp demo' trains with 10)."
        ),
        seed: list[int] = typer.Option(
            [0], "--seed", help="Seed of the initial weights and minibatch order; repeat the option for a γ x seed "
            "grid (--seed 0 --seed 1)."
        ),
        executor: str = typer.Option("local", "--executor", help="local (process pool) or ray."),
        ray_address: str | None = typer.Option(
            None, "--ray-address", help="Ray cluster to attach to (with --executor ray; default: start one here)."
        ),
        workers: int | None = typer.Option(None, "--workers", help="Training processes (default: cores allow)."),
        device: str = typer.Option("auto", "--device", help="auto (GPU when present), cpu or cuda."),
        max_wall_s: float | None = typer.Option(
            None, "--max-wall-s", help="Safety cap per γ on the training loop (fast schedule: 300 s); a γ that "
            "reaches it is reported as incomplete."
        ),
        plan: Path | None = typer.Option(
            None, "--plan", help="Experiment plan (TOML): report how much of the relative states it will visit "
            "the labels cover."
        ),
        neighbours: str = typer.Option(
            "pairs", "--neighbours", help="pairs: every label row a sample (the paper); sum: every vehicle at one "
            "time a sample whose force is the network summed over its neighbours (campaigns of 3 or more "
            "vehicles, as Neural-Swarm2 sums over neighbours)."
        ),
        steps: int | None = typer.Option(
            None, "--steps", help="Exactly this many optimizer steps (the fast schedule's bound is 12,000-16,000)."
        ),
        focus_radius: float = typer.Option(
            1.0, "--focus-radius", callback=number_check(above=0.0),
            help="Horizontal radius (m) of the interaction region --focus-weight draws more often."
        ),
        weight_decay: float = typer.Option(
            0.0, "--weight-decay", callback=number_check(at_least=0.0),
            help="AdamW's decoupled weight decay (0: Adam, as the paper)."
        ),
        gate_height: float | None = typer.Option(
            None, "--gate-height", callback=number_check(at_least=0.0),
            help="Train on the neighbours above the ego by more than this (m), as the NMPC asks the network (the "
            "plan's gating); the others add nothing to a vehicle's force (default: all)."
        ),
        gate_radius: float | None = typer.Option(
            None, "--gate-radius", callback=number_check(above=0.0),
            help="... and within this horizontal distance (m) (default: any)."
        ),
        weighting: str = typer.Option(
            "none", "--weighting", help="'uncertainty': draw each label in proportion to 1 / fd_sigma_n^2 (its "
            "stated uncertainty: noisy flights and samples weigh less); 'none': every label alike."
        ),
        input_scaling: str = typer.Option(
            "none", "--input-scaling", help="'data': train on each feature less the training rows' mean over its "
            "std (folded into the exported first layer, which still takes m, m/s); 'none': on the raw features."
        ),
        inputs: str = typer.Option(
            "paper", "--inputs", help="The network's inputs: 'paper', neighbour - ego position and velocity (6); "
            "'air', those and the ego's own velocity (9, world ENU; the label table's vx_mps, vy_mps, vz_mps), so "
            "the neighbour's velocity relative to still air is an input too; 'wake', the same nine seen as the "
            "paper's six with the horizontal position where the neighbour was when its wake left it (--wake-speed)."
        ),
        wake_speed: float = typer.Option(
            None, "--wake-speed", help="The 'wake' inputs' sinking speed (m/s; default: chosen from the labels, the "
            "least held-out F_z error of a nearest-neighbour regression in the interaction region)."
        ),
        keep: str = typer.Option(
            "best", "--keep", help="'best': keep the weights of the lowest validation loss (blocks of the train "
            "rows); 'last': the schedule's last weights (the validation loss is still reported)."
        ),
        envelope: bool = typer.Option(
            True, "--envelope/--no-envelope", help="State the bundle's envelope: beyond its training support the "
            "force fades to zero, and |F| is bounded by 1.25 x the 99.9th percentile of the labels' |F|."
        ),
        deterministic: bool = deterministic_option(),
        overwrite: bool = overwrite_option(),
    ) -> None:
        """Train the downwash network for every γ and compare them (table, Fig. 6 maps, out-of-support check)."""
        from ndp_cli.learn.schedules import FAST, PAPER
        from ndp_cli.learn.sweep import TrainOptions, run_sweep

        apply_deterministic(deterministic)
        gammas = _parse_gammas(gamma)
        try:
            hidden_sizes = tuple(int(v) for v in hidden.split(",") if v.strip())
        except ValueError:
            raise NdpError(f"--hidden {hidden!r}: expected comma-separated integers, e.g. 128,64,128") from None
        if not hidden_sizes or min(hidden_sizes) < 1:
            raise NdpError(f"--hidden {hidden!r}: expected one or more layer sizes of at least 1, e.g. 128,64,128")
        if device not in ("auto", "cpu", "cuda"):
            raise NdpError(f"--device {device!r}: expected auto, cpu or cuda")
        schedule = PAPER if paper else FAST
        if epochs is not None:
            if epochs < 1:
                raise NdpError(f"--epochs {epochs}: expected at least 1")
            schedule = schedule.with_epochs(epochs)
        if max_wall_s is not None:
            if not (math.isfinite(max_wall_s) and max_wall_s > 0):
                raise NdpError(f"--max-wall-s {max_wall_s}: expected a positive number of seconds")
            schedule = schedule.replace(max_wall_s=max_wall_s)
        if steps is not None:
            if steps < 1:
                raise NdpError(f"--steps {steps}: expected at least 1")
            schedule = schedule.replace(min_steps=steps, max_steps=steps)
        schedule = schedule.replace(focus_weight=focus_weight, focus_radius_m=focus_radius, weight_decay=weight_decay,
                                    keep=keep)

        if workers is not None and workers < 1:
            raise NdpError(f"--workers {workers}: expected at least 1")
        options = TrainOptions(
            gammas=gammas, schedule=schedule, hidden=hidden_sizes, seed=seed[0],
            seeds=tuple(seed) if len(seed) > 1 else (), workers=workers, device=device,
            executor=executor, ray_address=ray_address, coverage_plan=str(plan) if plan is not None else None,
            neighbours=neighbours, deterministic=deterministic, gate_height_m=gate_height, gate_radius_m=gate_radius,
            weighting=weighting, envelope=envelope, input_scaling=input_scaling, inputs=inputs,
            wake_speed_mps=wake_speed,
        )

        def on_done(g: float, row: dict | None, error: str | None) -> None:
            if row is not None:
                console.print(f"γ = {g:g}: test MSE {row['test']['mse']:.5f} N² in {row['wall_s']:.1f} s")
            else:
                err_console.print(f"γ = {g:g} failed: {error}")

        console.print(f"training γ = {', '.join(f'{g:g}' for g in gammas)} with the {schedule.name} schedule")
        sources = [labels, *more_labels] if more_labels else labels
        result = run_sweep(sources, out, options, on_done=on_done, overwrite=overwrite,
                           test_labels=list(test_labels) or None)
        for line in _table(result.rows):
            console.print(line, soft_wrap=True)
        rec = result.recommendation
        if rec["gamma"] is None:
            console.print(f"suggestion: none ({rec['reason']}); rule: {rec['rule']}", soft_wrap=True)
        else:
            console.print(f"suggestion: γ = {rec['gamma']:g} ({rec['reason']}); rule: {rec['rule']}", soft_wrap=True)
        for row in result.rows:
            oos = row["out_of_support"]
            if oos.get("bounded_by", "none") != "none":
                console.print(f"γ = {row['gamma']:g}: outside its support the bare network reaches "
                              f"{oos['raw_max_force_n']:.3g} N ({'within' if oos['raw_passed'] else 'beyond'} the "
                              f"{oos['limit_n']:.3g} N limit); the bundle's envelope fades it to zero and bounds |F| "
                              f"to {row['envelope_max_force_n']:.3g} N", soft_wrap=True)
        for row in result.rows:
            if row.get("complete") is False:
                err_console.print(f"γ = {row['gamma']:g}: INCOMPLETE, stopped by the wall cap after "
                                  f"{row['steps_run']} of {row['steps_planned']} optimizer steps; it is not the "
                                  "model the schedule defines (a re-run trains it again)", soft_wrap=True)
        if result.coverage is not None:
            console.print(f"coverage of {plan}: {result.coverage.describe()}", soft_wrap=True)
        console.print(f"wrote {result.metrics_path}" + (f", {result.figure_path}" if result.figure_path else ""))
        if result.failures:
            failed = "; ".join(f"γ = {f['gamma']:g}: {f['error']}" for f in result.failures)
            raise NdpError(f"{len(result.failures)} γ failed ({failed}); the others' bundles are in {out}")
