"""``ndp diagnose``: measure the model-data gap, name the missing effect, add it, show the gap shrink.

``diagnose(flights, vehicle_path, out_dir, model_path=None, options)`` reads a
flight table, measures one-step residuals and replay error per regime against
the hover noise floor, selects candidate effects by held-out power
(:mod:`ndp_cli.diagnose.select`), and writes to ``out_dir`` (atomically, as
one folder): ``diagnosis.json``, ``report.md``, ``figures/*.png`` and, when an
effect is named, ``augmented_model.toml`` (the vehicle file plus an
``effects`` section) for the next ``--model`` iteration.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from ndp_cli.artifacts import atomic_dir, check_output_dir, make_manifest, write_json_atomic, write_text_atomic
from ndp_cli.diagnose import gap
from ndp_cli.diagnose.command import UNTESTABLE, CommandOptions, command_response
from ndp_cli.diagnose.data import ContactOptions, FlightData, load_flight_data
from ndp_cli.diagnose.locate import LocateOptions
from ndp_cli.diagnose.select import (
    FORCE,
    HELD,
    PRIORS,
    TORQUE,
    FitSet,
    SelectOptions,
    assign_folds,
    confidence_intervals,
    effective_sample_size,
    forward_select,
    weighted_errors,
)
from ndp_cli.errors import InputDataError
from ndp_cli.labels.uncertainty import robust_sigma
from ndp_cli.model.effects import EFFECTS, Effect, downwash_reference_dz_m, effects_table, load_effects
from ndp_cli.model.vehicle import Vehicle, load_vehicle

DIAGNOSIS_SCHEMA_VERSION = 2
NO_DISCREPANCY = "no significant discrepancy"
# Refinements of another candidate that the data rarely tells apart from it; test them by asking for them.
REFINEMENTS = ("rotor_drag_scaled", "downwash_plume")
# Tested against the setpoints (ndp_cli.diagnose.command), not as force terms.
COMMAND_EFFECTS = ("motor_lag", "latency")
COMMAND_AMBIGUITY = 0.8  # a passing command effect with this share of the best one's gain is one explanation with it
ROTOR_CHECK_HINT = "check the rotor order or spins (ndp vehicle check)"
MIN_LIMIT_SAMPLES = 50  # samples at a motor limit, apart from every confining regime, that measure a floor there
MIN_SEPARATION_SPAN = 1.5  # separations under a neighbour spanning less than this factor fix no plume exponent
_REQUIREMENT_TEXT = {
    "rotor_speed": "rotor speeds (ESC telemetry)",
    "neighbor": "a second vehicle in the flight table",
    "battery": "battery voltage (vbat_v)",
}


@dataclasses.dataclass(frozen=True)
class DiagnoseOptions:
    select: SelectOptions = SelectOptions()
    regimes: gap.RegimeThresholds = gap.RegimeThresholds()
    contact: ContactOptions = ContactOptions()  # ground contact left out of every fit and table
    command: CommandOptions = CommandOptions()
    replay_window_s: float = 0.5
    candidates: tuple[str, ...] | None = None  # None: every effect in the library
    vehicle_name: str | None = None  # diagnose this vehicle only (every other one a potential neighbour)
    floor_window_s: float = 0.5  # windows of the noise-floor estimate
    torque_alarm_ratio: float = 5.0  # held-out torque RMS over its floor beyond which a layout error is looked for
    locate: LocateOptions = LocateOptions()  # where the residual lives, each round (ndp_cli.diagnose.locate)
    figures: bool = True


@dataclasses.dataclass(frozen=True)
class NamedEffect:
    name: str
    description: str
    parameters: Mapping[str, Mapping[str, Any]]  # name -> value, ci95, unit, range
    cv_gain: float
    heldout_variance_explained: float  # on the held-out fifth, over the effects named before it
    runner_up: str | None
    margin_over_runner_up: float
    regime: str
    delta_bic: float
    family: str = ""  # the physical effect this form is one of (downwash and downwash_plume: downwash)
    residual_lives: str = ""  # where the residual it was chosen on lived (the round's location)
    heldout_gain_where_it_acts: float | None = None
    apart_gain: float | None = None  # an own-vehicle effect's cross-validated gain apart from every neighbour
    torque_heldout_gain: float | None = None  # reported only: candidates are chosen on the force channels
    ambiguous_with: Mapping[str, Mapping[str, float]] = dataclasses.field(default_factory=dict)
    kind: str = "force"  # "force": a term of the force model; "command": the thrust's response to its command


@dataclasses.dataclass(frozen=True)
class DiagnoseResult:
    out_dir: Path
    named: tuple[NamedEffect, ...]
    untestable: Mapping[str, str]
    summary: Mapping[str, Any]

    @property
    def verdict(self) -> str:
        return ", ".join(e.name for e in self.named) if self.named else NO_DISCREPANCY

    @property
    def augmented_model(self) -> Path | None:
        """The vehicle file plus the named effects (None when nothing was named)."""
        return self.out_dir / "augmented_model.toml" if self.summary.get("augmented_model") else None


def _regime_table(data: FlightData, resid: list[np.ndarray], masks: list[dict], sel: list[np.ndarray]) -> dict:
    out = {}
    for name in ("all", *gap.REGIMES):
        rows = [
            r[(m[name] if name != "all" else np.ones(len(r), bool)) & s]
            for r, m, s in zip(resid, masks, sel, strict=True)
        ]
        r = np.concatenate(rows) if rows else np.zeros((0, 6))
        out[name] = {
            "samples": len(r),
            "force_rms_n": gap.rms(r[:, :3]),
            "torque_rms_nm": gap.rms(r[:, 3:]),
        }
    return out


def _replay_table(data: FlightData, effects: list[Effect], masks: list[dict], window_s: float, sel: list) -> dict:
    if not data.has_rotor_speed:
        return {"available": False, "reason": "replay needs rotor speeds (ESC telemetry)"}
    out: dict[str, Any] = {"available": True, "window_s": window_s}
    errs: dict[str, list[np.ndarray]] = {name: [] for name in ("all", *gap.REGIMES)}
    for piece, m, s in zip(data.pieces, masks, sel, strict=True):
        e = gap.replay_error(piece.inputs, effects, window_s)
        if len(e) == 0:
            continue
        wm = gap.replay_window_masks(piece.inputs, {**m, "all": np.ones(piece.inputs.n, bool)}, window_s)
        in_sel = gap.replay_window_masks(piece.inputs, {"sel": s}, window_s)["sel"]
        for name in errs:
            errs[name].append(e[wm[name] & in_sel])
    for name, parts in errs.items():
        e = np.concatenate(parts) if parts else np.zeros(0)
        out[name] = {"windows": len(e), "position_rms_m": float(np.sqrt(np.mean(e**2))) if len(e) else None}
    return out


def _fall(before: dict, after: dict, key: str) -> dict:
    out = {}
    for name in before:
        b, a = before[name].get(key), after[name].get(key)
        if b and a is not None and np.isfinite(b) and np.isfinite(a) and b > 0:
            out[name] = 1.0 - a / b
    return out


def _acts_in(fs: FitSet, effect: Effect, masks: list[dict]) -> str:
    """The regime where the effect's weighted force is largest (RMS)."""
    best, best_val = "all", -1.0
    for name in gap.REGIMES:
        vals = []
        for i, m in enumerate(masks):
            on = m[name][fs.index[i]]
            if on.any():
                vals.append(fs.prediction(i, effect, effect.theta)[on][:, FORCE] * fs.weight[FORCE])
        if not vals:
            continue
        v = np.concatenate(vals)
        if len(v) < 20:
            continue
        val = float(np.sqrt(np.mean(np.sum(v**2, axis=-1))))
        if val > best_val:
            best, best_val = name, val
    return best


