"""The chain in any air: the demo's stages in one SITL scenario, the oracle beside them, scored against the truth.

:func:`run_air_chain` runs :func:`ndp_cli.pipeline.demo.run_demo` with ``scenario`` (campaign designed
from the plan, ingest, diagnose, labels beyond the augmented model, the flown γ trained, the controllers
flown), then NDP-NMPC once more with the SITL's own mean field as its prediction (the oracle,
:mod:`ndp_cli.pipeline.oracle`). Only then, to score, it reads the hidden truth: the learned field against
the scenario's mean field at the plan's states (:func:`plan_fidelity`), and the force each predicting
controller gave its NMPC against the downwash the SITL applied in the same flight (:func:`prediction_timing`).
Nothing the chain learns or flies with reads the truth; the oracle is the scoring device. With
``train_seeds`` the flown γ is trained again from each seed on the chain's labels and flown as NDP-NMPC
(:func:`_seed_run`): the spread of the training draw beside the chain's one network.
:func:`retrained_runs` does the same later on a chain already run, with other training options.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from ndp_cli.pipeline.demo import FLOWN, PIPELINES, air_of, load_demo_options, run_demo

ORACLE = "oracle"  # the run of NDP-NMPC fed the true mean field
RUNS = ("nmpc", "nmpc-observer", ORACLE, "ndp-nmpc", "ndp-nmpc-adaptive")  # a table's rows, in order
PREDICTING = ("ndp-nmpc", "ndp-nmpc-adaptive", ORACLE)  # runs whose NMPC is given a predicted force
TIMING_WINDOW_S = 0.5  # the prediction's lead is searched within this either way


@dataclasses.dataclass(frozen=True)
class AirOptions:
    out: Path
    scenario: Path | None = None  # None: the built-in air
    seed: int = 1
    rounds: int = 3
    campaign_s: float | None = None  # None: the demo table's
    gammas: tuple[float, ...] = (4.0,)  # the flown γ alone: the chain needs no other
    controllers: tuple[str, ...] = FLOWN
    oracle: bool = True
    config: Path = PIPELINES / "demo.toml"  # the [demo] table the chain's other choices come from
    plan: Path | None = None  # None: the [demo] table's
    # Training seeds besides the chain's own: γ trained again from each on the chain's labels (the same options)
    # and NDP-NMPC flown with it, to set the chain's one draw beside the spread of the training alone
    train_seeds: tuple[int, ...] = ()
    inputs: str = "paper"  # the network's input set (ndp_cli.tables.INPUT_SETS), the chain's and the seeds' alike
    wake_speed_mps: float | None = None  # the "wake" inputs' speed (m/s); None: chosen from the labels


@dataclasses.dataclass(frozen=True)
class AirResult:
    out: Path
    air: dict[str, Any]
    lower: str
    z_m: dict[str, float]  # run -> the lower vehicle's z RMSE, mean over rounds (m)
    z_rounds_m: dict[str, list[float]]
    fidelity: dict[str, float]  # plan_fidelity()
    timing: dict[str, dict[str, float]]  # run -> prediction_timing()
    diagnosis: str | None
    stage_wall_s: dict[str, float]
    # training seed -> NDP-NMPC flown with the network trained from it on the same labels: "z_m" (mean over rounds),
    # "z_rounds_m", "timing" (prediction_timing()) and "fidelity" (plan_fidelity())
    train_seeds: dict[int, dict[str, Any]] = dataclasses.field(default_factory=dict)

    def ratio(self, run: str, baseline: str) -> float:
        return self.z_m[run] / self.z_m[baseline]

    def reduction_pct(self, run: str, baseline: str = "nmpc") -> float:
        return 100.0 * (1.0 - self.ratio(run, baseline))

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self) | {"out": str(self.out)}


class _TruthTape:
    """Records, at every control step of every round, the downwash the SITL applied to each vehicle (N, world)."""

    def __init__(self):
        self.rounds: list[dict[str, list]] = []
        self._world = None

    def session_hook(self, session, controllers) -> None:
        self._world = session.world
        self.rounds.append({"t_s": [], "f_W_n": []})

    def on_step(self, t_s: float) -> None:
        sample = self._world.last_disturbance if self._world is not None else None
        if sample is None:
            return
        self.rounds[-1]["t_s"].append(t_s)
        self.rounds[-1]["f_W_n"].append(sample.force_W_n["downwash"].copy())

    def arrays(self, round_index: int) -> tuple[np.ndarray, np.ndarray]:
        r = self.rounds[round_index]
        return np.asarray(r["t_s"]), np.asarray(r["f_W_n"])


def lockstep_plan(plan: str | Path, out: str | Path) -> Path:
    """A copy of ``plan`` in folder ``out`` without its bound on missed control deadlines, for chains flown in
    lockstep: the world waits for every command, so on a loaded machine the wall-clock deadlines would fail
    rounds whose flight is the same (every other figure of the plan as it was)."""
    from ndp_cli.plan.files import load_plan

    text = Path(plan).read_text()
    if "[safety]\n" not in text:
        raise ValueError(f"{plan}: no [safety] table to relax")
    path = Path(out) / Path(plan).name
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text.replace("[safety]\n", "[safety]\nmax_missed_deadline_fraction = 1.0\n", 1))
    load_plan(path)
    return path


def _hooks(*hooks: Callable | None) -> Callable:
    def hook(session, controllers) -> None:
        for h in hooks:
            if h is not None:
                h(session, controllers)
    return hook


def _chain_options(options: AirOptions):
    """The demo's options for the chain of ``options`` (its folder ``out/chain``), as run and as retrained."""
    return load_demo_options(options.config, out=Path(options.out) / "chain", scenario=options.scenario,
                             seed=options.seed, rounds=options.rounds, campaign_s=options.campaign_s,
                             gammas=options.gammas, fly_gamma=options.gammas[0], controllers=options.controllers,
                             augmented_controllers=(), fly_workers=1, plan=options.plan, train_inputs=options.inputs,
                             train_wake_speed_mps=options.wake_speed_mps)


