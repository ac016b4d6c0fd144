"""``ndp sitl sysid-data``: load-cell and bifilar recordings of the SITL's true vehicle.

The recordings come from :mod:`ndp_cli.sysid.recordings` run on the *true*
vehicle of a scenario (mass and k_t changed as the scenario says, its motor
time constant), in the CSV formats ``ndp sysid`` reads. ``setup.json`` holds
what an experimenter knows (pendulum geometry, the weighed mass); the true
vehicle file is written under ``truth/`` for scoring only.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

from ndp_cli.artifacts import make_manifest, write_json_atomic
from ndp_cli.sim.scenario import Scenario
from ndp_cli.sim.world import true_vehicle

SYSID_DATA_SCHEMA_VERSION = 1


@dataclasses.dataclass(frozen=True)
class SysidDataOptions:
    seed: int = 0
    wire_separation_m: float = 0.25
    wire_length_m: float = 1.0


@dataclasses.dataclass(frozen=True)
class SysidDataResult:
    loadcell: list[Path]
    bifilar: dict[str, Path]
    setup: Path
    truth_vehicle: Path


def write_sysid_data(out_dir: str | Path, scenario: Scenario | None = None,
                     opts: SysidDataOptions = SysidDataOptions()) -> SysidDataResult:
    from ndp_cli.model.vehicle import load_vehicle
    from ndp_cli.sysid.recordings import simulate_bifilar, simulate_loadcell, write_recording_csv

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    scen = scenario or Scenario()
    vehicle = true_vehicle(load_vehicle(scen.vehicle_file), scen)
    loadcell = [
        write_recording_csv(simulate_loadcell(vehicle, seed=opts.seed, pair_spin=1), out / "loadcell.csv"),
        write_recording_csv(simulate_loadcell(vehicle, seed=opts.seed + 10, pair_spin=-1), out / "loadcell_cw.csv"),
    ]
    bifilar = {}
    for k, axis in enumerate("xyz"):
        frame = simulate_bifilar(vehicle, axis, seed=opts.seed + 1 + k, wire_separation_m=opts.wire_separation_m,
                                 wire_length_m=opts.wire_length_m)
        bifilar[axis] = write_recording_csv(frame, out / f"bifilar_{axis}.csv")
    setup = write_json_atomic(out / "setup.json", {
        "mass_kg": vehicle.mass_kg,
        "wire_separation_m": opts.wire_separation_m,
        "wire_length_m": opts.wire_length_m,
        "loadcell": {"loadcell.csv": "rotor pair spin +1 (ccw)", "loadcell_cw.csv": "rotor pair spin -1 (cw)"},
        "commands": [f"ndp sysid loadcell {out / 'loadcell.csv'}"]
        + [f"ndp sysid bifilar {bifilar[a]} --axis {a} --mass-kg {vehicle.mass_kg:.6g} "
           f"--wire-separation-m {opts.wire_separation_m} --wire-length-m {opts.wire_length_m}" for a in "xyz"],
    })
    truth_dir = out / "truth"
    truth_dir.mkdir(exist_ok=True)
    truth_vehicle = vehicle.save(truth_dir / "vehicle.toml")
    write_json_atomic(out / "manifest.json", make_manifest(
        "sitl-sysid-data", SYSID_DATA_SCHEMA_VERSION, inputs=[scen.vehicle_file] if scen.vehicle_file else [],
        parameters={"seed": opts.seed, "scenario_seed": scen.seed, "mass_scale": scen.true_vehicle.mass_scale,
                    "k_t_scale": scen.true_vehicle.k_t_scale},
    ))
    return SysidDataResult(loadcell, bifilar, setup, truth_vehicle)