def _torque_check(data: FlightData, vehicle: Vehicle, resid: list[np.ndarray], after: list[np.ndarray],
                  test: list[np.ndarray], floor: np.ndarray, ratio_limit: float) -> dict:
    """Is the torque the model leaves far above its floor, and does another rotor order or spin explain the
    measured torque much better (:func:`ndp_cli.diagnose.rotor_check.rank_hypotheses`)? Then the layout is suspect.

    Held-out samples with no neighbour over the vehicle (a neighbour's wake has a torque no kernel here models)."""
    from ndp_cli.diagnose.rotor_check import RotorCheckOptions, rank_hypotheses

    if not data.has_rotor_speed:
        return {"available": False, "reason": "no rotor speeds: the model predicts no torque"}
    left, measured, thrusts = [], [], []
    for p, b, a, m in zip(data.pieces, resid, after, test, strict=True):
        model_torque = gap.smooth(p.inputs.t_s, gap.nominal_wrench(p.inputs)[:, TORQUE])
        left.append(a[m][:, TORQUE])
        measured.append(b[m][:, TORQUE] + model_torque[m])
        thrusts.append(gap.smooth(p.inputs.t_s, vehicle.k_t_n_per_krpm2 * p.inputs.rotor_speed_krpm**2)[m])
    r, meas = np.concatenate(left), np.concatenate(measured)
    if len(r) < 50:
        return {"available": False, "reason": f"only {len(r)} held-out samples clear of a neighbour"}
    rms = np.sqrt(np.mean(r**2, axis=0))
    explained = 1.0 - np.var(r, axis=0) / np.maximum(np.var(meas, axis=0), 1e-18)
    ratio = rms / np.maximum(floor[TORQUE], 1e-12)
    declared, ranking = rank_hypotheses(vehicle, meas, np.concatenate(thrusts))
    best = ranking[0]
    ro = RotorCheckOptions()
    better = (best.score - declared.score > ro.margin and best.score >= ro.min_best_score
              and (best.slots, best.spin) != (declared.slots, declared.spin))
    out = {
        "available": True,
        "heldout_rms_nm": [float(x) for x in rms],
        "floor_nm": [float(x) for x in floor[TORQUE]],
        "ratio_to_floor": [float(x) for x in ratio],
        "measured_variance_explained": [float(x) for x in explained],
        "declared_layout_score": declared.score,
        "best_layout_score": best.score,
        "best_layout": best.describe(vehicle),
        "alarm": bool(better and (ratio > ratio_limit).any()),
        "limits": {"ratio_to_floor": ratio_limit, "layout_margin": ro.margin},
    }
    if out["alarm"]:
        worst = int(np.argmax(ratio))
        axis = ("roll", "pitch", "yaw")[worst]
        out["message"] = (f"large unexplained torque residual ({axis}: {rms[worst]:.3g} N m, {ratio[worst]:.0f}x "
                          f"its noise floor) and another rotor order or spin explains the measured torque much "
                          f"better (score {best.score:+.2f} against {declared.score:+.2f}): {ROTOR_CHECK_HINT}")
    return out