def run_air_chain(options: AirOptions, progress: Callable[[str, str], None] | None = None) -> AirResult:
    """The chain in ``options.scenario``'s air, the oracle beside it, and its scores (see the module)."""
    from ndp_cli.fly.options import FlyOptions
    from ndp_cli.fly.stage import fly
    from ndp_cli.model.vehicle import load_vehicle
    from ndp_cli.pipeline.oracle import install
    from ndp_cli.plan.files import load_plan
    from ndp_cli.sim.mean_field import MeanField
    from ndp_cli.sim.scenario import load_scenario

    say = progress or (lambda stage, msg: None)
    out = Path(options.out)
    demo_opts = _chain_options(options)
    tapes: dict[str, _TruthTape] = {}

    def observe(folder: str) -> dict[str, Any]:
        tape = tapes.setdefault(folder.removeprefix("fly_"), _TruthTape())
        return {"session_hook": tape.session_hook, "on_step": tape.on_step}

    demo = run_demo(demo_opts, progress=say, observe=observe)
    summaries = dict(demo.summaries)
    model = out / "chain" / "train" / f"gamma_{options.gammas[0]:g}"
    plan = load_plan(demo_opts.plan)
    field = MeanField(load_scenario(options.scenario), load_vehicle())
    runs = {c: out / "chain" / f"fly_{c}" for c in options.controllers}
    if options.oracle:
        tape = tapes[ORACLE] = _TruthTape()
        say("fly oracle", "start")
        res = fly(demo_opts.plan, out / f"fly_{ORACLE}",
                  FlyOptions(controller="ndp-nmpc", model=model, rounds=options.rounds, seed=options.seed,
                             scenario=options.scenario),
                  session_hook=_hooks(install(plan, field), tape.session_hook), on_step=tape.on_step,
                  overwrite=True)
        if not res.ok:
            from ndp_cli.errors import NdpError

            raise NdpError(f"the oracle's flight {res.status}: {'; '.join(res.failure)}", path=res.out)
        summaries[ORACLE] = res.summary
        runs[ORACLE] = res.out
        say("fly oracle", "done")
    lower = summaries["nmpc"]["lower_vehicle"]
    z = {k: float(s["vehicles"][lower]["over_rounds"]["all.z_m"]["mean"]) for k, s in summaries.items()}
    z_rounds = {k: [float(r["all.z_m"]) for r in s["vehicles"][lower]["per_round"]] for k, s in summaries.items()}
    from ndp_cli.model.bundle import load_bundle

    fidelity = plan_fidelity(load_bundle(model), plan, field)
    index = [v.name for v in plan.vehicles].index(lower)
    timing = {k: prediction_timing(runs[k], tapes[k], lower, index, field.vehicle.weight_n)
              for k in PREDICTING if k in runs and k in tapes}
    spread = {k: _seed_run(k, options, demo_opts, plan, field, lower, index, say) for k in options.train_seeds}
    return AirResult(out, air_of(options.scenario), lower, z, z_rounds, fidelity, timing,
                     (demo.diagnosis or {}).get("verdict"), dict(demo.stage_wall_s), spread)


