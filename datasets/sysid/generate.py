"""Generate the sample sysid recordings in this folder from the paper's vehicle (Table I).

    .venv/bin/python datasets/sysid/generate.py [--out-dir datasets/sysid] [--seed 2024]

Writes ``loadcell.csv`` (rotors 1 and 2, the ccw diagonal pair) and
``bifilar_x.csv``, ``bifilar_y.csv``, ``bifilar_z.csv`` with the simulators of
:mod:`ndp_cli.sysid.recordings`; the pendulum set-up is ``BIFILAR_SETUP`` below (also
in CARD.md). The same seed gives the same files byte for byte.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from ndp_cli.model.vehicle import load_vehicle
from ndp_cli.sysid.recordings import simulate_bifilar, simulate_loadcell, write_recording_csv

BIFILAR_SETUP = {"wire_separation_m": 0.25, "wire_length_m": 1.0}  # the vehicle alone hangs: m = mass_kg
SEED = 2024


def generate(out_dir: Path, seed: int = SEED) -> list[Path]:
    vehicle = load_vehicle()  # the paper's Table I vehicle
    written = [write_recording_csv(simulate_loadcell(vehicle, seed=seed, pair_spin=1), out_dir / "loadcell.csv")]
    for k, axis in enumerate("xyz"):
        frame = simulate_bifilar(vehicle, axis, seed=seed + 1 + k, **BIFILAR_SETUP)
        written.append(write_recording_csv(frame, out_dir / f"bifilar_{axis}.csv"))
    return written


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out-dir", type=Path, default=Path(__file__).resolve().parent)
    parser.add_argument("--seed", type=int, default=SEED)
    args = parser.parse_args()
    for path in generate(args.out_dir, args.seed):
        print(f"{path} ({path.stat().st_size} bytes)")


if __name__ == "__main__":
    main()
