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
from ndp_cli.diagnose.data import ContactOptions, FlightData, load_flight_data
from ndp_cli.diagnose.select import (
    FitSet,
    SelectOptions,
    assign_folds,
    confidence_intervals,
    effective_sample_size,
    forward_select,
    weighted_errors,
)
from ndp_cli.errors import InputDataError
from ndp_cli.model.effects import EFFECTS, Effect, effects_table, load_effects
from ndp_cli.model.vehicle import Vehicle, load_vehicle

DIAGNOSIS_SCHEMA_VERSION = 1
NO_DISCREPANCY = "no significant discrepancy"
# Refinements of another candidate that the data rarely tells apart from it; test them by asking for them.
REFINEMENTS = ("rotor_drag_scaled",)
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
    replay_window_s: float = 0.5
    candidates: tuple[str, ...] | None = None  # None: every effect in the library
    figures: bool = True


@dataclasses.dataclass(frozen=True)
class NamedEffect:
    name: str
    description: str
    parameters: Mapping[str, Mapping[str, Any]]  # name -> value, ci95, unit, range
    cv_gain: float
    heldout_variance_explained: float
    runner_up: str | None
    margin_over_runner_up: float
    regime: str
    delta_bic: float


@dataclasses.dataclass(frozen=True)
class DiagnoseResult:
    out_dir: Path
    named: tuple[NamedEffect, ...]
    untestable: Mapping[str, str]
    summary: Mapping[str, Any]

    @property
    def verdict(self) -> str:
        return ", ".join(e.name for e in self.named) if self.named else NO_DISCREPANCY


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


def _acts_in(fs: FitSet, effect: Effect, masks: list[dict], data: FlightData) -> str:
    """The regime where the effect's weighted force and torque are largest (RMS)."""
    best, best_val = "all", -1.0
    for name in gap.REGIMES:
        vals = []
        for i, m in enumerate(masks):
            if m[name].any():
                vals.append(fs.prediction(i, effect, effect.theta)[m[name]] * fs.weight)
        if not vals:
            continue
        v = np.concatenate(vals)
        if len(v) < 20:
            continue
        val = float(np.sqrt(np.mean(np.sum(v**2, axis=-1))))
        if val > best_val:
            best, best_val = name, val
    return best


