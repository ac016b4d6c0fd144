"""The demo chain's time: wall and CPU seconds of ``ndp demo``, as scheduled now and one stage after another.

    .venv/bin/python benchmarks/demo_chain.py [--campaign-s 300] [--rounds 3] [--repeats 1] [--deterministic]
                                              [--only overlap|sequential] [--out /tmp/demo_chain]

Each repeat runs the demo twice in fresh processes, alternating: ``overlap`` (the default schedule: the flights
that need no model on a background process pool beside the campaign, the diagnosis and the training, the network's
on every core once the model is there; the campaign's SITL served in the client's thread) and ``sequential`` (the
baseline in the same run: every stage and flight one after another in one process, the campaign's SITL in its own
process over UDP). CPU seconds are the demo process's and all its children's (user + system). The two ``demo.json``
must agree in everything but paths and wall times: the figures are the same, only the schedule differs.

Where the default demo's time went (seed 1, one stage after another, load 1.1-1.4 on 2 cores: 131.9 s wall, 135 s
CPU): the campaign 43.2 s (the UDP lockstep: the SITL process and the client take turns, one core busy), the
training 25.5 s (both γ at once, two cores), the diagnosis 10.3 s, the 18 rounds flown 46.8 s (one core), the
report 2.3 s, ingest and labels 0.6 s. The flights of nmpc and nmpc-observer, and nmpc's with the augmented model,
wait on nothing the training makes: they fill the core the campaign and the diagnosis leave idle.

Measured since (2 shared cores, other people's jobs on them at load 2-4, so the wall times are inflated): one run
pair, 198.0 s overlapped (its background flights then at a lower priority, which a busy machine left for last: the
nmpc-observer run ended 171 s in, after the training; they run at the machine's priority now) against 211.4 s one
stage after another, 151.8 against 144.5 CPU s, the same demo.json; overlapped alone at load 1.9-3.7: 169.0 s,
149.2 CPU s. The 300 s campaign alone: 31.9 CPU s with its SITL served in the client's thread against 39.6 s (18.5
client + 21.1 SITL process) over two processes, 45.2 against 60.6 s wall at load 3.4-4.0, the same bytes.

Figures are medians of the repeats; the machine is shared, so the wall times are noisy (the load is printed).
Ends with one line of ``key=value`` figures.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path

VARIANTS = ("overlap", "sequential")
_IGNORED = ("stage_wall_s", "report", "plan", "augmented_model")  # paths and wall times


def _child(variant: str, out: str, campaign_s: float, rounds: int) -> None:
    """In a fresh process: the demo with ``variant``'s schedule."""
    from ndp_cli.pipeline.demo import load_demo_options, run_demo

    if variant == "sequential":
        import functools

        import ndp_cli.sim.lockstep as lockstep

        lockstep.fly_references = functools.partial(lockstep.fly_references, sitl_process=True)
    options = load_demo_options(Path(__file__).resolve().parents[1] / "pipelines" / "demo.toml", out=Path(out),
                                campaign_s=campaign_s, rounds=rounds, overlap=variant == "overlap")
    run_demo(options)


def _numbers(doc):
    if isinstance(doc, dict):
        return {k: _numbers(v) for k, v in doc.items() if k not in _IGNORED}
    if isinstance(doc, list):
        return [_numbers(v) for v in doc]
    return doc


def _run(variant: str, out: Path, args) -> dict:
    env = dict(os.environ)
    if args.deterministic:
        from ndp_cli import numerics

        env |= numerics.pinned_environment() | {numerics.DETERMINISTIC_VARIABLE: "1"}
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    load = os.getloadavg()[0]
    t0 = time.perf_counter()
    subprocess.run([sys.executable, __file__, "--child", variant, "--out", str(out), "--campaign-s",
                    str(args.campaign_s), "--rounds", str(args.rounds)], env=env, check=True)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    doc = json.loads((out / "demo.json").read_text())
    return {"wall_s": wall, "cpu_s": cpu, "load_1m": load, "doc": doc,
            "stages": {k: round(v, 1) for k, v in sorted(doc["stage_wall_s"].items())}}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--campaign-s", type=float, default=300.0)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument("--deterministic", action="store_true", help="the bit-reproducible mode (NDP_DETERMINISTIC=1)")
    ap.add_argument("--only", choices=VARIANTS, help="one schedule only (no baseline)")
    ap.add_argument("--out", type=Path, default=Path("/tmp/demo_chain"))
    ap.add_argument("--child", choices=VARIANTS, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        _child(args.child, str(args.out), args.campaign_s, args.rounds)
        return
    variants = (args.only,) if args.only else VARIANTS
    runs: dict[str, list[dict]] = {v: [] for v in variants}
    for rep in range(args.repeats):
        for v in variants:
            r = _run(v, args.out / f"{v}_{rep}", args)
            runs[v].append(r)
            print(f"{v} repeat {rep + 1}: wall {r['wall_s']:.1f} s, CPU {r['cpu_s']:.1f} s, load {r['load_1m']:.2f}; "
                  f"stages {r['stages']}", flush=True)
    figures = {}
    for v in variants:
        figures[f"{v}_wall_s"] = statistics.median(r["wall_s"] for r in runs[v])
        figures[f"{v}_cpu_s"] = statistics.median(r["cpu_s"] for r in runs[v])
    docs = [_numbers(r["doc"]) for v in variants for r in runs[v]]
    same = all(d == docs[0] for d in docs)
    if len(variants) == 2:
        figures["speedup"] = figures["sequential_wall_s"] / figures["overlap_wall_s"]
    comparison = runs[variants[0]][0]["doc"]["comparison"]
    line = " ".join(f"{k}={v:.2f}" for k, v in figures.items())
    print(f"demo_chain campaign_s={args.campaign_s:g} rounds={args.rounds} repeats={args.repeats} {line} "
          f"reduction_pct={comparison['reduction_pct']:.4f} same_numbers={same} load_1m={os.getloadavg()[0]:.2f}")
    if not same:
        sys.exit("the schedules gave different numbers in demo.json")


if __name__ == "__main__":
    main()