def retrained_runs(options: AirOptions, lower: str, tag: str,
                   progress: Callable[[str, str], None] | None = None) -> dict[int, dict[str, Any]]:
    """:func:`_seed_run` for each of ``options.train_seeds`` on the chain that :func:`run_air_chain` already ran in
    ``options.out`` (its labels, plan and flight seed), trained with ``options.inputs`` and
    ``options.wake_speed_mps``; the folders carry ``tag`` (``train_<tag>seed<N>``), beside the chain's own."""
    from ndp_cli.model.vehicle import load_vehicle
    from ndp_cli.plan.files import load_plan
    from ndp_cli.sim.mean_field import MeanField
    from ndp_cli.sim.scenario import load_scenario

    say = progress or (lambda stage, msg: None)
    demo_opts = _chain_options(options)
    plan = load_plan(demo_opts.plan)
    field = MeanField(load_scenario(options.scenario), load_vehicle())
    index = [v.name for v in plan.vehicles].index(lower)
    return {k: _seed_run(k, options, demo_opts, plan, field, lower, index, say, tag) for k in options.train_seeds}


def _seed_run(seed: int, options: AirOptions, demo_opts, plan, field, lower: str, index: int,
              say: Callable[[str, str], None], tag: str = "") -> dict[str, Any]:
    """The flown γ trained from ``seed`` on the chain's labels with the chain's training options, and NDP-NMPC
    flown with it (the chain's rounds and flight seed): its z RMSE, prediction timing and plan-state fidelity."""
    from ndp_cli.errors import NdpError
    from ndp_cli.fly.options import FlyOptions
    from ndp_cli.fly.stage import fly
    from ndp_cli.learn.schedules import FAST
    from ndp_cli.learn.sweep import TrainOptions, bundle_name, run_sweep
    from ndp_cli.model.bundle import load_bundle

    out = Path(options.out)
    gamma = options.gammas[0]
    say(f"train seed {seed}", "start")
    run_sweep(out / "chain" / "labels", out / f"train_{tag}seed{seed}",
              TrainOptions(gammas=(gamma,), schedule=FAST.replace(focus_weight=demo_opts.train_focus_weight),
                           coverage_plan=str(demo_opts.plan), seed=seed, inputs=options.inputs,
                           wake_speed_mps=options.wake_speed_mps), overwrite=True)
    model = out / f"train_{tag}seed{seed}" / bundle_name(gamma)
    tape = _TruthTape()
    res = fly(demo_opts.plan, out / f"fly_ndp-nmpc_{tag}seed{seed}",
              FlyOptions(controller="ndp-nmpc", model=model, rounds=options.rounds, seed=options.seed,
                         scenario=options.scenario),
              session_hook=tape.session_hook, on_step=tape.on_step, overwrite=True)
    if not res.ok:
        raise NdpError(f"NDP-NMPC with training seed {seed}: {res.status}: {'; '.join(res.failure)}", path=res.out)
    over = res.summary["vehicles"][lower]
    say(f"train seed {seed}", "done")
    return {"z_m": float(over["over_rounds"]["all.z_m"]["mean"]),
            "z_rounds_m": [float(r["all.z_m"]) for r in over["per_round"]],
            "timing": prediction_timing(res.out, tape, lower, index, field.vehicle.weight_n),
            "fidelity": plan_fidelity(load_bundle(model), plan, field)}


# ----------------------------------------------------------------------------- scores (they read the truth)


def plan_states(plan) -> dict[str, np.ndarray]:
    """The plan's gated (lower, upper) states at every control period of its pattern, from its reference paths:
    times, both vehicles' positions, velocities and attitudes (thrust along ``a + g``), the upper's thrust ratio,
    the network's features ``[dp, dv]`` (upper - lower) and the lower vehicle's velocity ``own_velocity_mps``."""
    from ndp_cli.plan.path import FlightPath
    from ndp_cli.plan.states import plan_relative_states

    states = plan_relative_states(plan)
    paths = {v.name: FlightPath(plan, v) for v in plan.vehicles}
    rows: dict[str, list] = {k: [] for k in ("t", "ego", "neighbour", "own_v")}
    for k, (ego, nb) in enumerate(states.pairs):
        sel = np.flatnonzero(states.pair == k)
        rows["t"].append(states.t_s[sel])
        rows["ego"] += [ego] * len(sel)
        rows["neighbour"] += [nb] * len(sel)
        rows["own_v"].append(paths[ego].derivative(states.t_s[sel], 1))
    t = np.concatenate(rows["t"]) if rows["t"] else np.zeros(0)
    own_v = np.concatenate(rows["own_v"]) if rows["own_v"] else np.zeros((0, 3))
    return {"t_s": t, "features": states.features, "ego": np.asarray(rows["ego"]),
            "neighbour": np.asarray(rows["neighbour"]), "paths": paths, "own_velocity_mps": own_v}


def _path_source(path, t_s: np.ndarray):
    from ndp_cli.model.frames import GRAVITY_MPS2
    from ndp_cli.sim.air import Source

    acc = path.derivative(t_s, 2) + np.array([0.0, 0.0, GRAVITY_MPS2])
    s = np.linalg.norm(acc, axis=1)
    return Source(path.derivative(t_s, 0), path.derivative(t_s, 1), acc / s[:, None], s / GRAVITY_MPS2)


