"""The chain in every air of the SITL's family: does the learned predictor stay ahead of the reactive baseline?

Usage::

    nice -n 10 .venv/bin/python benchmarks/air_family.py [--shapes formula trailing ...] [--seeds 1 2 3]
        [--rounds 3] [--campaign-s 300] [--out runs/air_family] [--field-bundle DIR] [--reuse] [--train-seeds 1 2]
        [--inputs paper|air|wake] [--wake-speed MPS]

For every shape (``pipelines/air/<shape>.toml``; ``formula`` is the built-in air; ``bundle`` a model
bundle's network as the field: ``--field-bundle DIR``, else the network the chain learned here in the
narrow jet's air, or the first other shape's, at the first seed) and seed, the whole chain in that air
(:func:`ndp_cli.pipeline.air.run_air_chain`): the campaign designed from the plan, ingest, diagnose,
labels beyond the augmented model, γ = 4 trained, and nmpc, nmpc-observer, ndp-nmpc and
ndp-nmpc-adaptive flown, each for ``--rounds`` rounds, then the oracle: ndp-nmpc fed the SITL's own mean
field. The truth is read only after the chain, to score. The plan is the paper's, without its bound on missed
control deadlines (lockstep: the world waits for every command; on a loaded machine that bound fails rounds
whose flight is unchanged).

One table per shape: the lower vehicle's z RMSE of each run per seed and their mean, the ratios the
targets name (ndp-nmpc / oracle <= 1.1, ndp-nmpc / nmpc-observer <= 1, ndp-nmpc-adaptive / nmpc-observer
<= 0.7; in the built-in air ndp-nmpc >= 88 % and ndp-nmpc-adaptive >= 90 % below nmpc), and the learned
field's fidelity: its strongest push over the truth's at the plan's states (peak ratio) and their mean
ratio, the plan-state RMSE, and how far the force ndp-nmpc gave its NMPC runs ahead of the downwash the SITL
applied (> 0: early), with their ratio in the zone. ``--reuse`` keeps a shape and seed already in
``--out``. ``--train-seeds``: γ trained again from each of these seeds on the chain's labels (the chain's options)
and NDP-NMPC flown with each, beside the chain's own network (seed 0): the spread of the training alone against
the gaps the targets measure. ``--inputs air``: the network (the chain's and every training seed's) also takes
the lower vehicle's own velocity (:data:`ndp_cli.tables.INPUT_SETS`); ``--inputs wake``: the paper's six with the
horizontal position where the neighbour was when its wake left it (:mod:`ndp_cli.model.wake`; ``--wake-speed``:
its speed, else chosen from the labels). Ends with one ``air_family key=value ...`` line.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

SHAPES = ("formula", "trailing", "relative_speed", "narrow_jet", "broad_jet", "tilted", "ground", "turbulent",
          "bundle")
RUNS = ("nmpc", "nmpc-observer", "oracle", "ndp-nmpc", "ndp-nmpc-adaptive")
SHORT = {"nmpc": "nmpc", "nmpc-observer": "observer", "oracle": "oracle", "ndp-nmpc": "ndp",
         "ndp-nmpc-adaptive": "adaptive"}


def _scenario(shape: str, out: Path, field_bundle: Path | None) -> Path | None:
    if shape == "formula":
        return None
    if shape == "bundle":
        path = out / "bundle_scenario.toml"
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(f'# the true downwash: the network of {field_bundle}\ndownwash_bundle = "{field_bundle}"\n')
        return path
    return ROOT / "pipelines" / "air" / f"{shape}.toml"


def _mean(values):
    finite = [v for v in values if v is not None and math.isfinite(v)]
    return sum(finite) / len(finite) if finite else math.nan


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--shapes", nargs="+", default=list(SHAPES), choices=SHAPES)
    ap.add_argument("--seeds", nargs="+", type=int, default=[1, 2, 3])
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--campaign-s", type=float, default=None, help="campaign length (default: the demo's, 300 s)")
    ap.add_argument("--out", type=Path, default=ROOT / "runs" / "air_family")
    ap.add_argument("--field-bundle", type=Path, default=None, help="the bundle shape's field (a model bundle)")
    ap.add_argument("--reuse", action="store_true", help="keep a shape and seed already scored in --out")
    ap.add_argument("--train-seeds", nargs="*", type=int, default=[],
                    help="training seeds besides the chain's (0) to fly NDP-NMPC with, on the same labels")
    ap.add_argument("--inputs", choices=("paper", "air", "wake"), default="paper",
                    help="the network's inputs: the paper's relative state, with the ego's own velocity ('air'), or "
                         "the paper's with the position where the neighbour's wake left it ('wake')")
    ap.add_argument("--wake-speed", type=float, default=None,
                    help="the 'wake' inputs' sinking speed (m/s; default: chosen from the chain's labels)")
    args = ap.parse_args()

    from ndp_cli.pipeline.air import AirOptions, lockstep_plan, run_air_chain

    t_all = time.perf_counter()
    plan = lockstep_plan(ROOT / "pipelines" / "paper_experiment.toml", args.out)
    results: dict[str, dict[int, dict]] = {}
    field_bundle = args.field_bundle.resolve() if args.field_bundle else None
    for shape in args.shapes:
        results[shape] = {}
        for seed in args.seeds:
            folder = args.out / shape / f"seed{seed}"
            record = folder / "result.json"
            kept = json.loads(record.read_text()) if args.reuse and record.is_file() else None
            if (kept is not None and kept.get("inputs", "paper") == args.inputs
                    and kept.get("wake_speed_mps") == args.wake_speed):
                results[shape][seed] = kept
                print(f"{shape} seed {seed}: kept from {record}", flush=True)
                continue
            if shape == "bundle" and field_bundle is None:
                others = sorted((s for s in args.shapes if s not in ("bundle", "formula")),
                                key=lambda s: s != "narrow_jet")  # a narrow core learned elsewhere, if flown
                learned = [args.out / s / f"seed{args.seeds[0]}" / "chain" / "train" / "gamma_4" for s in others]
                field_bundle = next((b.resolve() for b in learned if (b / "model.npz").is_file()), None)
                if field_bundle is None:
                    sys.exit("the bundle shape needs --field-bundle DIR or another shape flown before it")
            t0 = time.perf_counter()
            res = run_air_chain(AirOptions(out=folder, scenario=_scenario(shape, args.out, field_bundle), seed=seed,
                                           rounds=args.rounds, campaign_s=args.campaign_s, plan=plan,
                                           train_seeds=tuple(args.train_seeds), inputs=args.inputs,
                                           wake_speed_mps=args.wake_speed),
                                progress=lambda stage, msg, s=shape, k=seed: print(f"  [{s} {k}] {stage}: {msg}",
                                                                                  flush=True))
            doc = res.to_dict() | {"wall_s": time.perf_counter() - t0, "field_bundle": str(field_bundle or ""),
                                   "inputs": args.inputs, "wake_speed_mps": args.wake_speed}
            record.write_text(json.dumps(doc, indent=1))
            results[shape][seed] = doc
            print(f"{shape} seed {seed}: done in {doc['wall_s']:.0f} s", flush=True)

    figures: dict[str, float] = {}
    passed = failed = 0
    for shape, per_seed in results.items():
        seeds = sorted(per_seed)
        print("")
        air = per_seed[seeds[0]]["air"]["name"]
        field = f", field {per_seed[seeds[0]].get('field_bundle')}" if shape == "bundle" else ""
        print(f"## {shape}: {air}, inputs {args.inputs}{field}")
        print(f"{'run':18} " + " ".join(f"{'seed ' + str(s):>9}" for s in seeds) + f" {'mean cm':>9} {'vs nmpc':>8}")
        z = {run: [per_seed[s]["z_m"].get(run, math.nan) for s in seeds] for run in RUNS}
        zm = {run: _mean(v) for run, v in z.items()}
        for run in RUNS:
            red = 100.0 * (1.0 - zm[run] / zm["nmpc"])
            print(f"{run:18} " + " ".join(f"{100 * v:9.2f}" for v in z[run]) + f" {100 * zm[run]:9.2f} {red:7.1f}%")
        ratios = {"ndp_vs_oracle": zm["ndp-nmpc"] / zm["oracle"],
                  "ndp_vs_observer": zm["ndp-nmpc"] / zm["nmpc-observer"],
                  "adaptive_vs_observer": zm["ndp-nmpc-adaptive"] / zm["nmpc-observer"],
                  "oracle_vs_observer": zm["oracle"] / zm["nmpc-observer"]}
        targets = {"ndp_vs_oracle": ratios["ndp_vs_oracle"] <= 1.1,
                   "ndp_vs_observer": ratios["ndp_vs_observer"] <= 1.0,
                   "adaptive_vs_observer": ratios["adaptive_vs_observer"] <= 0.7}
        if shape == "formula":
            ndp_red, ada_red = (100.0 * (1.0 - zm[k] / zm["nmpc"]) for k in ("ndp-nmpc", "ndp-nmpc-adaptive"))
            targets |= {"ndp_reduction_88": ndp_red >= 88.0, "adaptive_reduction_90": ada_red >= 90.0}
        per_seed_ok = {s: all((per_seed[s]["z_m"]["ndp-nmpc"] <= 1.1 * per_seed[s]["z_m"]["oracle"],
                               per_seed[s]["z_m"]["ndp-nmpc"] <= per_seed[s]["z_m"]["nmpc-observer"],
                               per_seed[s]["z_m"]["ndp-nmpc-adaptive"] <= 0.7 * per_seed[s]["z_m"]["nmpc-observer"]))
                       for s in seeds}
        print("ratios: " + ", ".join(f"{k} {v:.3f}" for k, v in ratios.items()))
        print("targets: " + ", ".join(f"{k} {'met' if ok else 'MISSED'}" for k, ok in targets.items())
              + "; every seed: " + ", ".join(f"{s} {'met' if ok else 'missed'}" for s, ok in per_seed_ok.items()))
        passed += sum(targets.values())
        failed += len(targets) - sum(targets.values())
        fid = {k: _mean([per_seed[s]["fidelity"].get(k) for s in seeds])
               for k in ("peak_ratio", "mean_ratio", "rmse_n", "rmse_z_n")}
        timing = {run: {k: _mean([per_seed[s]["timing"].get(run, {}).get(k) for s in seeds])
                        for k in ("lead_s", "correlation", "zone_mean_ratio")} for run in ("ndp-nmpc", "oracle")}
        print(f"learned field at the plan's states: peak ratio {fid['peak_ratio']:.3f}, mean ratio "
              f"{fid['mean_ratio']:.3f}, RMSE {fid['rmse_n']:.3f} N (z {fid['rmse_z_n']:.3f} N)")
        for run, tm in timing.items():
            print(f"{run} prediction against the applied downwash: lead {1000 * tm['lead_s']:+.0f} ms "
                  f"(> 0: early), correlation {tm['correlation']:.3f}, zone mean ratio "
                  f"{tm['zone_mean_ratio']:.3f}")
        print("diagnose: " + "; ".join(f"seed {s}: {per_seed[s].get('diagnosis')}" for s in seeds))
        for s in seeds:
            extra = {int(k): v for k, v in (per_seed[s].get("train_seeds") or {}).items()}
            if not extra:
                continue
            runs = {0: (per_seed[s]["z_m"]["ndp-nmpc"], per_seed[s]["timing"]["ndp-nmpc"]["zone_mean_ratio"])}
            runs |= {k: (v["z_m"], v["timing"]["zone_mean_ratio"]) for k, v in extra.items()}
            oracle = per_seed[s]["z_m"]["oracle"]
            zs = [z for z, _ in runs.values()]
            mean = _mean(zs)
            print(f"seed {s}: ndp-nmpc by training seed (same labels): "
                  + ", ".join(f"{k}: {100 * z:.2f} cm ({z / oracle:.2f}x oracle, zone mean ratio {r:.3f})"
                              for k, (z, r) in sorted(runs.items()))
                  + f"; mean {100 * mean:.2f} cm = {mean / oracle:.3f}x the oracle, range "
                  f"{100 * min(zs):.2f}-{100 * max(zs):.2f} cm")
            figures[f"{shape}_s{s}_ndp_train_seed_mean_vs_oracle"] = mean / oracle
        for run in RUNS:
            figures[f"{shape}_{SHORT[run]}_z_cm"] = 100 * zm[run]
        figures |= {f"{shape}_{k}": v for k, v in ratios.items()}
        figures[f"{shape}_peak_ratio"] = fid["peak_ratio"]
        figures[f"{shape}_plan_rmse_n"] = fid["rmse_n"]
        figures[f"{shape}_lead_ms"] = 1000 * timing["ndp-nmpc"]["lead_s"]
    total = time.perf_counter() - t_all
    keep = {k: v for k, v in figures.items() if not k.endswith("_z_cm") or "_ndp_" in k or "_oracle_" in k}
    print("air_family " + " ".join(f"{k}={v:.3f}" for k, v in keep.items())
          + f" targets_met={passed} targets_missed={failed} wall_s={total:.0f}")


if __name__ == "__main__":
    main()
