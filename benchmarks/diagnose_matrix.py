"""Confusion matrix of ``ndp diagnose`` over hidden-effect flights, beside its generic peer.

``--source sitl`` (the claim): every case of :mod:`benchmarks.scripted.sitl_cases` is flown per seed in the
lockstep SITL through MAVLink (the SITL's own physics for the hidden effect), logged as MCAP, ingested,
diagnosed without figures, and also given to the peer (:mod:`benchmarks.scripted.peer`: PySINDy's STLSQ over a
polynomial library of body velocity and rotor speed, threshold by blocked cross-validation, on the same
residual). ``--source novel``: the cases of :data:`benchmarks.scripted.sitl_cases.NOVEL_CASES`, the SITL's physics in
laws the candidate library does not contain (per-rotor drag, image-method ground effect, motor lag at 50 and
100 Hz and behind a slew limit, the air family's downwash shapes, Dryden gusts, a vehicle off in two
parameters), flown and scored the same way. ``--source generator`` (a fast check): the in-repo scripted
flights of ``benchmarks.scripted.flights``.

Scored per flight, discovery apart from fit:

- strict top-1: the first-named effect is one the case accepts (an accepted effect named only as the first's
  ambiguous alternative is a miss); lenient top-1 counts it;
- family right: the first is right (strict), every family the case holds beside it is named
  (``sitl_cases.REQUIRED``) and nothing else is named;
- null false discovery: anything named on a flight with nothing to find;
- fit: every named effect the case states a truth for, within 15 % (motor lag 10 %), on the cases whose form
  the library has (``sitl_cases.FORM_MATCHES``; the others' figures are printed beside the truth, unscored);
- across every named effect: negative held-out gains and values at a bound.

Per flight, ndp against the peer: rows where the peer is right and ndp is not must not exist.

    .venv/bin/python benchmarks/diagnose_matrix.py --source sitl [--seeds 5] [--cases a,b] [--no-peer]
    .venv/bin/python benchmarks/diagnose_matrix.py --source novel [--seeds 5] [--cases a,b] [--no-peer] [--work DIR]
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
    """A named parameter at a bound of its range; a low bound the diagnosis marks as the form's limit case
    (``"limit"``, e.g. a wake core at its point-source limit) is not a misfit."""
    for p in named["parameters"].values():
        lo, hi = p["range"]
        low = p["value"] <= lo + margin * (hi - lo) and "limit" not in p
        if low or p["value"] >= hi - margin * (hi - lo):
            return True
    return False


@dataclasses.dataclass
class Row:
    case: str
    seed: int
    top: str
    correct: bool  # strict top-1
    lenient: bool  # top-1 counting the first's ambiguous alternatives
    family_right: bool
    param_ok: bool | None
    peer_top: str | None
    peer_correct: bool | None
    negative: int
    at_bound: int
    wall_s: float
    detail: str


def _is_null(case: str) -> bool:
    return case.startswith("null")


@dataclasses.dataclass(frozen=True)
class Score:
    top: str
    strict: bool
    lenient: bool
    family_right: bool
    param_ok: bool | None  # None where no named effect's figure is scored
    detail: str


def _score(case: str, truth: dict, accept: set, result, recovered, required: set = frozenset(),
           scored: bool = True, tolerance: dict | None = None) -> Score:
    """One flight: discovery (strict, lenient, every family) apart from the fitted figures."""
    named = result.summary["named"]
    top = named[0]["name"] if named else NO_DISCREPANCY
    if _is_null(case):
        return Score(top, not named, not named, not named, None, "")
    first = named[0] if named else None
    strict = first is not None and first["name"] in accept
    lenient = strict or (first is not None and any(a in accept for a in first.get("ambiguous_with", {})))
    names = {e["name"] for e in named}
    allowed = set(accept) | set(required) | set(truth)
    family_right = strict and set(required) <= names and names <= allowed
    values = {e["name"]: {k: p["value"] for k, p in e["parameters"].items()} for e in named}
    if first is not None and not strict and lenient:  # the accepted alternative's own fit
        alt = next(a for a in first["ambiguous_with"] if a in accept)
        values.setdefault(alt, first["ambiguous_with"][alt])
    oks, parts = [], []
    for effect, vals in values.items():
        if effect not in truth:
            continue
        want, got = truth[effect], recovered(case, effect, vals)
        tol = (tolerance or {}).get(effect, 0.15)
        ok = abs(got - want) <= tol * abs(want)
        if scored:
            oks.append(ok)
        parts.append(f"{effect} {got:.4g} (true {want:.4g}{'' if scored else ', unscored'})")
    return Score(top, strict, lenient, family_right, all(oks) if oks else None, "; ".join(parts))


def _peer_correct(case: str, accept: set, peer_top: str) -> bool:
    """The peer's rotor-speed terms are the thrust family: right for a mass or a thrust-coefficient error alike."""
    from benchmarks.scripted.peer import NOTHING

    if _is_null(case):
        return peer_top == NOTHING
    if case in ("mass_error", "thrust_coefficient_error", "two_parameters"):
        return peer_top == "thrust_coefficient_error"
    return peer_top in accept


