"""Confusion matrix of ``ndp diagnose`` over hidden-effect flights, beside its generic peer.

``--source sitl`` (the claim): every case of :mod:`benchmarks.scripted.sitl_cases` is flown per seed in the
lockstep SITL through MAVLink (the SITL's own physics for the hidden effect), logged as MCAP, ingested,
diagnosed without figures, and also given to the peer (:mod:`benchmarks.scripted.peer`: PySINDy's STLSQ over a
polynomial library of body velocity and rotor speed, threshold by blocked cross-validation, on the same
residual). ``--source generator`` (a fast check): the in-repo scripted flights of
``benchmarks.scripted.flights``.

Scored per flight: the top-named effect against the case (the mass / thrust-coefficient pair counts when the
case's effect is the named one or named as its ambiguous alternative), the recovered quantity within 15 %,
null false discoveries, and across every named effect: negative held-out gains and values at a bound. Per
flight, ndp against the peer: rows where the peer is right and ndp is not must not exist.

    .venv/bin/python benchmarks/diagnose_matrix.py --source sitl [--seeds 5] [--cases a,b] [--no-peer]
    .venv/bin/python benchmarks/diagnose_matrix.py [--seeds 10]        # generator, fast

Figures are from a shared, loaded machine: wall times are noisy.
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from ndp_cli.diagnose.stage import NO_DISCREPANCY, DiagnoseOptions, diagnose  # noqa: E402
from ndp_cli.model.effects import EFFECTS  # noqa: E402
from ndp_cli.model.vehicle import load_vehicle  # noqa: E402


def _at_bound(named: dict, margin: float = 1e-3) -> bool:
    for p in named["parameters"].values():
        lo, hi = p["range"]
        if p["value"] <= lo + margin * (hi - lo) or p["value"] >= hi - margin * (hi - lo):
            return True
    return False


@dataclasses.dataclass
class Row:
    case: str
    seed: int
    top: str
    correct: bool
    param_ok: bool | None
    peer_top: str | None
    peer_correct: bool | None
    negative: int
    at_bound: int
    wall_s: float
    detail: str


def _score(case: str, truth: dict, accept: set, result, recovered) -> tuple[str, bool, bool | None, str]:
    named = result.summary["named"]
    top = named[0]["name"] if named else NO_DISCREPANCY
    if case == "null":
        return top, top == NO_DISCREPANCY, None, ""
    first = named[0] if named else None
    hit = None
    if first is not None:
        if first["name"] in accept:
            hit = (first["name"], {k: p["value"] for k, p in first["parameters"].items()})
        else:
            alt = [a for a in first.get("ambiguous_with", {}) if a in accept]
            if alt:
                hit = (alt[0], first["ambiguous_with"][alt[0]])
    if hit is None:
        return top, False, None, ""
    want = truth[hit[0]]
    got = recovered(case, hit[0], hit[1])
    return top, True, abs(got - want) <= 0.15 * abs(want), f"{hit[0]} {got:.4g} (true {want:.4g})"


def _peer_correct(case: str, accept: set, peer_top: str) -> bool:
    """The peer's rotor-speed terms are the thrust family: right for a mass or a thrust-coefficient error alike."""
    from benchmarks.scripted.peer import NOTHING

    if case == "null":
        return peer_top == NOTHING
    if case in ("mass_error", "thrust_coefficient_error"):
        return peer_top == "thrust_coefficient_error"
    return peer_top in accept


def _run_sitl(args, tmp: Path, opts: DiagnoseOptions) -> list[Row]:
    from benchmarks.scripted import sitl_cases as sc

    vehicle = load_vehicle()
    nominal = sc.nominal_vehicle(tmp / "nominal.toml")
    rows = []
    for ci, case in enumerate(args.cases or sc.CASES):
        for seed in range(args.seeds):
            c = sc.make_case(case, seed)
            t0 = time.perf_counter()
            flight = sc.fly_case(c, tmp / f"{case}_{seed}", port_base=16000 + 100 * ((ci * args.seeds + seed) % 40))
            fly_s = time.perf_counter() - t0
            t0 = time.perf_counter()
            result = diagnose(flight, nominal, tmp / f"{case}_{seed}" / "diag", options=opts)
            wall = time.perf_counter() - t0
            accept = sc.ACCEPT.get(case, set())
            top, ok, pok, detail = _score(case, c.truth, accept, result,
                                          lambda cs, e, v: sc.recovered(cs, e, v, vehicle))
            peer_top = peer_ok = None
            if not args.no_peer:
                from benchmarks.scripted.peer import sindy_peer

                peer_top = sindy_peer(flight, load_vehicle(nominal)).top
                peer_ok = _peer_correct(case, accept, peer_top)
            rows.append(_row(case, seed, top, ok, pok, peer_top, peer_ok, result, wall, detail))
            r = rows[-1]
            print(f"{case:<26} seed {seed}: ndp {top:<28} peer {peer_top or '-':<26} {detail} "
                  f"[named {result.verdict}; negative {r.negative}, at bound {r.at_bound}] "
                  f"(fly {fly_s:.0f} s, diagnose {wall:.1f} s)", flush=True)
    return rows