def _plume_priors(data: FlightData, masks: list[dict]) -> tuple[dict, dict[str, Any]]:
    """The downwash plume's priors for this flight: its separation exponents held at a column's (0, 0) when the
    separations under a neighbour span less than ``MIN_SEPARATION_SPAN`` (5th to 95th percentile), since then no
    flight can tell how the wake changes with them; and that span."""
    dz = [p.inputs.neighbor_dp_W[m["under_vehicle"], 2] for p, m in zip(data.pieces, masks, strict=True)
          if p.inputs.neighbor_dp_W is not None and m["under_vehicle"].any()]
    priors = {k: dict(v) for k, v in PRIORS.items()}
    if not dz:
        return priors, {"dz_m": None}
    lo, mid, hi = (float(x) for x in np.percentile(np.concatenate(dz), [5, 50, 95]))
    info: dict[str, Any] = {"dz_m": [lo, hi], "span": hi / lo if lo > 0 else None, "median_dz_m": mid}
    ref = EFFECTS["downwash_plume"]().parameter("reference_dz_m")
    low, high = ref.range_for(data.pieces[0].inputs.vehicle)
    plume = priors.setdefault("downwash_plume", {})
    plume["reference_dz_m"] = (float(np.clip(mid, low, high)), HELD)  # its strength where the flight has data
    if lo <= 0 or hi / lo < MIN_SEPARATION_SPAN:
        plume.update({"decay_exponent": (0.0, HELD), "spreading_exponent": (0.0, HELD)})
        info["held"] = (f"the plume's decay and spreading held at a column's (0, 0): the separations under a "
                        f"neighbour span {lo:.3g} to {hi:.3g} m, less than a factor {MIN_SEPARATION_SPAN:g}")
    return priors, info


