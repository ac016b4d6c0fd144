"""Writing identified parameters into a vehicle file, with their provenance.

Changes go through :meth:`Vehicle.replace`, so every other field is kept; the caller
saves with :meth:`Vehicle.save` (atomic). Each identified field gets a provenance table:
the stage, the input file and its sha256, the UTC time, and the fit quality.
"""

from __future__ import annotations

import datetime as _dt
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from ndp_cli import __version__
from ndp_cli.artifacts import sha256_file
from ndp_cli.model.vehicle import Vehicle
from ndp_cli.sysid.bifilar import AXES, BifilarResult
from ndp_cli.sysid.loadcell import LoadCellResult


def _record(stage: str, input_path: str | Path, **quality: Any) -> dict[str, Any]:
    return {
        "source": f"ndp {stage}",
        "tool_version": __version__,
        "input": str(input_path),
        "input_sha256": sha256_file(input_path),
        "date_utc": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
        **{k: v for k, v in quality.items() if v is not None},
    }


def apply_loadcell(vehicle: Vehicle, result: LoadCellResult, input_path: str | Path) -> Vehicle:
    """``vehicle`` with k_t, k_q and (when fitted) the motor time constant from ``result``."""
    changes: dict[str, Any] = {"k_t_n_per_krpm2": result.k_t.value, "k_q_nm_per_krpm2": result.k_q.value}
    n = len(result.spinning)
    provenance = {
        "k_t_n_per_krpm2": _record(
            "sysid loadcell", input_path, standard_error=result.k_t.standard_error, r2=result.k_t.r2, n_plateaus=n
        ),
        "k_q_nm_per_krpm2": _record(
            "sysid loadcell", input_path, standard_error=result.k_q.standard_error, r2=result.k_q.r2, n_plateaus=n
        ),
    }
    if result.motor_time_constant_s is not None:
        changes["motor_time_constant_s"] = result.motor_time_constant_s
        provenance["motor_time_constant_s"] = _record(
            "sysid loadcell",
            input_path,
            standard_error=result.motor_time_constant_se_s,
            n_steps=len(result.steps),
        )
    return vehicle.replace(provenance=provenance, **changes)


def apply_bifilar(vehicle: Vehicle, result: BifilarResult, input_path: str | Path) -> Vehicle:
    """``vehicle`` with the inertia about ``result.axis`` replaced; the other two axes kept."""
    i = AXES.index(result.axis)
    inertia = list(vehicle.inertia_kgm2)
    inertia[i] = result.inertia_kgm2
    old = vehicle.provenance.get("inertia_kgm2")
    per_axis: dict[str, Any] = dict(old) if isinstance(old, Mapping) else {a: old for a in AXES if old is not None}
    o = result.options
    per_axis[result.axis] = _record(
        "sysid bifilar",
        input_path,
        standard_error=result.inertia_se_kgm2,
        period_s=result.period_s,
        period_standard_error_s=result.period_se_s,
        n_periods=result.n_periods,
        r2=result.r2,
        mass_kg=o.mass_kg,
        wire_separation_m=o.wire_separation_m,
        wire_length_m=o.wire_length_m,
        gravity_mps2=o.gravity_mps2,
    )
    return vehicle.replace(provenance={"inertia_kgm2": per_axis}, inertia_kgm2=tuple(inertia))
