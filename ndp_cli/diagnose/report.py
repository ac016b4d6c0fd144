"""The diagnosis as Markdown and figures (residual against the named effect's regressor,
a before/after time series, a bar chart per regime)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ndp_cli.diagnose.data import FlightData
from ndp_cli.diagnose.select import FitSet
from ndp_cli.model.effects import Effect, EffectInputs


def _fmt(x: Any, digits: int = 3) -> str:
    if x is None or (isinstance(x, float) and not np.isfinite(x)):
        return "-"
    return f"{x:.{digits}g}" if isinstance(x, float) else str(x)


def markdown(s: Mapping[str, Any]) -> str:
    lines = ["# ndp diagnose", "", f"**Verdict: {s['verdict']}**", ""]
    lines.append(
        f"Flight table: `{s['flights']}`; vehicles {', '.join(s['vehicles'])}; "
        f"{len(s['pieces'])} contiguous pieces ({sum(p['duration_s'] for p in s['pieces']):.1f} s)."
    )
    if s["model_effects"]:
        lines.append(f"Model already holds: {', '.join(s['model_effects'])}.")
    ex = s.get("excluded_ground_contact")
    if ex and ex["samples"]:
        r, c = ex["by_reason"], ex["criteria"]
        lines.append(
            f"Left out as ground contact (the model knows no floor reaction): {ex['samples']} samples — "
            f"{r['resting']} resting (rotor thrust below {c['lift_fraction']:.0%} of the weight, speed below "
            f"{c['rest_speed_mps']:.3g} m/s), {r['floor_contact']} within {c['contact_height_m']:.3g} m of the floor "
            f"(take-off, touch-down), {r['contact_margin']} within {c['margin_s']:.3g} s of those."
        )
    nf = s["noise_floor"]
    lines += [
        "",
        f"Noise floor (1 sigma): force {nf['fx_n']:.3g} / {nf['fy_n']:.3g} / {nf['fz_n']:.3g} N, "
        f"torque {nf['tx_nm']:.2g} / {nf['ty_nm']:.2g} / {nf['tz_nm']:.2g} N m; effective sample fraction "
        f"{s['effective_sample_fraction']:.3g}. {s.get('scoring', '').capitalize()}.",
    ]
    if "set_by" in nf:
        by = nf["set_by"]
        lines.append(f"Each channel's floor is the larger of the sensor noise ({nf['source']}) and the residual's "
                     f"repeatability ({nf['repeatability_source']}): force x / y / z set by {by[0]} / {by[1]} / "
                     f"{by[2]}, torque by {by[3]} / {by[4]} / {by[5]}.")
        ml = nf.get("motor_limits")
        if ml and ml["samples_at_limit"]:
            lines.append(f"A motor at a command limit in {ml['samples_at_limit']} of {ml['samples']} samples; "
                         f"{ml['weighting']}.")
    lines.append("")
    loc = s.get("residual_location")
    if loc:
        lines += ["## Where the residual lives", "", f"Before any candidate: {loc['summary']}.", "",
                  "| regime | samples | share of samples | share of the systematic residual | concentration | "
                  "mean force there (N, x / y / z) | RMS there (N) | RMS elsewhere (N) |",
                  "|---|---|---|---|---|---|---|---|"]
        for name, r in loc["regimes"].items():
            mean = " / ".join(f"{v:+.3g}" for v in r["mean_force_n"]) if r["mean_force_n"] else "-"
            lines.append(f"| {name} | {r['samples']} | {r['sample_share']:.0%} | {r['energy_share']:.0%} | "
                         f"{_fmt(r['concentration'])} | {mean} | {_fmt(r['rms_n'])} | {_fmt(r['rms_outside_n'])} |")
        lines.append("")
    tc = s.get("torque_check", {})
    if tc.get("alarm"):
        lines += [f"**Torque: {tc['message']}.**", ""]
    for e in s["named"]:
        lines += [f"## {e['name']}", "", e["description"], ""]
        if e.get("kind") == "command":
            lines += [f"- against the setpoints: cross-validated gain {e['cv_gain']:.1%}, held-out gain "
                      f"{e['heldout_variance_explained']:.1%} of the commanded-thrust residual", ""]
        else:
            where = e.get("heldout_gain_where_it_acts")
            tq = e.get("torque_heldout_gain")
            if e.get("residual_lives"):
                lines.append(f"- the residual it explains lived {e['residual_lives']}")
            lines += [
                f"- held-out variance explained: {e['heldout_variance_explained']:.1%}"
                + (f" ({where:.1%} where it acts)" if where is not None else "")
                + f"; cross-validated gain {e['cv_gain']:.1%}, delta BIC {e['delta_bic']:.1f}",
                f"- acts mostly in: {e['regime']}",
                f"- margin over the runner-up ({e['runner_up']}): {e['margin_over_runner_up']:.1%}",
            ]
            if e.get("apart_gain") is not None:
                lines.append(f"- apart from every neighbour (refitted where none is overhead): cross-validated gain "
                             f"{e['apart_gain']:.1%} of the residual there")
            if tq is not None:
                lines.append(f"- torque channels (reported, not used to choose): held-out gain {tq:.1%}")
            for alt, vals in e.get("ambiguous_with", {}).items():
                fitted = ", ".join(f"{k} = {v:.4g}" for k, v in vals.items())
                lines.append(f"- **ambiguous**: {alt} ({fitted}) explains the same residual; the flight cannot tell "
                             "them apart (one explanation)")
            lines.append("")
        lines += ["| parameter | value | 95 % CI | unit | physical range |", "|---|---|---|---|---|"]
        for name, p in e["parameters"].items():
            ci = p["ci95_halfwidth"]
            lines.append(
                f"| {name} | {p['value']:.4g} | ± {_fmt(ci)} | {p['unit']} | [{p['range'][0]}, {p['range'][1]}] |"
            )
        if e.get("family", e["name"]) == "downwash" and s.get("downwash_reference"):
            ref = s["downwash_reference"]
            span = ref["data_dz_m"]
            lines.append("")
            lines.append(f"Strength stated at dz_ref = {ref['reference_dz_m']:.3g} m (4 arm lengths); the flight's "
                         "separations under the neighbour: "
                         + (f"{span[0]:.2f}..{span[1]:.2f} m (5-95 %)" if span else "none")
                         + (", dz_ref inside them." if ref["inside_data"] else ", dz_ref outside them."))
        lines.append("")
    if not s["named"] and "no_discrepancy_evidence" in s:
        ev = s["no_discrepancy_evidence"]
        lines += [
            "## No significant discrepancy",
            "",
            f"The best candidate, {ev['best_candidate']}, removes {ev['best_cv_gain']:.1%} of the cross-validated "
            f"force residual (threshold {ev['min_gain']:.0%}), wins {ev['fold_wins']} folds, delta BIC "
            f"{ev['delta_bic']:.1f}: {ev.get('reason') or 'rejected'}.",
            "",
        ]
        if ev.get("at_a_bound"):
            b = ev["at_a_bound"]
            lines += [f"{b['candidate']} removes {b['gain']:.1%} of the residual: {b['note']}.", ""]
    if s["untestable"]:
        lines += ["## Candidates that cannot be tested with this log", ""]
        lines += [f"- {k}: {v}" for k, v in s["untestable"].items()]
        lines.append("")
    for k, r in enumerate(s["rounds"]):
        lines += [
            f"## Candidates, round {k + 1}" + (f" (chose {r['chosen']})" if r["chosen"] else " (none passes)"),
            "",
            *([f"The residual this round starts from lives {r['residual_lives']}.", ""]
              if r.get("residual_lives") else []),
            *([f"{r['blocked_by']} explains the most but sits at a bound: nothing that explains less is named "
               "in its place.", ""] if r.get("blocked_by") and not r["chosen"] else []),
            "| candidate | CV gain | where it acts (samples) | fold wins | delta BIC | held-out gain | verdict |",
            "|---|---|---|---|---|---|---|",
        ]
        for c in r["candidates"]:
            ho = c.get("heldout_gain")
            lines.append(
                f"| {c['name']} | {c['cv_gain']:.1%} | {c.get('local_cv_gain', float('nan')):.1%} "
                f"({c.get('acting_samples', 0)}) | "
                + (f"{c['fold_wins']}/{c['folds']}" if c["folds"] else "-")
                + f" | {c['delta_bic']:.1f} | {_fmt(ho) if ho is None else f'{ho:.1%}'} | "
                + ("**named**" if c["reason"] == "chosen" else c["reason"]) + " |"
            )
        lines.append("")
    cr = s.get("command_response")
    if cr:
        lines += ["## Motor lag and latency against the setpoints", ""]
        if not cr["available"]:
            lines += [f"Untestable: {cr['reason']}.", ""]
        else:
            decl = cr["declared_time_constant_s"]
            lines += [f"{cr['samples']} samples; thrust from {cr['thrust_source']}; the vehicle file's motor time "
                      f"constant: {'none' if decl is None else f'{decl:.3g} s'}.", "",
                      "| candidate | value | CV gain | held-out gain | verdict |", "|---|---|---|---|---|"]
            for c in cr["candidates"]:
                lines.append(f"| {c['name']} | {c['value']:.4g} s | {c['cv_gain']:.1%} | {c['heldout_gain']:.1%} | "
                             + ("**passes**" if c["passes"] else c["reason"]) + " |")
            lines.append("")
    if tc.get("available"):
        lines += ["## Torque channels", "",
                  "Held-out torque residual after the named effects (roll / pitch / yaw): "
                  + " / ".join(f"{x:.3g}" for x in tc["heldout_rms_nm"]) + " N m, "
                  + " / ".join(f"{x:.1f}" for x in tc["ratio_to_floor"]) + " times the noise floor"
                  + (f" — {tc['message']}." if tc.get("alarm") else "."), ""]
    h = s["heldout"]
    lines += [
        "",
        "## Held-out before / after",
        "",
        "| regime | samples | force RMS before (N) | after (N) | fall | replay RMS before (m) | after (m) |",
        "|---|---|---|---|---|---|---|",
    ]
    for name, b in h["residual_before"].items():
        a = h["residual_after"][name]
        rb = h["replay_before"].get(name, {}) if h["replay_before"].get("available") else {}
        ra = h["replay_after"].get(name, {}) if h["replay_after"].get("available") else {}
        lines.append(
            f"| {name} | {b['samples']} | {_fmt(b['force_rms_n'])} | {_fmt(a['force_rms_n'])} | "
            f"{_fmt(h['residual_rms_fall'].get(name))} | {_fmt(rb.get('position_rms_m'))} | "
            f"{_fmt(ra.get('position_rms_m'))} |"
        )
    if s.get("figures"):
        lines += ["", "## Figures", ""] + [f"![{Path(f).stem}]({f})" for f in s["figures"]]
    if s.get("augmented_model"):
        lines += ["", f"Augmented model: `{s['augmented_model']}` (run again with `--model` on it)."]
    lines.append(f"\nWall time: {s['wall_time_s']:.2f} s.")
    return "\n".join(lines) + "\n"


def regressor_values(effect: Effect, inputs: EffectInputs) -> np.ndarray:
    """The quantity the effect's force grows with, per sample (for the regressor plot)."""
    name = effect.name
    if name.startswith("rotor_drag"):
        return np.linalg.norm(inputs.v_B[:, :2], axis=-1)
    if name in ("quadratic_drag", "linear_drag"):
        return np.linalg.norm(inputs.v_W, axis=-1)
    if name == "ground_effect":
        return inputs.p_W[:, 2]
    if effect.family_name() == "downwash" and inputs.neighbor_dp_W is not None:
        return inputs.neighbor_dp_W[:, 2]
    if name in ("motor_lag", "latency") and inputs.rotor_speed_krpm is not None:
        return np.gradient(inputs.rotor_speed_krpm.mean(axis=-1), inputs.t_s)
    if name == "battery_sag" and inputs.vbat_v is not None:
        return inputs.vbat_v
    if name == "force_bias":
        return inputs.t_s
    return inputs.nominal_wrench()[0]


