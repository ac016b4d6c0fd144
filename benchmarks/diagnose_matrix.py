"""Confusion matrix of ``ndp diagnose`` over hidden-effect flights.

For every generator case and seed: simulate (all seeds of a case in one batch),
diagnose without figures, and score the top-named effect against the hidden
truth (pairs: either of the two counts), its primary parameter within 15 %,
and null false discoveries. Prints the matrix, then one line of figures.

    .venv/bin/python benchmarks/diagnose_matrix.py [--seeds 10] [--cases a,b]

Figures are from a shared, loaded machine: wall times are noisy.
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics
import tempfile
import time
from pathlib import Path

from ndp_cli.diagnose.generator import CASES, generate_flights, write_flight
from ndp_cli.diagnose.stage import NO_DISCREPANCY, DiagnoseOptions, diagnose
from ndp_cli.model.effects import EFFECTS
from ndp_cli.model.vehicle import load_vehicle


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--cases", default=",".join(CASES))
    args = ap.parse_args()
    cases = args.cases.split(",")
    vehicle = load_vehicle()
    opts = dataclasses.replace(DiagnoseOptions(), figures=False)
    rows: dict[str, dict[str, int]] = {}
    walls, gen_walls = [], []
    correct = total = null_false = null_total = param_ok = param_total = 0
    with tempfile.TemporaryDirectory() as tmp:
        for case in cases:
            t0 = time.perf_counter()
            flights = generate_flights(case, list(range(1000, 1000 + args.seeds)), vehicle)
            gen_walls.append((time.perf_counter() - t0) / args.seeds)
            rows[case] = {}
            for f in flights:
                folder = write_flight(Path(tmp) / f"{case}_{f.seed}", f)
                t0 = time.perf_counter()
                result = diagnose(folder, None, Path(tmp) / f"out_{case}_{f.seed}", options=opts)
                walls.append(time.perf_counter() - t0)
                top = result.named[0].name if result.named else NO_DISCREPANCY
                rows[case][top] = rows[case].get(top, 0) + 1
                if case == "null":
                    null_total += 1
                    null_false += top != NO_DISCREPANCY
                    continue
                total += 1
                if top in f.truth:
                    correct += 1
                    primary = EFFECTS[top].primary
                    want = f.truth[top][primary]
                    got = result.named[0].parameters[primary]["value"]
                    param_total += 1
                    param_ok += abs(got - want) <= 0.15 * abs(want)
            print(f"{case:<36} " + ", ".join(f"{k}: {v}" for k, v in sorted(rows[case].items())), flush=True)
    labels = sorted({k for r in rows.values() for k in r})
    print("\nconfusion matrix (rows: hidden case, columns: top-named)")
    print(" " * 36 + " ".join(f"{label[:10]:>10}" for label in labels))
    for case in cases:
        print(f"{case:<36}" + " ".join(f"{rows[case].get(label, 0):>10}" for label in labels))
    acc = correct / max(total, 1)
    fdr = null_false / max(null_total, 1)
    print(
        f"diagnose_matrix seeds={args.seeds} cases={len(cases)} top1_accuracy={acc:.3f} "
        f"null_false_discovery={fdr:.3f} parameter_within_15pct={param_ok / max(param_total, 1):.3f} "
        f"median_diagnosis_s={statistics.median(walls):.2f} p90_diagnosis_s={sorted(walls)[int(0.9 * len(walls))]:.2f} "
        f"median_generation_s_per_flight={statistics.median(gen_walls):.2f}"
    )


if __name__ == "__main__":
    main()
