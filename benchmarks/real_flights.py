"""Real flights: the Crazyflie development set through ingest, diagnose, labels and leave-flights-out training.

For every flight of ``../shared/realdata/crazyflie_dev`` (its card's column map and vehicle file, the map
extended in the work folder with the vehicle's name from the file name and the motor commands ``u1..u4[PWM]``
as ``rotor1_cmd..rotor4_cmd``): ``ndp ingest`` (clocks refined on the vehicles' motion onsets),
``ndp diagnose`` for each vehicle (what it names is reported as it is, and for each effect of the vehicle itself
what it explains apart from every neighbour), ``ndp label`` (motors at their limits modelled, the thrust's lag
fitted per vehicle, the bias of the samples apart from every neighbour),
then leave-one-flight-out training (``ndp train`` on the other five flights, ``--test-labels`` the held-out
one) and leave-one-collection-out (December 11 -> 20 and back).

Per flight it prints, for each vehicle under each neighbour ("under": the neighbour 0.2-0.7 m above, within
0.10 m horizontally), the mean label, the mean PWM residual ``m a - sum thrust`` (the accelerometer's
specific force with the same modelled thrusts and the same bias as the labels; "raw": the map's thrusts as
logged, no bias) and the mean prediction of the held-out model (the sum over the neighbours inside the
model's gate); the skill ``1 - MSE / Var`` of the held-out labels per axis (x, y, z; z the headline), over
every ego sample of the flight; and the diagnosis per vehicle. The network is asked only about neighbours
inside its gate, as the NMPC asks it.

Training keeps the schedule's last weights (``--keep last``): the validation loss over blocks of the training
flights is flat within its noise from the first epochs on, so its minimum picks an early, shrunk network.

Run: .venv/bin/python benchmarks/real_flights.py [--quick] [--work DIR] [--data DIR] [--gamma G] [--steps N]
[--keep best|last] [--input-scaling none|data] [--label-tau S] [--inputs paper|wake] [--wake-speed MPS]
Last line: ``real_flights lofo_skill_z_min=... lofo_skill_z_median=... lofo_under_err_max=... loco_skill_z_a=...
loco_skill_z_b=... label_pwm_err_max=... flights=6``
"""

from __future__ import annotations

import argparse
import json
import re
import tempfile
import time
from pathlib import Path

import numpy as np
import pandas as pd

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT.parent / "shared" / "realdata" / "crazyflie_dev"
UNDER_RADIUS_M = 0.10  # "under a neighbour": within this horizontally ...
UNDER_DZ_M = (0.2, 0.7)  # ... and this far below it
GATE_HEIGHT_M = 0.1  # the network's domain: a neighbour above by more than this (the plan's gating)


def flights(data: Path) -> dict[str, list[Path]]:
    """``{collection_folder_run: [csv, ...]}``: the vehicles' logs of each flight (one run of one folder)."""
    out = {}
    for folder in sorted((data / "flights").iterdir()):
        runs = sorted({p.stem.rsplit("_", 1)[1] for p in folder.glob("*.csv")})
        for run in runs:
            out[f"{folder.name}_{run}"] = sorted(folder.glob(f"*_{run}.csv"))
    return out


def column_map(data: Path, work: Path) -> Path:
    """The card's map with the vehicle named by the file name and the motor commands added (in ``work``)."""
    text = (data / "map.toml").read_text()
    text = text.replace("[time]", "[vehicle]\nfile_pattern = '^(cf\\d+)_'\n\n[time]", 1)
    text += "".join(f'rotor{i}_cmd = {{ column = "u{i}[PWM]" }}\n' for i in range(1, 5))
    path = work / "map.toml"
    path.write_text(text)
    return path


def under(t: pd.DataFrame) -> np.ndarray:
    return ((np.hypot(t["dpx_m"], t["dpy_m"]) < UNDER_RADIUS_M) & (t["dpz_m"] > UNDER_DZ_M[0])
            & (t["dpz_m"] < UNDER_DZ_M[1])).to_numpy()