def plan_truth(plan, field) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(features (n, 6), true mean force (n, 3), the lower vehicle's velocity (n, 3))`` at the plan's gated
    states (:func:`plan_states`), the upper vehicle's past from its own path."""
    from ndp_cli.sim.air.base import minimal_rotation

    st = plan_states(plan)
    truth = np.zeros((len(st["t_s"]), 3))
    for ego in np.unique(st["ego"]):
        for nb in np.unique(st["neighbour"][st["ego"] == ego]):
            sel = np.flatnonzero((st["ego"] == ego) & (st["neighbour"] == nb))
            t = st["t_s"][sel]
            low = _path_source(st["paths"][ego], t)
            up_path = st["paths"][nb]
            truth[sel] = field.force(low.p_W_m, low.v_W_mps, minimal_rotation(low.thrust_axis_W),
                                     _path_source(up_path, t), lambda d, t=t, p=up_path: _path_source(p, t - d))
    return st["features"], truth, st["own_velocity_mps"]


def plan_fidelity(bundle, plan, field) -> dict[str, float]:
    """A learned field (a :class:`~ndp_cli.model.bundle.Bundle`, its inputs built by :meth:`Bundle.features`)
    against the scenario's mean field at the plan's gated states: the RMSE of the force vector
    and of F_z (N), the peak ratio (the strongest predicted push over the strongest true one, F_z) and the
    ratio of the mean F_z over the states (1: as strong as the truth)."""
    x, truth, own_v = plan_truth(plan, field)
    if len(x) == 0:
        return {"states": 0}
    pred = np.asarray(bundle.predict(bundle.features(x, own_v)), dtype=float)
    err = pred - truth
    return {"states": int(len(x)), "rmse_n": float(np.sqrt(np.mean(np.sum(err**2, axis=1)))),
            "rmse_z_n": float(np.sqrt(np.mean(err[:, 2] ** 2))),
            "true_peak_z_n": float(truth[:, 2].min()), "pred_peak_z_n": float(pred[:, 2].min()),
            "peak_ratio": float(pred[:, 2].min() / truth[:, 2].min()) if truth[:, 2].min() < 0 else math.nan,
            "mean_ratio": float(pred[:, 2].mean() / truth[:, 2].mean()) if truth[:, 2].mean() < 0 else math.nan}


def prediction_timing(run: Path, tape: _TruthTape, vehicle: str, index: int, weight_n: float) -> dict[str, float]:
    """The force a run gave its NMPC (node 0, ``fd_z_n`` of its tracking tables) against the downwash the SITL
    applied to ``vehicle`` at the same control steps: the lead (s; > 0: the prediction is early, the applied
    force comes that much after it) that best aligns them within ``TIMING_WINDOW_S``, their correlation there,
    and the ratio of their means where either pushes by more than 5 % of the weight (the zone)."""
    import pandas as pd

    leads, corrs, means_pred, means_true = [], [], [], []
    for r, rnd in enumerate(sorted((Path(run) / "rounds").glob("round_*"))):
        if r >= len(tape.rounds):
            break
        tr = pd.read_parquet(rnd / "tracking.parquet")
        tr = tr[tr["vehicle"] == vehicle]
        t_true, f_true = tape.arrays(r)
        if len(t_true) < 10 or tr.empty:
            continue
        t = tr["t_s"].to_numpy()
        pred = tr["fd_z_n"].to_numpy()
        applied = np.interp(t, t_true, f_true[:, index, 2])
        period = float(np.median(np.diff(t)))
        active = (np.abs(pred) > 0.05 * weight_n) | (np.abs(applied) > 0.05 * weight_n)
        if active.sum() < 5:
            continue
        means_pred.append(float(pred[active].mean()))
        means_true.append(float(applied[active].mean()))
        window = np.convolve(active, np.ones(2 * int(round(1.0 / period)) + 1), mode="same") > 0
        best = (-np.inf, 0)
        for k in range(-int(round(TIMING_WINDOW_S / period)), int(round(TIMING_WINDOW_S / period)) + 1):
            i = np.arange(max(0, -k), min(len(t), len(t) - k))
            keep = window[i] & window[i + k]
            a, b = pred[i[keep]], applied[i[keep] + k]
            if len(a) < 5 or a.std() == 0 or b.std() == 0:
                continue
            c = float(np.corrcoef(a, b)[0, 1])
            if c > best[0]:
                best = (c, k)
        leads.append(best[1] * period)
        corrs.append(best[0])
    if not leads:
        return {"lead_s": math.nan, "correlation": math.nan, "zone_mean_ratio": math.nan}
    return {"lead_s": float(np.mean(leads)), "correlation": float(np.mean(corrs)),
            "zone_mean_ratio": float(np.mean(means_pred) / np.mean(means_true))}