def _run_sitl(args, tmp: Path, opts: DiagnoseOptions) -> list[Row]:
    from benchmarks.scripted import sitl_cases as sc

    vehicle = load_vehicle()
    nominal = sc.nominal_vehicle(tmp / "nominal.toml")
    rows = []
    default = sc.NOVEL_CASES if args.source == "novel" else sc.CASES
    for ci, case in enumerate(args.cases or default):
        for seed in range(args.seed0, args.seed0 + args.seeds):
            c = sc.make_case(case, seed)
            t0 = time.perf_counter()
            flight = tmp / f"{case}_{seed}" / "flight"
            if not (args.work and (flight / "manifest.json").is_file()):  # a kept flight is the same flight
                flight = sc.fly_case(c, tmp / f"{case}_{seed}",
                                     port_base=16000 + 100 * ((ci * args.seeds + seed) % 40))
            fly_s = time.perf_counter() - t0
            t0 = time.perf_counter()
            result = diagnose(flight, nominal, tmp / f"{case}_{seed}" / "diag", options=opts, overwrite=True)
            wall = time.perf_counter() - t0
            accept = sc.ACCEPT.get(case, set())
            sc_ = _score(case, c.truth, accept, result, lambda cs, e, v: sc.recovered(cs, e, v, vehicle),
                         sc.REQUIRED.get(case, set()), case in sc.FORM_MATCHES, sc.FIT_TOLERANCE)
            peer_top = peer_ok = None
            peer_note = ""
            if not args.no_peer:
                from benchmarks.scripted.peer import sindy_peer

                peer = sindy_peer(flight, load_vehicle(nominal))
                peer_top = peer.top
                peer_ok = _peer_correct(case, accept, peer_top)
                peer_note = f" peer[{peer.configuration}: {', '.join(peer.families) or '-'}]"
            rows.append(_row(case, seed, sc_, peer_top, peer_ok, result, wall))
            r = rows[-1]
            named = ", ".join(e["name"] for e in result.summary["named"]) or "-"
            print(f"{case:<26} seed {seed}: ndp {sc_.top:<26} {'ok ' if sc_.strict else 'MISS'} "
                  f"peer {peer_top or '-':<26} {'ok ' if peer_ok else 'MISS' if peer_ok is not None else ''} "
                  f"{sc_.detail} [named {named}; family {'right' if sc_.family_right else 'WRONG'}; "
                  f"negative {r.negative}, at bound {r.at_bound}]{peer_note} "
                  f"(fly {fly_s:.0f} s, diagnose {wall:.1f} s)", flush=True)
    return rows