def pwm_residual(flight_dir: Path, labels_manifest: dict, vehicle) -> dict[str, pd.DataFrame]:
    """Per vehicle, ``m a - sum thrust`` along world z at each sample (N): with the labels' modelled thrusts,
    lag and bias (``z``), and with the map's thrusts as logged (``z_raw``)."""
    from ndp_cli import tables
    from ndp_cli.labels.forces import lagged
    from ndp_cli.labels.limits import modelled_thrusts_n, motor_limits
    from ndp_cli.model.frames import E_Z, quat_rotate

    table = pd.read_parquet(flight_dir / "flight.parquet")
    out = {}
    for ns, rows in table.groupby("vehicle"):
        info = labels_manifest["bias"][ns]["flights"]["0"]
        lag, bias_z = info["thrust_lag"]["thrust_lag_s"], info["bias_n"][2]
        thrust_map = rows[list(tables.ROTOR_THRUST)].to_numpy(float)
        modelled = modelled_thrusts_n(thrust_map, motor_limits(rows, thrust_map))
        parts = []
        for _, seg in rows.assign(_k=np.arange(len(rows))).groupby("segment"):
            k = seg["_k"].to_numpy()
            if len(k) < 3:
                continue
            q = seg[list(tables.QUATERNION)].to_numpy(float)
            ma = vehicle.mass_kg * seg[list(tables.SPECIFIC_FORCE)].to_numpy(float)
            t_mod = lagged(seg["t_s"].to_numpy(), modelled[k], lag).sum(axis=1)
            z = quat_rotate(q, ma - t_mod[:, None] * E_Z)[:, 2] - bias_z
            z_raw = quat_rotate(q, ma - thrust_map[k].sum(axis=1)[:, None] * E_Z)[:, 2]
            parts.append(pd.DataFrame({"t_s": seg["t_s"].to_numpy(), "z": z, "z_raw": z_raw}))
        out[ns] = pd.concat(parts).set_index("t_s")
    return out


def label_check(name: str, work: Path, vehicle) -> dict:
    """Labels under each neighbour against the PWM residual, and what the label stage did with the motors."""
    lab = work / name / "labels"
    manifest = json.loads((lab / "manifest.json").read_text())
    t = pd.read_parquet(lab / "labels.parquet")
    t = t[t["neighbor"] != ""]
    resid = pwm_residual(work / name / "flight", manifest, vehicle)
    pairs = {}
    for (ego, nb), rows in t[under(t)].groupby(["vehicle", "neighbor"]):
        r = resid[ego].reindex(rows["t_s"].to_numpy())
        pairs[f"{ego}<{nb}"] = {"samples": len(rows), "label_mn": 1e3 * rows["fdz_n"].mean(),
                                "pwm_mn": 1e3 * float(np.nanmean(r["z"])),
                                "pwm_raw_mn": 1e3 * float(np.nanmean(r["z_raw"]))}
    limits = {ns: b["motor_limits"] for ns, b in manifest["bias"].items()}
    lags = {ns: b["flights"]["0"]["thrust_lag"]["thrust_lag_s"] for ns, b in manifest["bias"].items()}
    floors = {ns: v["0"]["floor_n"][2] * 1e3 if v["0"]["floor_n"] else None
              for ns, v in manifest["label_floor"].items()}
    return {"under": pairs, "motor_limits": limits, "thrust_lag_s": lags, "floor_z_mn": floors}


