"""The augmented model ``ndp label --model FILE`` subtracts: labels are the residual beyond it.

``FILE`` is a vehicle file with ``[effects]`` (``augmented_model.toml`` from
``ndp diagnose``). Every effect in it is subtracted from the label at the
logged state, in its flight form (:meth:`ndp_cli.model.effects.Effect.force_W`,
world ENU, N, the collective thrust from the logged rotor thrusts), except the
interaction effects (``downwash``): the neighbour's downwash is what the network
learns, so it stays in the labels and the manifest says so.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from ndp_cli import tables
from ndp_cli.artifacts import sha256_file
from ndp_cli.errors import InputDataError, VehicleFileError
from ndp_cli.model.effects import Effect, EffectInputs, load_effects, total_wrench
from ndp_cli.model.vehicle import Vehicle, load_vehicle

_DATA = {"rotor_speed": "rotor speeds or rotor thrusts", "battery": "the battery voltage (vbat_v)",
         "neighbor": "a neighbour"}
_FREE_FIELDS = ("name", "description", "provenance", "effects")  # may differ between --vehicle and --model


@dataclasses.dataclass(frozen=True)
class LabelModel:
    """The model's vehicle, the effects subtracted from the labels and those left in them."""

    path: Path
    vehicle: Vehicle
    subtracted: tuple[Effect, ...]
    left_in_labels: tuple[str, ...]

    def manifest(self) -> dict[str, Any]:
        return {"path": str(self.path), "sha256": sha256_file(self.path),
                "subtracted": {e.name: e.values for e in self.subtracted},
                "left_in_labels": list(self.left_in_labels)}

    def force_W(self, part: pd.DataFrame, thrusts_n: np.ndarray, source: Path | None = None) -> np.ndarray:
        """The subtracted effects' force (n, 3) over one evenly sampled piece of one vehicle's flight table."""
        n = len(part)
        if not self.subtracted:
            return np.zeros((n, 3))
        v = self.vehicle
        speeds = np.sqrt(np.maximum(np.asarray(thrusts_n, dtype=float), 0.0) / v.k_t_n_per_krpm2)
        if all(c in part.columns for c in tables.ROTOR_SPEED):
            logged = part[list(tables.ROTOR_SPEED)].to_numpy(dtype=float)
            speeds = np.where(np.isfinite(logged), logged, speeds)
        vbat = None
        if tables.BATTERY[0] in part.columns and np.all(np.isfinite(part[tables.BATTERY[0]].to_numpy(float))):
            vbat = part[tables.BATTERY[0]].to_numpy(dtype=float)
        inputs = EffectInputs(
            v, part["t_s"].to_numpy(dtype=float), part[list(tables.POSITION)].to_numpy(dtype=float),
            part[list(tables.VELOCITY)].to_numpy(dtype=float), part[list(tables.QUATERNION)].to_numpy(dtype=float),
            part[list(tables.BODY_RATE)].to_numpy(dtype=float), speeds, vbat,
        )
        for e in self.subtracted:
            missing = e.missing(inputs)
            if missing:
                raise InputDataError(
                    f"effect '{e.name}' of the --model file needs {' and '.join(_DATA[m] for m in missing)}, "
                    "which the flight table lacks", path=source, field=f"effects.{e.name}.{e.primary}")
        return total_wrench(self.subtracted, inputs)[0]


def load_label_model(model_file: str | Path, vehicle_file: str | Path | None = None) -> LabelModel:
    """The ``--model`` file's vehicle and effects; with ``--vehicle`` too, their vehicle parameters must agree."""
    path = Path(model_file)
    model = load_vehicle(path)
    effects = load_effects(model, path)  # unknown effects and values out of range raise, naming the field
    if vehicle_file is not None:
        base = load_vehicle(vehicle_file)
        for f in dataclasses.fields(Vehicle):
            if f.name not in _FREE_FIELDS and getattr(base, f.name) != getattr(model, f.name):
                raise VehicleFileError(
                    f"{f.name} is {getattr(model, f.name)!r} here but {getattr(base, f.name)!r} in --vehicle "
                    f"{vehicle_file}; give the augmented model alone (it holds the vehicle)", path=path, field=f.name)
    return LabelModel(path, model, tuple(e for e in effects if not e.interaction),
                      tuple(e.name for e in effects if e.interaction))
