"""``ndp vehicle``: show and check vehicle files."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import typer

from ndp_cli.commands._common import console, stage_errors


def register(app: typer.Typer) -> None:
    group = typer.Typer(help="Show and check vehicle parameter files (TOML).", no_args_is_help=True)

    @group.command("show")
    @stage_errors
    def show(path: Path = typer.Argument(..., help="Vehicle TOML file.")) -> None:
        """Print the vehicle file and its derived figures."""
        from ndp_cli.model.vehicle import load_vehicle

        v = load_vehicle(path)
        console.print(v.to_toml(), markup=False)
        console.print("derived figures:")
        rows = [
            ("weight", f"{v.weight_n:.4f} N"),
            ("hover rotor speed", f"{v.hover_rotor_speed_krpm:.4f} kRPM"),
            ("hover thrust per rotor", f"{v.hover_thrust_per_rotor_n:.4f} N"),
            ("maximum collective thrust", f"{v.max_collective_thrust_n:.4f} N"),
            ("thrust/weight", f"{v.thrust_to_weight:.2f}"),
        ]
        for name, value in rows:
            console.print(f"  {name:<26} {value}")
        console.print("  allocation matrix G ([f_c, tau_x, tau_y, tau_z] = G [f_1..f_4]):")
        with np.printoptions(precision=6, suppress=True):
            for row in v.allocation_matrix:
                console.print("    " + "  ".join(f"{x:+.6f}" for x in row))

    app.add_typer(group, name="vehicle", help="Show and check vehicle parameter files (TOML).")