def held_out(bundle_dir: Path, label_dirs: list[Path]) -> dict:
    """The bundle on held-out label tables: skill per axis over each flight's ego samples, and under each neighbour."""
    from ndp_cli.learn.dataset import gated_rows
    from ndp_cli.model.bundle import load_bundle

    bundle = load_bundle(bundle_dir)
    gate = bundle.meta.get("gate", {})
    out = {}
    for d in label_dirs:
        t = pd.read_parquet(d / "labels.parquet")
        t = t[t["neighbor"] != ""].reset_index(drop=True)
        x = t[list(bundle.input_names)].to_numpy(float)  # the paper's features, or those and the ego's velocity
        inside = gated_rows(x, gate.get("min_height_m"), gate.get("radius_m"))
        p = bundle.predict(x) * inside[:, None]
        t = t.assign(px=p[:, 0], py=p[:, 1], pz=p[:, 2])
        ego = t.groupby(["vehicle", "t_s"]).agg(
            fx=("fdx_n", "first"), fy=("fdy_n", "first"), fz=("fdz_n", "first"),
            px=("px", "sum"), py=("py", "sum"), pz=("pz", "sum"))
        skill = {a: float(1.0 - np.mean((ego[f"f{a}"] - ego[f"p{a}"]) ** 2) / np.var(ego[f"f{a}"]))
                 for a in "xyz"}
        pairs = {f"{e}<{n}": {"label_mn": 1e3 * r["fdz_n"].mean(), "pred_mn": 1e3 * r["pz"].mean(),
                              "samples": len(r)} for (e, n), r in t[under(t)].groupby(["vehicle", "neighbor"])}
        out[d.parent.name] = {"skill": skill, "under": pairs, "ego_samples": len(ego)}
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=DATA)
    ap.add_argument("--work", type=Path, default=None, help="work folder (default: a temporary one)")
    ap.add_argument("--quick", action="store_true", help="shorter training (2,000 steps) and no diagnosis")
    ap.add_argument("--gamma", type=float, default=1.0)
    ap.add_argument("--steps", type=int, default=None, help="optimizer steps per training (default 6,000)")
    ap.add_argument("--hidden", default="128,64,128")
    ap.add_argument("--keep", default="last", choices=("best", "last"),
                    help="which weights training keeps (default: the schedule's last; see the README)")
    ap.add_argument("--input-scaling", default="none", choices=("none", "data"))
    ap.add_argument("--inputs", default="paper", choices=("paper", "wake"),
                    help="the network's inputs: the paper's, or 'wake' (the neighbour's place when its wake left it)")
    ap.add_argument("--wake-speed", type=float, default=None,
                    help="the wake inputs' sinking speed (m/s; default: chosen from the training labels)")
    ap.add_argument("--label-tau", type=float, default=None,
                    help="the labels' differentiator time constant (s; default: ndp label's, 10 sample periods)")
    args = ap.parse_args()
    if not (args.data / "CARD.md").is_file():
        raise SystemExit(f"no development set at {args.data} (its CARD.md); give --data")
    steps = args.steps or (2000 if args.quick else 6000)
    tmp = None if args.work else tempfile.TemporaryDirectory(prefix="ndp-real-")
    work = Path(args.work or tmp.name)
    work.mkdir(parents=True, exist_ok=True)
    try:
        run(args, work, steps)
    finally:
        if tmp is not None:
            tmp.cleanup()