def write_figures(
    folder: Path,
    data: FlightData,
    fs: FitSet,
    before: Sequence[np.ndarray],
    after: Sequence[np.ndarray],
    masks: Sequence[Mapping[str, np.ndarray]],
    chosen: Sequence[Effect],
    summary: Mapping[str, Any],
) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    folder.mkdir(parents=True, exist_ok=True)
    written = []
    test = fs.masks([0])  # on each piece's grid (fs.index)

    # per-regime bars
    h = summary["heldout"]
    names = [n for n in h["residual_before"] if h["residual_before"][n]["samples"]]
    fig, ax = plt.subplots(figsize=(7, 3.2))
    xs = np.arange(len(names))
    ax.bar(xs - 0.2, [h["residual_before"][n]["force_rms_n"] for n in names], 0.4, label="before")
    ax.bar(xs + 0.2, [h["residual_after"][n]["force_rms_n"] for n in names], 0.4, label="after")
    ax.set_xticks(xs, names, rotation=30, ha="right")
    ax.set_ylabel("held-out force residual RMS (N)")
    ax.legend()
    fig.tight_layout()
    fig.savefig(folder / "regimes.png", dpi=90)
    plt.close(fig)
    written.append("figures/regimes.png")

    # before / after time series on the longest piece
    i = int(np.argmax([p.duration_s for p in data.pieces]))
    t = data.pieces[i].inputs.t_s
    fig, ax = plt.subplots(figsize=(8, 3.2))
    ax.plot(t, np.linalg.norm(before[i][:, :3], axis=-1), lw=0.7, label="before")
    ax.plot(t, np.linalg.norm(after[i][:, :3], axis=-1), lw=0.7, label="after")
    held = np.where(test[i], 1.0, np.nan)
    ax.plot(t[fs.index[i]], held * 0.0, lw=4, color="k", alpha=0.3, label="held-out blocks")
    ax.set_xlabel(f"t (s), vehicle {data.pieces[i].vehicle}")
    ax.set_ylabel("|force residual| (N)")
    ax.legend(loc="upper right")
    fig.tight_layout()
    fig.savefig(folder / "timeseries.png", dpi=90)
    plt.close(fig)
    written.append("figures/timeseries.png")

    for e in chosen:
        fig, ax = plt.subplots(figsize=(5, 3.5))
        for j, piece in enumerate(data.pieces):
            pred = fs.prediction(j, e, e.theta)[:, :3]
            norm = np.linalg.norm(pred, axis=-1, keepdims=True)
            u = np.divide(pred, norm, out=np.zeros_like(pred), where=norm > 1e-9)
            if not np.any(norm > 1e-9):
                u = np.tile(np.array([0.0, 0.0, 1.0]), (len(pred), 1))
            x = regressor_values(e, piece.inputs)[fs.index[j]]
            m = test[j] & np.isfinite(x)
            b_j, a_j = before[j][fs.index[j]], after[j][fs.index[j]]
            step = max(int(m.sum() // 800), 1)
            idx = np.flatnonzero(m)[::step]
            lab = j == 0
            ax.scatter(x[idx], np.sum(b_j[idx, :3] * u[idx], -1), s=3, c="0.6", label="before" if lab else None)
            ax.scatter(x[idx], np.sum(a_j[idx, :3] * u[idx], -1), s=3, c="C0", label="after" if lab else None)
            ax.scatter(x[idx], np.sum(pred[idx] * u[idx], -1), s=3, c="C3", label="effect" if lab else None)
        ax.set_xlabel(e.regressor or "regressor")
        ax.set_ylabel("residual along the effect (N)")
        ax.set_title(e.name)
        ax.legend(markerscale=3)
        fig.tight_layout()
        fig.savefig(folder / f"regressor_{e.name}.png", dpi=90)
        plt.close(fig)
        written.append(f"figures/regressor_{e.name}.png")
    return written