def diagnose(
    flights: str | Path | list[str | Path],
    vehicle_path: str | Path | None,
    out_dir: str | Path,
    model_path: str | Path | None = None,
    options: DiagnoseOptions | None = None,
    *,
    overwrite: bool = False,
) -> DiagnoseResult:
    """Run the diagnosis and write its folder atomically (nothing is written when an input is bad)."""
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
    data = load_flight_data(flights, model, contact=opts.contact)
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

    # 1. the gap of the current model
    resid = [gap.residual(p.inputs, base_effects) for p in data.pieces]
    masks = [gap.regimes(p.inputs, opts.regimes) for p in data.pieces]
    hover = np.concatenate([m["hover"] for m in masks])
    floor, floor_source = gap.noise_floor(np.concatenate(resid), hover)
    weight = np.where(floor > 0, 1.0 / np.maximum(floor, 1e-12), 0.0)
    if not data.has_rotor_speed:
        weight[3:] = 0.0  # without rotor speeds the model predicts no torque to compare
    folds, offset = [], 0
    for p in data.pieces:
        f, offset = assign_folds(p.inputs.t_s, sopt.block_s, sopt.n_folds, offset)
        folds.append(f)
    fs = FitSet([p.inputs for p in data.pieces], resid, folds, weight)

    # 2. candidates: those the data can test
    names = opts.candidates if opts.candidates is not None else tuple(n for n in EFFECTS if n not in REFINEMENTS)
    unknown = [n for n in names if n not in EFFECTS]
    if unknown:
        raise InputDataError(f"unknown candidate effect (known: {sorted(EFFECTS)})", field=unknown[0])
    have = data.available
    in_model = {e.name for e in base_effects}
    untestable: dict[str, str] = {}
    candidates: list[Effect] = []
    for n in names:
        if n in in_model:
            continue
        cls = EFFECTS[n]
        missing = sorted(cls.requires - have)
        if missing:
            untestable[n] = "needs " + " and ".join(_REQUIREMENT_TEXT[m] for m in missing)
        else:
            candidates.append(cls())

    # 3. select and name
    chosen, rounds, final = forward_select(fs, candidates, sopt)
    train_masks = fs.masks(list(range(1, sopt.n_folds)))
    test_masks = fs.masks([0])
    base_train_err = weighted_errors(fs, [], np.zeros(0), train_masks)
    n_eff_ratio = effective_sample_size(base_train_err, 6) / (len(base_train_err) / 6.0)
    cis = confidence_intervals(final, n_eff_ratio) if final is not None else np.zeros(0)
    test_sse = [float(np.sum(weighted_errors(fs, [], np.zeros(0), test_masks) ** 2))]
    for i in range(len(chosen)):
        flat = np.concatenate([e.theta for e in chosen[: i + 1]])
        test_sse.append(float(np.sum(weighted_errors(fs, chosen[: i + 1], flat, test_masks) ** 2)))
    named: list[NamedEffect] = []
    ci_pos = 0
    for i, (e, rnd) in enumerate(zip(chosen, rounds, strict=False)):
        best = rnd.scores[0]
        runner = rnd.scores[1] if len(rnd.scores) > 1 else None
        params = {}
        for p, v in zip(e.parameters, e.theta, strict=True):
            params[p.name] = {
                "value": float(v),
                "ci95_halfwidth": float(cis[ci_pos]) if ci_pos < len(cis) else None,
                "unit": p.unit,
                "range": [p.low, p.high],
                "description": p.description,
            }
            ci_pos += 1
        named.append(
            NamedEffect(
                name=e.name,
                description=e.description,
                parameters=params,
                cv_gain=best.gain,
                heldout_variance_explained=1.0 - test_sse[i + 1] / max(test_sse[i], 1e-12),
                runner_up=runner.name if runner else None,
                margin_over_runner_up=best.gain - (runner.gain if runner else 0.0),
                regime=_acts_in(fs, e, masks, data),
                delta_bic=best.delta_bic,
            )
        )

    # 4-5. before / after on the held-out test blocks
    all_effects = [*base_effects, *chosen]
    after = [gap.residual(p.inputs, all_effects) for p in data.pieces]
    before_reg = _regime_table(data, resid, masks, test_masks)
    after_reg = _regime_table(data, after, masks, test_masks)
    replay_before = _replay_table(data, base_effects, masks, opts.replay_window_s, test_masks)
    replay_after = _replay_table(data, all_effects, masks, opts.replay_window_s, test_masks)
    elapsed = time.perf_counter() - started
    summary: dict[str, Any] = {
        "verdict": ", ".join(e.name for e in named) if named else NO_DISCREPANCY,
        "flights": str(data.table_file),
        "vehicles": list(data.vehicles),
        "pieces": [
            {"vehicle": p.vehicle, "segment": p.segment, "t0_s": float(p.inputs.t_s[0]), "duration_s": p.duration_s}
            for p in data.pieces
        ],
        "dropped_short_pieces_s": data.dropped_s,
        "excluded_ground_contact": {
            "samples": int(sum(data.excluded.values())),
            "by_reason": dict(data.excluded),
            "criteria": opts.contact.resolved(model),
        },
        "model_effects": [e.name for e in base_effects],
        "noise_floor": {"source": floor_source, **{c: float(v) for c, v in zip(gap.CHANNELS, floor, strict=True)}},
        "effective_sample_fraction": n_eff_ratio,
        "untestable": untestable,
        "named": [dataclasses.asdict(e) for e in named],
        "rounds": [
            {
                "chosen": r.chosen,
                "candidates": [
                    {
                        "name": s.name,
                        "cv_gain": s.gain,
                        "local_cv_gain": s.local_gain,
                        "acting_samples": s.support,
                        "fold_wins": s.fold_wins,
                        "folds": s.n_folds,
                        "delta_bic": s.delta_bic,
                        "passes": s.accepted,
                        "fit": {k: v for e in s.fit.effects if e.name == s.name for k, v in e.values.items()},
                    }
                    for s in r.scores
                ],
            }
            for r in rounds
        ],
        "heldout": {
            "residual_before": before_reg,
            "residual_after": after_reg,
            "residual_rms_fall": _fall(before_reg, after_reg, "force_rms_n"),
            "replay_before": replay_before,
            "replay_after": replay_after,
        },
        "options": {
            "select": dataclasses.asdict(sopt),
            "replay_window_s": opts.replay_window_s,
            "contact": dataclasses.asdict(opts.contact),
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
        }

    out_dir = Path(out_dir)
    with atomic_dir(out_dir, [*given, vehicle_path, model_path], stage="diagnose", overwrite=overwrite) as tmp:
        if named:
            evidence = {
                e.name: {
                    "heldout_variance_explained": e.heldout_variance_explained,
                    "cv_gain": e.cv_gain,
                    "regime": e.regime,
                    "source": str(data.table_file),
                }
                for e in named
            }
            augmented = model.replace(
                effects={**dict(model.effects), **effects_table(chosen, evidence)},
                description=(model.description + " + " if model.description else "")
                + "effects named by ndp diagnose: "
                + ", ".join(e.name for e in named),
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
