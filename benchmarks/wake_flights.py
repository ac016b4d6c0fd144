"""NDP-NMPC flown with the ``wake`` inputs against the paper's, on chains the air family already ran.

    .venv/bin/python benchmarks/air_family.py --shapes narrow_jet formula --seeds 1 --rounds 1 --out runs/af
    .venv/bin/python benchmarks/wake_flights.py --out runs/af --shapes narrow_jet formula --seeds 1 \
        [--speeds 6 auto] [--train-seeds 0 1 2]

For every shape and seed in ``--out`` (``benchmarks/air_family.py``'s folders: the chain's labels, plan, flight
seed and oracle), γ = 4 is trained again on the chain's labels with the chain's options from each training seed,
once with the paper's inputs and once per wake speed with the ``wake`` inputs (:mod:`ndp_cli.model.wake`; "auto":
the speed chosen from the labels), and NDP-NMPC is flown with each network for the chain's rounds and flight seed
(:func:`ndp_cli.pipeline.air.retrained_runs`). The paper's inputs are the baseline of the same code and run. It
prints the lower vehicle's z RMSE per network, its ratio to the oracle's, the mean over the training seeds, and
the prediction's zone mean ratio to the applied downwash. Ends with one ``wake_flights key=value ...`` line.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from air_family import _scenario  # noqa: E402

from ndp_cli.pipeline.air import AirOptions, retrained_runs  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=ROOT / "runs" / "air_family", help="the air family's folder")
    ap.add_argument("--shapes", nargs="+", default=["narrow_jet", "formula"])
    ap.add_argument("--seeds", nargs="+", type=int, default=[1])
    ap.add_argument("--speeds", nargs="+", default=["6"], help="wake speeds (m/s), or 'auto': chosen from labels")
    ap.add_argument("--train-seeds", nargs="+", type=int, default=[0, 1, 2])
    args = ap.parse_args()
    figures: dict[str, float] = {}
    for shape in args.shapes:
        for seed in args.seeds:
            folder = args.out / shape / f"seed{seed}"
            record = json.loads((folder / "result.json").read_text())
            oracle, observer = record["z_m"]["oracle"], record["z_m"]["nmpc-observer"]
            print(f"## {shape} seed {seed}: oracle {100 * oracle:.2f} cm, observer {100 * observer:.2f} cm", flush=True)
            for speed in ["paper", *args.speeds]:
                inputs = "paper" if speed == "paper" else "wake"
                wake = None if speed in ("paper", "auto") else float(speed)
                field = Path(record["field_bundle"]) if record.get("field_bundle") else None  # the bundle shape's
                options = AirOptions(out=folder, scenario=_scenario(shape, args.out, field), seed=seed,
                                     rounds=len(record["z_rounds_m"]["nmpc"]), plan=args.out / "paper_experiment.toml",
                                     train_seeds=tuple(args.train_seeds), inputs=inputs, wake_speed_mps=wake)
                runs = retrained_runs(options, record["lower"], tag=f"{inputs}{'' if inputs == 'paper' else speed}_")
                z = [runs[k]["z_m"] for k in args.train_seeds]
                mean = sum(z) / len(z)
                chosen = ""
                if speed == "auto":
                    meta = json.loads((folder / f"train_wakeauto_seed{args.train_seeds[0]}" / "gamma_4" /
                                       "meta.json").read_text())
                    chosen = f" (chosen: {meta['input_map']['wake_speed_mps']} m/s)"
                zone = [runs[k]["timing"].get("zone_mean_ratio") for k in args.train_seeds]
                print(f"{speed:>6}{chosen}: ndp-nmpc by training seed "
                      + " / ".join(f"{100 * v:.2f}" for v in z) + f" cm; mean {100 * mean:.2f} cm = "
                      f"{mean / oracle:.3f}x the oracle, {mean / observer:.3f}x the observer; zone mean ratio "
                      + " / ".join(f"{v:.3f}" for v in zone if v is not None), flush=True)
                figures[f"{shape}_s{seed}_{speed}_vs_oracle"] = round(mean / oracle, 3)
    print("wake_flights " + " ".join(f"{k}={v}" for k, v in figures.items()))


if __name__ == "__main__":
    main()