def _row(case, seed, sc: Score, peer_top, peer_ok, result, wall) -> Row:
    named = result.summary["named"]
    negative = sum(1 for e in named if e["heldout_variance_explained"] <= 0
                   or (e.get("heldout_gain_where_it_acts") is not None and e["heldout_gain_where_it_acts"] <= 0))
    bound = sum(1 for e in named if _at_bound(e))
    return Row(case, seed, sc.top, sc.strict, sc.lenient, sc.family_right, sc.param_ok, peer_top, peer_ok,
               negative, bound, wall, sc.detail)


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

            sc_ = _score(case, truth, accept, result, rec)
            peer_top = peer_ok = None
            if not args.no_peer:
                from benchmarks.scripted.peer import sindy_peer

                peer_top = sindy_peer(folder, vehicle).top
                peer_ok = _peer_correct(case, accept, peer_top)
            rows.append(_row(case, f.seed, sc_, peer_top, peer_ok, result, wall))
            print(f"{case:<36} seed {f.seed}: ndp {sc_.top:<28} peer {peer_top or '-':<26} {sc_.detail}", flush=True)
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
    ap.add_argument("--source", choices=("generator", "sitl", "novel"), default="generator")
    ap.add_argument("--seeds", type=int, default=None)
    ap.add_argument("--seed0", type=int, default=0, help="the first seed of the SITL sources")
    ap.add_argument("--cases", type=lambda s: s.split(","), default=None)
    ap.add_argument("--no-peer", action="store_true")
    ap.add_argument("--work", type=Path, default=None,
                    help="keep the SITL flights here (a flight already there is diagnosed again, not flown)")
    args = ap.parse_args()
    args.seeds = args.seeds or (10 if args.source == "generator" else 5)
    opts = dataclasses.replace(DiagnoseOptions(), figures=False)
    with tempfile.TemporaryDirectory() as tmp:
        run = _run_generator if args.source == "generator" else _run_sitl
        work = args.work or Path(tmp)
        work.mkdir(parents=True, exist_ok=True)
        rows = run(args, work, opts)
    for title, key in (("ndp diagnose", "top"), ("PySINDy STLSQ peer", "peer_top")):
        if key == "peer_top" and args.no_peer:
            continue
        labels, table = _matrix(rows, key)
        short = [lab.replace("no significant discrepancy", "nothing")[:12] for lab in labels]
        print(f"\n{title}: confusion matrix (rows: hidden case, columns: top-named)")
        print(" " * 26 + " ".join(f"{s:>12}" for s in short))
        for case, counts in table.items():
            print(f"{case:<26}" + " ".join(f"{counts.get(lab, 0):>12}" for lab in labels))
    effect_rows = [r for r in rows if not _is_null(r.case)]
    null_rows = [r for r in rows if _is_null(r.case)]
    scored = [r for r in effect_rows if r.param_ok is not None]

    def frac(n: int, d: list) -> float:
        return n / max(len(d), 1)

    line = (f"diagnose_matrix source={args.source} seeds={args.seeds} cases={len({r.case for r in rows})} "
            f"flights={len(rows)} top1_strict={frac(sum(r.correct for r in effect_rows), effect_rows):.3f} "
            f"top1_lenient={frac(sum(r.lenient for r in effect_rows), effect_rows):.3f} "
            f"family_right={frac(sum(r.family_right for r in rows), rows):.3f} "
            f"null_false_discovery={frac(sum(not r.correct for r in null_rows), null_rows):.3f} "
            f"parameter_within_tolerance={frac(sum(bool(r.param_ok) for r in scored), scored):.3f} "
            f"parameters_scored={len(scored)} named_negative_heldout={sum(r.negative for r in rows)} "
            f"named_at_bound={sum(r.at_bound for r in rows)} "
            f"median_diagnosis_s={statistics.median(r.wall_s for r in rows):.2f}")
    if not args.no_peer:
        peer_acc = sum(bool(r.peer_correct) for r in effect_rows) / max(len(effect_rows), 1)
        peer_fdr = sum(not r.peer_correct for r in null_rows) / max(len(null_rows), 1)
        behind = sum(1 for r in rows if r.peer_correct and not r.correct)
        ahead = sum(1 for r in rows if r.correct and not r.peer_correct)
        line += (f" peer_top1_strict={peer_acc:.3f} peer_null_false_discovery={peer_fdr:.3f} "
                 f"flights_ndp_ahead={ahead} flights_ndp_behind={behind}")
    print(line)


if __name__ == "__main__":
    main()