def run(args: argparse.Namespace, work: Path, steps: int) -> None:
    from ndp_cli.labels.label import LabelOptions, label
    from ndp_cli.learn.schedules import FAST
    from ndp_cli.learn.sweep import TrainOptions, bundle_name, run_sweep
    from ndp_cli.logs.ingest import IngestOptions, ingest
    from ndp_cli.model.vehicle import load_vehicle

    vehicle_file = args.data / "vehicle.toml"
    vehicle = load_vehicle(vehicle_file)
    csv_map = column_map(args.data, work)
    logs = flights(args.data)
    t_start = time.perf_counter()
    results: dict[str, dict] = {name: {} for name in logs}
    for name, files in logs.items():
        r = ingest(files, work / name / "flight", IngestOptions(
            csv_map=csv_map, vehicle_file=vehicle_file, refine_clock=True, clock_cue="onsets"), overwrite=True)
        clock = r.manifest["flights"][0]["clock_refinement"]
        results[name]["clock"] = {ns: {"lag_s": c["lag_s"], "best_lag_s": c["best_lag_s"], "applied": c["applied"],
                                       "note": c["note"]} for ns, c in clock.items() if not c.get("reference")}
        label(work / name / "flight", work / name / "labels", vehicle_file, LabelOptions(
            zero_phase=True, thrust_lag_s="auto", bias="apart", motor_limits="model", plots=False,
            tau_s=args.label_tau), overwrite=True)
        results[name]["labels"] = label_check(name, work, vehicle)
        if not args.quick:
            results[name]["diagnosis"] = diagnose_each(work / name / "flight", vehicle_file, work / name, r)
    t_prep = time.perf_counter() - t_start

    options = TrainOptions(
        gammas=(args.gamma,), schedule=FAST.replace(min_steps=steps, max_steps=steps, keep=args.keep), workers=1,
        device="cpu", hidden=tuple(int(v) for v in args.hidden.split(",")), neighbours="sum",
        gate_height_m=GATE_HEIGHT_M, weighting="uncertainty", input_scaling=args.input_scaling, inputs=args.inputs,
        wake_speed_mps=args.wake_speed)
    bundle = bundle_name(args.gamma)
    label_dirs = {name: work / name / "labels" for name in logs}
    t0 = time.perf_counter()
    for name in logs:
        train = [d for k, d in label_dirs.items() if k != name]
        sweep = run_sweep(train, work / f"lofo_{name}", options, overwrite=True, test_labels=[label_dirs[name]])
        results[name]["lofo"] = held_out(work / f"lofo_{name}" / bundle, [label_dirs[name]])[name]
        results[name]["lofo"]["out_of_support"] = {k: sweep.rows[0]["out_of_support"][k] for k in (
            "passed", "max_force_n", "raw_max_force_n", "limit_n")}
        results[name]["lofo"]["envelope_max_force_n"] = sweep.rows[0]["envelope_max_force_n"]
    collections = sorted({re.match(r"^(\d+_\d+_\d+)", n).group(1) for n in logs})
    loco = {}
    for a, b in ((collections[0], collections[1]), (collections[1], collections[0])):
        train = [d for k, d in label_dirs.items() if k.startswith(a)]
        test = [d for k, d in label_dirs.items() if k.startswith(b)]
        run_sweep(train, work / f"loco_{a}", options, overwrite=True, test_labels=test)
        per = held_out(work / f"loco_{a}" / bundle, test)
        loco[f"{a}->{b}"] = {"flights": per, "skill_z_min": min(v["skill"]["z"] for v in per.values()),
                              "skill_z_pooled": pooled_skill(work / f"loco_{a}" / bundle, test)}
    t_train = time.perf_counter() - t0
    report(results, loco, work, args, steps, t_prep, t_train)


def pooled_skill(bundle_dir: Path, label_dirs: list[Path]) -> float:
    """The z skill over every held-out ego sample of several flights together."""
    per = []
    from ndp_cli.learn.dataset import gated_rows
    from ndp_cli.model.bundle import load_bundle

    bundle = load_bundle(bundle_dir)
    gate = bundle.meta.get("gate", {})
    for k, d in enumerate(label_dirs):
        t = pd.read_parquet(d / "labels.parquet")
        t = t[t["neighbor"] != ""]
        x = t[list(bundle.input_names)].to_numpy(float)  # the paper's features, or those and the ego's velocity
        t = t.assign(pz=bundle.predict(x)[:, 2] * gated_rows(x, gate.get("min_height_m"), gate.get("radius_m")),
                     _k=k)
        per.append(t.groupby(["_k", "vehicle", "t_s"]).agg(fz=("fdz_n", "first"), pz=("pz", "sum")))
    ego = pd.concat(per)
    return float(1.0 - np.mean((ego["fz"] - ego["pz"]) ** 2) / np.var(ego["fz"]))


def diagnose_each(flight_dir: Path, vehicle_file: Path, out: Path, ingested) -> dict[str, dict]:
    """``ndp diagnose`` for each vehicle of a flight: what it names, in order (as the stage says it)."""
    from ndp_cli.diagnose.stage import DiagnoseOptions, diagnose

    found = {}
    for ns in sorted(ingested.manifest["vehicles"]):
        try:
            res = diagnose(flight_dir, vehicle_file, out / f"diagnose_{ns}",
                           options=DiagnoseOptions(figures=False, vehicle_name=ns), overwrite=True)
            found[ns] = {"named": [e.name for e in res.named], "verdict": res.verdict,
                         "apart_gain": {e.name: e.apart_gain for e in res.named if e.apart_gain is not None}}
        except Exception as exc:  # noqa: BLE001 - reported, not fatal: the diagnosis is another stage's to fix
            found[ns] = {"named": [], "verdict": f"failed: {type(exc).__name__}: {exc}"}
    return found