def _row(case, seed, top, ok, pok, peer_top, peer_ok, result, wall, detail) -> Row:
    named = result.summary["named"]
    negative = sum(1 for e in named if e["heldout_variance_explained"] <= 0
                   or (e.get("heldout_gain_where_it_acts") is not None and e["heldout_gain_where_it_acts"] <= 0))
    bound = sum(1 for e in named if _at_bound(e))
    return Row(case, seed, top, ok, pok, peer_top, peer_ok, negative, bound, wall, detail)


def _run_generator(args, tmp: Path, opts: DiagnoseOptions) -> list[Row]:
    from benchmarks.scripted.flights import CASES, generate_flights, write_flight

    vehicle = load_vehicle()
    rows = []
    for case in args.cases or list(CASES):
        flights = generate_flights(case, list(range(1000, 1000 + args.seeds)), vehicle)
        for f in flights:
            folder = write_flight(tmp / f"{case}_{f.seed}", f)
            t0 = time.perf_counter()
            result = diagnose(folder, None, tmp / f"out_{case}_{f.seed}", options=opts)
            wall = time.perf_counter() - t0
            truth = {name: vals[EFFECTS[name].primary] for name, vals in f.truth.items()}
            accept = set(f.truth)

            def rec(cs, effect, values):
                return values[EFFECTS[effect].primary]

            top, ok, pok, detail = _score(case, truth, accept, result, rec)
            peer_top = peer_ok = None
            if not args.no_peer:
                from benchmarks.scripted.peer import sindy_peer

                peer_top = sindy_peer(folder, vehicle).top
                peer_ok = _peer_correct(case, accept, peer_top)
            rows.append(_row(case, f.seed, top, ok, pok, peer_top, peer_ok, result, wall, detail))
            print(f"{case:<36} seed {f.seed}: ndp {top:<28} peer {peer_top or '-':<26} {detail}", flush=True)
    return rows


def _matrix(rows: list[Row], key: str) -> tuple[list[str], dict]:
    cases = list(dict.fromkeys(r.case for r in rows))
    table = {c: {} for c in cases}
    for r in rows:
        v = getattr(r, key) or "-"
        table[r.case][v] = table[r.case].get(v, 0) + 1
    labels = sorted({k for t in table.values() for k in t})
    return labels, table


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--source", choices=("generator", "sitl"), default="generator")
    ap.add_argument("--seeds", type=int, default=None)
    ap.add_argument("--cases", type=lambda s: s.split(","), default=None)
    ap.add_argument("--no-peer", action="store_true")
    args = ap.parse_args()
    args.seeds = args.seeds or (5 if args.source == "sitl" else 10)
    opts = dataclasses.replace(DiagnoseOptions(), figures=False)
    with tempfile.TemporaryDirectory() as tmp:
        run = _run_sitl if args.source == "sitl" else _run_generator
        rows = run(args, Path(tmp), opts)
    for title, key in (("ndp diagnose", "top"), ("PySINDy STLSQ peer", "peer_top")):
        if key == "peer_top" and args.no_peer:
            continue
        labels, table = _matrix(rows, key)
        short = [lab.replace("no significant discrepancy", "nothing")[:12] for lab in labels]
        print(f"\n{title}: confusion matrix (rows: hidden case, columns: top-named)")
        print(" " * 26 + " ".join(f"{s:>12}" for s in short))
        for case, counts in table.items():
            print(f"{case:<26}" + " ".join(f"{counts.get(lab, 0):>12}" for lab in labels))
    effect_rows = [r for r in rows if r.case != "null"]
    null_rows = [r for r in rows if r.case == "null"]
    scored = [r for r in effect_rows if r.correct and r.param_ok is not None]
    acc = sum(r.correct for r in effect_rows) / max(len(effect_rows), 1)
    fdr = sum(not r.correct for r in null_rows) / max(len(null_rows), 1)
    par = sum(bool(r.param_ok) for r in scored) / max(len(scored), 1)
    line = (f"diagnose_matrix source={args.source} seeds={args.seeds} cases={len({r.case for r in rows})} "
            f"flights={len(rows)} top1_accuracy={acc:.3f} null_false_discovery={fdr:.3f} "
            f"parameter_within_15pct={par:.3f} named_negative_heldout={sum(r.negative for r in rows)} "
            f"named_at_bound={sum(r.at_bound for r in rows)} "
            f"median_diagnosis_s={statistics.median(r.wall_s for r in rows):.2f}")
    if not args.no_peer:
        peer_acc = sum(bool(r.peer_correct) for r in effect_rows) / max(len(effect_rows), 1)
        peer_fdr = sum(not r.peer_correct for r in null_rows) / max(len(null_rows), 1)
        behind = sum(1 for r in rows if r.peer_correct and not r.correct)
        ahead = sum(1 for r in rows if r.correct and not r.peer_correct)
        line += (f" peer_top1_accuracy={peer_acc:.3f} peer_null_false_discovery={peer_fdr:.3f} "
                 f"flights_ndp_ahead={ahead} flights_ndp_behind={behind}")
    print(line)


if __name__ == "__main__":
    main()
