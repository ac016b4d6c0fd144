"""A process's later ``ndp fly`` rounds: the kept horizons and models against building them anew.

    .venv/bin/python benchmarks/fly_rounds.py [--pairs 5] [--controllers nmpc nmpc-observer] [--plan FILE]

A lockstep round asks its trajectory servers for the same control instants every time, so the flight path's flat
outputs (and, where no disturbance sequence is compensated, the whole reference) of a process's first round serve
its later ones (``ndp_cli.control.reference``); the NMPC's model is built once a process too
(``ndp_cli.control.nmpc.nmpc_functions``). Each pair flies one round of ``pipelines/paper_experiment.toml``
(``--plan`` another; in-process lockstep SITL, seed 1) with nothing kept and one with what the round before it
kept, in turn, in this process; a round that fills them is flown before each kept round and not counted.
Figures: medians over the pairs of the round's CPU and wall seconds, and of the ratio kept / anew pair by pair. Both
rounds' tracking tables are asserted equal in every column but the measured times.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import pandas as pd

import ndp_cli.control.reference as reference
from ndp_cli.control import codegen, nmpc
from ndp_cli.fly.options import FlyOptions
from ndp_cli.fly.stage import fly
from ndp_cli.plan.files import load_plan

PLAN = Path(__file__).resolve().parents[1] / "pipelines" / "paper_experiment.toml"
TIMED_COLUMNS = ("solve_time_us", "step_time_us", "command_latency_us")


def _keep(on: bool) -> None:
    for memo in (reference._FLAT_MEMO, reference._REFERENCE_MEMO):
        memo.size = reference.MEMO_HORIZONS if on else 0
        if not on:
            memo.clear()
    if not on:  # a first round builds its NMPC's model too (each round's later vehicles of that kind reuse it)
        nmpc._BUILT.clear()
        codegen._LIBRARIES.clear()


def _round(controller: str, plan_path: Path = PLAN) -> tuple[float, float, pd.DataFrame]:
    plan = load_plan(plan_path).replace(rounds=1)
    with tempfile.TemporaryDirectory() as tmp:
        cpu0, wall0 = time.process_time(), time.perf_counter()
        result = fly(plan, Path(tmp) / "run", FlyOptions(controller=controller, seed=1))
        cpu, wall = time.process_time() - cpu0, time.perf_counter() - wall0
        if result.status != "complete":
            raise RuntimeError(f"the round did not complete: {result.failure}")
        table = pd.read_parquet(Path(tmp) / "run" / "rounds" / "round_01" / "tracking.parquet")
    return cpu, wall, table.drop(columns=[c for c in TIMED_COLUMNS if c in table.columns])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pairs", type=int, default=5)
    ap.add_argument("--controllers", nargs="+", default=["nmpc", "nmpc-observer"])
    ap.add_argument("--plan", type=Path, default=PLAN, help="e.g. pipelines/crossing5.toml (five vehicles)")
    args = ap.parse_args()
    _round(args.controllers[0], args.plan)  # generated code compiled and loaded, imports done
    summary = []
    for controller in args.controllers:
        anew, kept, ratios = [], [], []
        for _ in range(args.pairs):
            _keep(False)
            a = _round(controller, args.plan)
            _keep(True)
            _round(controller, args.plan)  # the first round of a process: it fills the horizons
            k = _round(controller, args.plan)
            pd.testing.assert_frame_equal(a[2], k[2])
            anew.append(a)
            kept.append(k)
            ratios.append(k[0] / a[0])
        print(f"{controller}: a round's CPU {statistics.median(x[0] for x in kept):.2f} s kept against "
              f"{statistics.median(x[0] for x in anew):.2f} s anew (wall {statistics.median(x[1] for x in kept):.2f} "
              f"against {statistics.median(x[1] for x in anew):.2f} s); kept / anew {statistics.median(ratios):.3f} "
              f"(min {min(ratios):.3f}, max {max(ratios):.3f}, {args.pairs} pairs); the same tracking table")
        summary.append(f"{controller}_kept_over_anew={statistics.median(ratios):.3f}")
    _keep(True)
    print("fly_rounds " + " ".join(summary))


if __name__ == "__main__":
    main()