def report(results: dict, loco: dict, work: Path, args, steps: int, t_prep: float, t_train: float) -> None:
    print(f"work folder {work}; gamma {args.gamma:g}, hidden {args.hidden}, {steps} steps, keep {args.keep}, "
          f"input scaling {args.input_scaling}; "
          f"prepare {t_prep:.0f} s, train {t_train:.0f} s")
    print(f"under: neighbour {UNDER_DZ_M[0]:g}-{UNDER_DZ_M[1]:g} m above, within {UNDER_RADIUS_M:g} m horizontally; "
          "mN, label / PWM residual (same thrusts and bias) / raw PWM residual / predicted (held out)")
    errs_under, errs_label = [], []
    for name, r in results.items():
        lo = r["lofo"]
        s = lo["skill"]
        print(f"\n{name}: skill x {s['x']:.2f} y {s['y']:.2f} z {s['z']:.2f} ({lo['ego_samples']} ego samples); "
              f"out of support {lo['out_of_support']['raw_max_force_n']:.3f} N bare, "
              f"{lo['out_of_support']['max_force_n']:.3f} N bounded (|F| <= {lo['envelope_max_force_n']:.3f} N)")
        for pair, u in r["labels"]["under"].items():
            pred = lo["under"].get(pair, {}).get("pred_mn", float("nan"))
            err_l = abs(u["label_mn"] - u["pwm_mn"]) / abs(u["pwm_mn"])
            err_p = abs(pred - u["label_mn"]) / abs(u["label_mn"])
            errs_label.append(err_l)
            errs_under.append(err_p)
            print(f"  {pair:10s} n={u['samples']:5d}  {u['label_mn']:7.1f} / {u['pwm_mn']:7.1f} / "
                  f"{u['pwm_raw_mn']:7.1f} / {pred:7.1f}   (label vs PWM {err_l:.0%}, predicted vs label {err_p:.0%})")
        lim = "; ".join(f"{ns} floor {v['floor_samples']} top {v['top_samples']} of {v['labelled_samples']}"
                        for ns, v in r["labels"]["motor_limits"].items())
        print(f"  motors at a limit: {lim}")
        print("  thrust lag s: " + ", ".join(f"{ns} {v:g}" for ns, v in r["labels"]["thrust_lag_s"].items())
              + "; label floor z mN: " + ", ".join(f"{ns} {v:.1f}" for ns, v in r["labels"]["floor_z_mn"].items()
                                                   if v is not None))
        print("  clock: " + "; ".join(f"{ns} {c['lag_s'] * 1e3:+.0f} ms ({'applied' if c['applied'] else 'kept'}, "
                                      f"best {c['best_lag_s'] * 1e3:+.0f} ms)" for ns, c in r["clock"].items()))
        if "diagnosis" in r:
            print("  diagnosis: " + "; ".join(f"{ns}: {d['verdict']}" for ns, d in r["diagnosis"].items()))
            apart = "; ".join(f"{ns} {n} {g:.0%}" for ns, d in r["diagnosis"].items()
                              for n, g in d.get("apart_gain", {}).items())
            if apart:
                print("  own effects apart from every neighbour (cross-validated gain there): " + apart)
    print()
    for key, v in loco.items():
        per = ", ".join(f"{k[-22:]} {f['skill']['z']:.2f}" for k, f in v["flights"].items())
        print(f"leave-one-collection-out {key}: skill z pooled {v['skill_z_pooled']:.2f}, per flight {per}")
    (work / "real_flights.json").write_text(json.dumps({"flights": results, "loco": loco}, indent=1, default=float))
    skills = [r["lofo"]["skill"]["z"] for r in results.values()]
    a, b = list(loco.values())
    print(f"real_flights lofo_skill_z_min={min(skills):.3f} lofo_skill_z_median={float(np.median(skills)):.3f} "
          f"lofo_under_err_max={max(errs_under):.3f} loco_skill_z_a={a['skill_z_pooled']:.3f} "
          f"loco_skill_z_b={b['skill_z_pooled']:.3f} label_pwm_err_max={max(errs_label):.3f} "
          f"flights={len(results)}")


if __name__ == "__main__":
    main()
