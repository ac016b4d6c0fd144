"""``ndp demo``: the whole chain on the built-in defaults, every stage's artifacts in one folder.

SITL campaign designed from the experiment plan (``campaign/``: ``ndp sitl
collect --cover PLAN``, or the paper's pilot style with ``campaign_style =
"paper"``) -> ingest (``flight/``) -> label (``labels/``) -> train γ = 4 and
γ = 0 with the plan's coverage (``train/``) -> fly NMPC and NDP-NMPC with the
flown γ in the lockstep SITL (``fly_nmpc/``, ``fly_ndp-nmpc/``) -> the RMSE
table -> ``ndp report`` (``report/``). Each stage is called as a Python function
and reads only the previous stage's artifact. The model is trained on the
campaign's logs only; nothing reads the SITL's truth file.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from ndp_cli.artifacts import write_json_atomic
from ndp_cli.errors import InputDataError
from ndp_cli.model.tomlio import read_toml

PIPELINES = Path(__file__).resolve().parents[2] / "pipelines"
DEFAULT_PLAN = PIPELINES / "paper_experiment.toml"
STAGES = ("campaign", "ingest", "label", "train", "fly nmpc", "fly ndp-nmpc", "report")


@dataclasses.dataclass(frozen=True)
class DemoOptions:
    out: Path = Path("runs/demo")
    campaign_s: float = 300.0
    campaign_style: str = "cover"  # "cover": designed from ``plan``; "paper": the pilots' passes
    gammas: tuple[float, ...] = (4.0, 0.0)
    fly_gamma: float = 4.0
    rounds: int = 3
    plan: Path = DEFAULT_PLAN
    seed: int = 1
    # Offline labels for training: zero-phase differentiation (no filter lag between the force and the
    # relative position) with no smoothing (τ = 0: central differences). Smoothing biases the short downwash
    # peak; label noise averages out in the regression, bias does not.
    label_zero_phase: bool = True
    label_tau_s: float | None = 0.0  # None: the label stage's default
    # Training: minibatches draw the rows in the interaction region (neighbour above, within 1 m
    # horizontally) this many times as often as the rest (``Schedule.focus_weight``; 1: plain shuffling).
    train_focus_weight: float = 10.0

    def __post_init__(self) -> None:
        if self.fly_gamma not in self.gammas:
            raise InputDataError(f"the flown γ {self.fly_gamma} is not among the trained {list(self.gammas)}",
                                 field="fly_gamma")
        if self.campaign_s < 30:
            raise InputDataError(f"expected a campaign of at least 30 s, got {self.campaign_s}", field="campaign_s")
        if self.campaign_style not in ("cover", "paper"):
            raise InputDataError(f"expected 'cover' or 'paper', got {self.campaign_style!r}", field="campaign_style")


def load_demo_options(path: str | Path, **overrides: Any) -> DemoOptions:
    """Read ``[demo]`` from a pipeline TOML (e.g. ``pipelines/demo.toml``); keyword overrides on top."""
    data = read_toml(path, InputDataError).get("demo", {})
    fields = {f.name for f in dataclasses.fields(DemoOptions)}
    unknown = sorted(set(data) - fields)
    if unknown:
        raise InputDataError(f"unknown key (allowed: {sorted(fields)})", path=path, field=f"demo.{unknown[0]}")
    values: dict[str, Any] = {}
    for k, v in data.items():
        if k in ("out", "plan"):
            p = Path(v)
            values[k] = p if (p.is_absolute() or k == "out") else (Path(path).parent / p)
        elif k == "gammas":
            values[k] = tuple(float(g) for g in v)
        else:
            values[k] = v
    values.update({k: v for k, v in overrides.items() if v is not None})
    return DemoOptions(**values)


@dataclasses.dataclass(frozen=True)
class DemoResult:
    out: Path
    comparison: dict[str, Any]
    report_html: Path
    stage_wall_s: dict[str, float]
    summaries: dict[str, dict[str, Any]]
    coverage: dict[str, Any] | None = None


def run_demo(options: DemoOptions = DemoOptions(),
             progress: Callable[[str, str], None] | None = None,
             campaign_progress: Callable[[float, float], None] | None = None) -> DemoResult:
    """Run every stage; ``progress(stage, message)`` is called as each starts and ends (and per round flown),
    ``campaign_progress(simulated_s, total_s)`` every 2 s of the campaign."""
    from ndp_cli.fly.stage import FlyOptions, compare, free_port_base
    from ndp_cli.fly.stage import fly as fly_stage
    from ndp_cli.labels.label import LabelOptions, label
    from ndp_cli.learn.schedules import FAST
    from ndp_cli.learn.sweep import TrainOptions, bundle_name, run_sweep
    from ndp_cli.logs.ingest import ingest
    from ndp_cli.report.stage import ReportOptions, build_report
    from ndp_cli.sim.campaign import CampaignOptions, run_campaign

    out = Path(options.out)
    out.mkdir(parents=True, exist_ok=True)
    say = progress or (lambda stage, msg: None)
    walls: dict[str, float] = {}

    def timed(stage: str, fn: Callable[[], Any]) -> Any:
        say(stage, "start")
        t0 = time.perf_counter()
        value = fn()
        walls[stage] = time.perf_counter() - t0
        say(stage, f"done in {walls[stage]:.1f} s")
        return value

    campaign_opts = CampaignOptions(duration_s=options.campaign_s, seed=options.seed, formats=("mcap",),
                                    style=options.campaign_style,
                                    cover_plan=str(options.plan) if options.campaign_style == "cover" else None)
    campaign = timed("campaign", lambda: run_campaign(
        out / "campaign", campaign_opts,
        port_bases=(free_port_base(2), free_port_base(2)),
        progress=campaign_progress))
    timed("ingest", lambda: ingest([campaign.logs["mcap"]], out / "flight"))
    timed("label", lambda: label(out / "flight", out / "labels", options=LabelOptions(
        plots=False, zero_phase=options.label_zero_phase, tau_s=options.label_tau_s)))
    sweep = timed("train", lambda: run_sweep(
        out / "labels", out / "train",
        TrainOptions(gammas=tuple(options.gammas), schedule=FAST.replace(focus_weight=options.train_focus_weight),
                     coverage_plan=str(options.plan)),
        on_done=lambda g, row, err: say("train", f"γ = {g:g} {'failed: ' + err if err else 'done'}")))
    model = out / "train" / bundle_name(options.fly_gamma)
    if not (model / "model.npz").is_file():
        reasons = "; ".join(f"γ={f['gamma']}: {f['error']}" for f in sweep.failures) or "no bundle written"
        raise InputDataError(f"training γ = {options.fly_gamma} failed ({reasons})", path=out / "train")

    def fly(controller: str):
        opts = FlyOptions(controller=controller, model=model if controller == "ndp-nmpc" else None,
                          rounds=options.rounds, seed=options.seed)

        def on_round(r: int, rm: dict) -> None:
            low = rm.get("lower_vehicle")
            z = rm["vehicles"].get(low, {}).get("metrics", {}).get("all.z_m", float("nan"))
            say(f"fly {controller}", f"round {r}: {low} z RMSE {100 * z:.2f} cm")

        result = fly_stage(options.plan, out / f"fly_{controller}", opts, on_round=on_round)
        if not result.ok:  # no comparison from a run with a failsafe or an abort
            raise InputDataError(f"fly {controller} {result.status}: {'; '.join(result.failure)}", path=result.out)
        return result

    base = timed("fly nmpc", lambda: fly("nmpc"))
    ndp = timed("fly ndp-nmpc", lambda: fly("ndp-nmpc"))
    comparison = compare(base.summary, ndp.summary)
    comparison["gamma"] = options.fly_gamma
    coverage = sweep.coverage.to_dict() if sweep.coverage is not None else None
    report = timed("report", lambda: build_report(
        [out / "fly_nmpc", out / "fly_ndp-nmpc", out / "train"],
        ReportOptions(out=out / "report", baseline="nmpc", title="ndp demo: NMPC against NDP-NMPC")))
    write_json_atomic(out / "demo.json", {
        "comparison": comparison, "stage_wall_s": walls, "campaign_s": options.campaign_s,
        "campaign_style": options.campaign_style, "coverage": coverage,
        "gammas": list(options.gammas), "fly_gamma": options.fly_gamma, "rounds": options.rounds,
        "plan": str(options.plan), "report": str(report.html), "label_zero_phase": options.label_zero_phase,
        "label_tau_s": options.label_tau_s, "train_focus_weight": options.train_focus_weight,
    })
    return DemoResult(out, comparison, report.html, walls, {"nmpc": base.summary, "ndp-nmpc": ndp.summary},
                      coverage)