def _motor_limit_weights(data: FlightData, resid: list[np.ndarray], apart: list[np.ndarray],
                         floor: np.ndarray) -> tuple[list[np.ndarray] | None, dict[str, Any]]:
    """Per-sample factors on the fit's weights where a motor is at a command limit (its thrust least certain):
    the floor over the spread of the force residual at a limit and outside every confining regime, when at least
    ``MIN_LIMIT_SAMPLES`` such samples measure it (else 1); and what was found."""
    flags = [p.at_motor_limit if p.at_motor_limit is not None else np.zeros(p.inputs.n, bool) for p in data.pieces]
    total = int(sum(int(f.sum()) for f in flags))
    info: dict[str, Any] = {"samples_at_limit": total, "samples": int(sum(p.inputs.n for p in data.pieces))}
    clear = [r[f & a] for r, f, a in zip(resid, flags, apart, strict=True)]
    n_clear = int(sum(len(c) for c in clear))
    info["samples_at_limit_apart"] = n_clear
    if total == 0 or n_clear < MIN_LIMIT_SAMPLES:
        info["weighting"] = ("none: no motor at a limit" if total == 0 else
                             f"none: {n_clear} samples at a limit outside every confining regime measure no floor "
                             f"there (needs {MIN_LIMIT_SAMPLES})")
        return None, info
    spread = robust_sigma(np.concatenate(clear))[FORCE]
    factor = float(min(1.0, np.min(floor[FORCE] / np.maximum(spread, 1e-12))))
    info["force_spread_at_limit_n"] = [float(x) for x in spread]
    info["weight_at_limit"] = factor
    info["weighting"] = f"samples at a limit weighted {factor:.2f} (the floor over their spread)"
    return [np.where(f, factor, 1.0) for f in flags], info


def _candidate_rows(r) -> list[dict]:
    rows = []
    for c in r.scores:
        rows.append({
            "name": c.name,
            "cv_gain": c.gain,
            "local_cv_gain": c.local_gain,
            "acting_samples": c.support,
            "fold_wins": c.fold_wins,
            "folds": c.n_folds,
            "delta_bic": c.delta_bic,
            "heldout_gain": c.test_gain,
            "heldout_gain_where_it_acts": c.test_local_gain,
            "torque_heldout_gain": c.torque_test_gain,
            "heldout_strength": c.test_strength,
            "at_bound": list(c.at_bound),
            "max_correlation": list(c.max_correlation) if c.max_correlation else None,
            "passes": c.accepted,
            "share_in_regime": c.share_in_regime,
            "outside_gain": c.outside_gain,
            "apart_gain": c.apart_gain,
            "refitted_as": c.refitted_as,
            "reason": c.reason or ("chosen" if c.name == r.chosen else
                                   ("one explanation with " + r.chosen if c.name in r.ambiguous_with else
                                    "passes, but another explains more")),
            "fit": c.values,
        })
    return rows


def _downwash_reference(data: FlightData, vehicle: Vehicle, masks: list[dict]) -> dict:
    dz = [p.inputs.neighbor_dp_W[m["under_vehicle"], 2] for p, m in zip(data.pieces, masks, strict=True)
          if p.inputs.neighbor_dp_W is not None and m["under_vehicle"].any()]
    ref = downwash_reference_dz_m(vehicle)
    if not dz:
        return {"reference_dz_m": ref, "data_dz_m": None, "inside_data": False}
    lo, hi = (float(x) for x in np.percentile(np.concatenate(dz), [5, 95]))
    return {"reference_dz_m": ref, "data_dz_m": [lo, hi], "inside_data": lo <= ref <= hi}


def diagnose(
    flights: str | Path | list[str | Path],
    vehicle_path: str | Path | None,
    out_dir: str | Path,
    model_path: str | Path | None = None,
    options: DiagnoseOptions | None = None,
    *,
    overwrite: bool = False,
) -> DiagnoseResult:
    """Run the diagnosis and write its folder atomically (nothing is written when an input is bad).

    ``flights``: one flight-table folder (``ndp ingest``'s), its parquet file, a list of them, or a folder of
    flight folders. ``vehicle_path``: the vehicle file (None: the paper's vehicle); ``model_path``: an
    augmented model from an earlier run, to iterate. The augmented model is ``result.augmented_model``.
    """
    opts = options or DiagnoseOptions()
    started = time.perf_counter()
    base_vehicle = load_vehicle(vehicle_path)
    model: Vehicle = load_vehicle(model_path) if model_path is not None else base_vehicle
    base_effects = load_effects(model, model_path or vehicle_path)
    for e in base_effects:
        bad = e.out_of_range()
        if bad:
            raise InputDataError(
                "parameter outside its physical range", path=model_path, field=f"effects.{e.name}.{bad}"
            )
    data = load_flight_data(flights, model, contact=opts.contact, vehicle_name=opts.vehicle_name)
    sopt = opts.select
    min_s = 2 * sopt.n_folds * sopt.block_s
    if data.duration_s < min_s:
        raise InputDataError(
            f"{data.duration_s:.1f} s of evenly sampled flight after splitting at gaps; cross-validation needs at "
            f"least {min_s:.0f} s ({sopt.n_folds} folds of {sopt.block_s} s blocks, twice over)",
            path=data.table_file,
            field="t_s",
        )
    given = list(flights) if isinstance(flights, (list, tuple)) else [flights]
    check_output_dir(out_dir, [*given, vehicle_path, model_path], stage="diagnose", overwrite=overwrite)

    # 1. the gap of the current model, the noise floor from the flight's quiet segments
    resid = [gap.residual(p.inputs, base_effects) for p in data.pieces]
    masks = [gap.regimes(p.inputs, opts.regimes) for p in data.pieces]
    apart = [~np.any([m[r] for r in gap.CONFINING_REGIMES], axis=0) for m in masks]
    floor, floor_info = gap.noise_floor([p.inputs.t_s for p in data.pieces], resid, [m["hover"] for m in masks],
                                        opts.floor_window_s, apart=apart,
                                        regressors=[gap.floor_regressors(p.inputs) for p in data.pieces])
    weight = np.where(floor > 0, 1.0 / np.maximum(floor, 1e-12), 0.0)
    if not data.has_rotor_speed:
        weight[3:] = 0.0  # without rotor speeds the model predicts no torque to compare
    limit_weight, floor_info["motor_limits"] = _motor_limit_weights(data, resid, apart, floor)
    folds, offset = [], 0
    for p in data.pieces:
        f, offset = assign_folds(p.inputs.t_s, sopt.block_s, sopt.n_folds, offset)
        folds.append(f)
    fs = FitSet.build([p.inputs for p in data.pieces], resid, folds, weight, sopt.stride, limit_weight)
    grid_masks = [{k: v[fs.index[i]] for k, v in m.items()} for i, m in enumerate(masks)]
    fs.priors, separation = _plume_priors(data, masks)

    # 2. candidates: those the data can test
    default = tuple(n for n in EFFECTS if n not in REFINEMENTS)
    names = opts.candidates if opts.candidates is not None else default
    unknown = [n for n in names if n not in EFFECTS]
    if unknown:
        raise InputDataError(f"unknown candidate effect (known: {sorted(EFFECTS)})", field=unknown[0])
    have = data.available
    in_model = {e.name for e in base_effects}
    untestable: dict[str, str] = {}
    candidates: list[Effect] = []
    for n in names:
        if n in in_model or n in COMMAND_EFFECTS:
            continue
        cls = EFFECTS[n]
        missing = sorted(cls.requires - have)
        if missing:
            untestable[n] = "needs " + " and ".join(_REQUIREMENT_TEXT[m] for m in missing)
        else:
            candidates.append(cls())

    # 3. select and name the force effects
    chosen, rounds, final = forward_select(fs, candidates, sopt, grid_masks, opts.locate)
    train_masks = fs.masks(list(range(1, sopt.n_folds)))
    test_masks = fs.masks([0])
    base_train_err = weighted_errors(fs, [], np.zeros(0), train_masks)
    n_eff_ratio = effective_sample_size(base_train_err, 3) / max(len(base_train_err) / 3.0, 1.0)
    ci_of: dict[tuple[str, str], float] = {}  # from the last refit of each effect
    for rnd in rounds:
        part = rnd.scores[0].part if rnd.chosen else None
        if part is not None:
            half = confidence_intervals(part, n_eff_ratio)
            keys = [(e.name, p.name) for e in part.effects for p in e.parameters]
            ci_of.update(zip(keys, (float(h) for h in half), strict=True))
    test_sse = [float(np.sum(weighted_errors(fs, [], np.zeros(0), test_masks, sample_weights=False) ** 2))]
    for i in range(len(chosen)):
        flat = np.concatenate([e.theta for e in chosen[: i + 1]])
        err = weighted_errors(fs, chosen[: i + 1], flat, test_masks, sample_weights=False)
        test_sse.append(float(err @ err))
    named: list[NamedEffect] = []
    for i, (e, rnd) in enumerate(zip(chosen, rounds, strict=False)):
        best = rnd.scores[0]
        runner = next((s for s in rnd.scores[1:] if s.name not in rnd.ambiguous_with), None)
        params = {}
        for p, v in zip(e.parameters, e.theta, strict=True):
            params[p.name] = {
                "value": float(v),
                "ci95_halfwidth": ci_of.get((e.name, p.name)),
                "unit": p.unit,
                "range": [float(x) for x in p.range_for(model)],
                "description": p.description,
            }
            if p.limit_low and p.near_bounds(v, opts.select.bound_margin, model)[0]:
                params[p.name]["limit"] = p.limit_low  # at its low bound: the form's limit case
        alternatives = {s.name: s.values for s in rnd.scores if s.name in rnd.ambiguous_with}
        named.append(
            NamedEffect(
                name=e.name,
                description=e.description,
                parameters=params,
                cv_gain=best.gain,
                heldout_variance_explained=1.0 - test_sse[i + 1] / max(test_sse[i], 1e-12),
                runner_up=runner.name if runner else None,
                margin_over_runner_up=best.gain - (runner.gain if runner else 0.0),
                regime=_acts_in(fs, e, masks),
                delta_bic=best.delta_bic,
                family=e.family_name(),
                residual_lives=rnd.location.describe() if rnd.location is not None else "",
                heldout_gain_where_it_acts=best.test_local_gain,
                apart_gain=best.apart_gain,
                torque_heldout_gain=best.torque_test_gain,
                ambiguous_with=alternatives,
            )
        )

    # 4. motor lag and latency against the setpoints
    command = command_response(data, model, folds, sopt.n_folds, opts.command,
                               [e for e in [*base_effects, *chosen] if e.name not in COMMAND_EFFECTS])
    wanted_cmd = [n for n in COMMAND_EFFECTS if n in names and n not in in_model]
    command["candidates"] = [c for c in command["candidates"] if c["name"] in wanted_cmd]
    if not command["available"]:
        for n in wanted_cmd:
            untestable[n] = command["reason"] if command["reason"] != UNTESTABLE else UNTESTABLE
    passing = [c for c in command["candidates"] if c["passes"]]
    if passing:
        c = passing[0]
        # a lag and a delay trade off (tau + d about constant) when the flight's thrust changes slowly
        alike = {p["name"]: {p["parameter"]: p["value"]} for p in passing[1:]
                 if p["cv_gain"] >= COMMAND_AMBIGUITY * c["cv_gain"]}
        cls = EFFECTS[c["name"]]
        param = cls.parameters[0]
        named.append(NamedEffect(
            name=c["name"], description=("The thrust follows its command through a first-order lag tau"
                                         if c["name"] == "motor_lag" else
                                         "The thrust follows its command d seconds late"),
            parameters={c["parameter"]: {"value": c["value"], "ci95_halfwidth": None, "unit": "s",
                                         "range": c["range"], "description": param.description}},
            cv_gain=c["cv_gain"], heldout_variance_explained=c["heldout_gain"],
            runner_up=passing[1]["name"] if len(passing) > 1 else None,
            margin_over_runner_up=c["cv_gain"] - (passing[1]["cv_gain"] if len(passing) > 1 else 0.0),
            regime="command response", delta_bic=float("nan"), kind="command", ambiguous_with=alike,
            family=c["name"],
        ))

    # 5. before / after on the held-out fifth (every sample of its blocks)
    all_effects = [*base_effects, *chosen]
    after = [gap.residual(p.inputs, all_effects) for p in data.pieces]
    test_full = [f == 0 for f in folds]
    before_reg = _regime_table(data, resid, masks, test_full)
    after_reg = _regime_table(data, after, masks, test_full)
    replay_before = _replay_table(data, base_effects, masks, opts.replay_window_s, test_full)
    replay_after = _replay_table(data, all_effects, masks, opts.replay_window_s, test_full)
    clear = [t & ~m["under_vehicle"] for t, m in zip(test_full, masks, strict=True)]
    torque = _torque_check(data, model, resid, after, clear, floor, opts.torque_alarm_ratio)
    elapsed = time.perf_counter() - started
    summary: dict[str, Any] = {
        "verdict": ", ".join(e.name for e in named) if named else NO_DISCREPANCY,
        "flights": str(data.table_file),
        "vehicles": list(data.vehicles),
        "diagnosed_vehicles": list(data.diagnosed),
        "pieces": [
            {"vehicle": p.vehicle, "segment": p.segment, "t0_s": float(p.inputs.t_s[0]), "duration_s": p.duration_s}
            for p in data.pieces
        ],
        "dropped_short_pieces_s": data.dropped_s,
        # the labels' thrust model where the table carries motor commands (ndp_cli.labels.label.thrust_model)
        "thrust_model": dict(data.thrust_model) or "the rotor thrusts as the table gives them",
        "excluded_ground_contact": {
            "samples": int(sum(data.excluded.values())),
            "by_reason": dict(data.excluded),
            "criteria": opts.contact.resolved(model),
        },
        "model_effects": [e.name for e in base_effects],
        "noise_floor": {**floor_info, **{c: float(v) for c, v in zip(gap.CHANNELS, floor, strict=True)}},
        "residual_location": rounds[0].location.to_dict() if rounds and rounds[0].location is not None else None,
        "scoring": "candidates are fitted and chosen on the force channels; torque is scored apart",
        "effective_sample_fraction": n_eff_ratio,
        "untestable": untestable,
        "named": [dataclasses.asdict(e) for e in named],
        "rounds": [{"chosen": r.chosen, "ambiguous_with": list(r.ambiguous_with), "blocked_by": r.blocked_by,
                    "residual_lives": r.location.describe() if r.location is not None else None,
                    "candidates": _candidate_rows(r)} for r in rounds],
        "command_response": command,
        "torque_check": torque,
        "downwash_reference": {**_downwash_reference(data, model, masks), "separation": separation},
        "heldout": {
            "residual_before": before_reg,
            "residual_after": after_reg,
            "residual_rms_fall": _fall(before_reg, after_reg, "force_rms_n"),
            "replay_before": replay_before,
            "replay_after": replay_after,
        },
        "options": {
            "select": dataclasses.asdict(sopt),
            "command": dataclasses.asdict(opts.command),
            "replay_window_s": opts.replay_window_s,
            "contact": dataclasses.asdict(opts.contact),
            "vehicle_name": opts.vehicle_name,
            "floor_window_s": opts.floor_window_s,
            "torque_alarm_ratio": opts.torque_alarm_ratio,
            "locate": dataclasses.asdict(opts.locate),
        },
        "wall_time_s": elapsed,
    }
    if not named and rounds:
        best = rounds[0].scores[0]
        summary["no_discrepancy_evidence"] = {
            "best_candidate": best.name,
            "best_cv_gain": best.gain,
            "min_gain": sopt.min_gain,
            "fold_wins": best.fold_wins,
            "delta_bic": best.delta_bic,
            "reason": best.reason,
        }
        blocked = rounds[-1].blocked_by
        if blocked:
            stuck = next(c for c in rounds[-1].scores if c.name == blocked)
            summary["no_discrepancy_evidence"]["at_a_bound"] = {
                "candidate": blocked, "gain": stuck.gain, "reason": stuck.reason,
                "note": "it removes more of the residual than any candidate that passes, but its fit sits at a bound "
                        "(also refitted in a wider family where there is one): nothing that explains less is named "
                        "in its place"}

    out_dir = Path(out_dir)
    lag = next((e for e in named if e.name == "motor_lag" and e.kind == "command"), None)
    force_named = [e for e in named if e.kind == "force"]
    with atomic_dir(out_dir, [*given, vehicle_path, model_path], stage="diagnose", overwrite=overwrite) as tmp:
        if named:
            evidence = {
                e.name: {
                    "heldout_variance_explained": e.heldout_variance_explained,
                    "cv_gain": e.cv_gain,
                    "regime": e.regime,
                    "source": str(data.table_file),
                }
                for e in force_named
            }
            changes: dict[str, Any] = {}
            if lag is not None:
                changes["motor_time_constant_s"] = float(lag.parameters["time_constant_s"]["value"])
                changes["provenance"] = {**dict(model.provenance),
                                         "motor_time_constant_s": f"ndp diagnose (setpoints), {data.table_file}"}
            augmented = model.replace(
                effects={**dict(model.effects), **effects_table(chosen, evidence)},
                description=(model.description + " + " if model.description else "")
                + "effects named by ndp diagnose: "
                + ", ".join(e.name for e in named),
                **changes,
            )
            augmented.save(tmp / "augmented_model.toml")
            summary["augmented_model"] = "augmented_model.toml"
        if opts.figures:
            from ndp_cli.diagnose.report import write_figures

            summary["figures"] = write_figures(tmp / "figures", data, fs, resid, after, masks, chosen, summary)
        from ndp_cli.diagnose.report import markdown

        write_json_atomic(tmp / "diagnosis.json", summary)
        write_text_atomic(tmp / "report.md", markdown(summary))
        inputs = [data.table_file] + [Path(p) for p in (vehicle_path, model_path) if p is not None]
        write_json_atomic(
            tmp / "manifest.json",
            make_manifest("diagnose", DIAGNOSIS_SCHEMA_VERSION, inputs=inputs, parameters=summary["options"]),
        )
    return DiagnoseResult(out_dir, tuple(named), untestable, summary)
