"""``ndp demo``: the whole chain on the built-in defaults, every stage's artifacts in one folder.

SITL campaign designed from the experiment plan (``campaign/``: ``ndp sitl
collect --cover PLAN``, or the paper's pilot style with ``campaign_style =
"paper"``) -> ingest (``flight/``) -> label (``labels/``) -> train γ = 4 and
γ = 0 with the plan's coverage (``train/``) -> fly NMPC, NMPC-observer (the
reactive baseline: a disturbance estimate from the measured residual force),
NDP-NMPC and NDP-NMPC-adaptive with the flown γ in the lockstep SITL
(``fly_<controller>/``; those that need no model on a background process pool beside the
campaign, the diagnosis and the training, the others on every core once the model is there; or one after
another, or ``fly_workers`` rounds at a time: the same numbers) -> the RMSE table and each controller
against NMPC and against NMPC-observer -> ``ndp report`` (``report/``). Each
stage is called as a Python function and reads only the previous stage's
artifact (:func:`ndp_cli.pipeline.chain.run_chain`, the stages every chain runs). The model is trained
on the campaign's logs only; nothing reads the SITL's truth file. With ``scenario`` (``ndp demo --scenario
FILE``) every stage flies in that SITL scenario, the campaign and the flights alike, and ``demo.json`` and
the report name the air.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from pathlib import Path
from typing import Any

from ndp_cli.artifacts import write_json_atomic
from ndp_cli.errors import InputDataError
from ndp_cli.model.tomlio import read_toml
from ndp_cli.model.wake import check_wake_speed
from ndp_cli.pipeline.folder import kept_until_done
from ndp_cli.tables import INPUT_SETS

PIPELINES = Path(__file__).resolve().parents[2] / "pipelines"
DEFAULT_PLAN = PIPELINES / "paper_experiment.toml"
FLOWN = ("nmpc", "nmpc-observer", "ndp-nmpc", "ndp-nmpc-adaptive")  # the demo's controllers, in flying order
DISPLAY = {"nmpc": "NMPC", "nmpc-observer": "NMPC-observer", "ndp-nmpc": "NDP-NMPC",
           "ndp-nmpc-adaptive": "NDP-NMPC-adaptive"}
BASELINES = ("nmpc", "nmpc-observer")  # every other controller is compared with each
STAGES = ("campaign", "ingest", "label", "train") + tuple(f"fly {c}" for c in FLOWN) + ("report",)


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
    # The network's inputs (ndp_cli.tables.INPUT_SETS): "paper" (neighbour - ego position and velocity), "air"
    # (and the ego's own velocity, world ENU) or "wake" (those columns as the paper's six, the horizontal position
    # where the neighbour was when its wake left it; its speed chosen from the labels)
    train_inputs: str = "paper"
    train_wake_speed_mps: float | None = None  # the "wake" inputs' sinking speed (m/s); None: chosen from the labels
    controllers: tuple[str, ...] = FLOWN  # flown in this order; nmpc and ndp-nmpc always among them
    fly_workers: int = 1  # >1: each controller's rounds as parallel tasks on the local executor
    # The flights that need no model beside the campaign, diagnosis and training on a background process pool,
    # the others on every core once the model is there (:attr:`ChainOptions.overlap`; the same numbers)
    overlap: bool = True
    # ``ndp diagnose`` on the campaign's flights: the own-vehicle effects it names (e.g. rotor drag) are taken
    # out of the labels (``ndp label --model``), so the network learns the downwash alone, and
    # ``augmented_controllers`` fly again with the augmented model in their NMPC (before and after).
    diagnose: bool = True
    augmented_controllers: tuple[str, ...] = ("nmpc", "ndp-nmpc")
    # The SITL scenario (TOML) every stage flies in, the campaign and the flights alike (None: the built-in air).
    scenario: Path | None = None

    def __post_init__(self) -> None:
        if self.fly_gamma not in self.gammas:
            raise InputDataError(f"the flown γ {self.fly_gamma} is not among the trained {list(self.gammas)}",
                                 field="fly_gamma")
        if self.campaign_s < 30:
            raise InputDataError(f"expected a campaign of at least 30 s, got {self.campaign_s}", field="campaign_s")
        if self.train_inputs not in INPUT_SETS:
            raise InputDataError(f"expected one of {list(INPUT_SETS)}, got {self.train_inputs!r}",
                                 field="train_inputs")
        if self.train_wake_speed_mps is not None:
            if self.train_inputs != "wake":
                raise InputDataError(f"a wake speed is for train_inputs = 'wake', not {self.train_inputs!r}",
                                     field="train_wake_speed_mps")
            try:
                check_wake_speed(self.train_wake_speed_mps)
            except ValueError as exc:
                raise InputDataError(str(exc), field="train_wake_speed_mps") from exc
        if self.campaign_style not in ("cover", "paper"):
            raise InputDataError(f"expected 'cover' or 'paper', got {self.campaign_style!r}", field="campaign_style")
        object.__setattr__(self, "controllers", tuple(self.controllers))
        unknown = [c for c in self.controllers if c not in FLOWN]
        if unknown or not {"nmpc", "ndp-nmpc"} <= set(self.controllers) or len(set(self.controllers)) != len(
                self.controllers):
            raise InputDataError(f"expected distinct controllers of {list(FLOWN)} with nmpc and ndp-nmpc, got "
                                 f"{list(self.controllers)}", field="controllers")
        object.__setattr__(self, "augmented_controllers", tuple(self.augmented_controllers))
        if not set(self.augmented_controllers) <= set(self.controllers):
            raise InputDataError(f"expected controllers among {list(self.controllers)}, got "
                                 f"{list(self.augmented_controllers)}", field="augmented_controllers")
        if not isinstance(self.overlap, bool):
            raise InputDataError(f"expected true or false, got {self.overlap!r}", field="overlap")
        workers = self.fly_workers
        if isinstance(workers, bool) or not isinstance(workers, int) or not 1 <= workers <= 64:
            raise InputDataError(f"expected an integer from 1 to 64, got {self.fly_workers!r}", field="fly_workers")


def load_demo_options(path: str | Path, **overrides: Any) -> DemoOptions:
    """Read ``[demo]`` from a pipeline TOML (e.g. ``pipelines/demo.toml``); keyword overrides on top."""
    data = read_toml(path, InputDataError).get("demo", {})
    fields = {f.name for f in dataclasses.fields(DemoOptions)}
    unknown = sorted(set(data) - fields)
    if unknown:
        raise InputDataError(f"unknown key (allowed: {sorted(fields)})", path=path, field=f"demo.{unknown[0]}")
    values: dict[str, Any] = {}
    for k, v in data.items():
        if k in ("out", "plan", "scenario"):
            p = Path(v)
            values[k] = p if (p.is_absolute() or k == "out") else (Path(path).parent / p)
        elif k == "gammas":
            values[k] = tuple(float(g) for g in v)
        elif k in ("controllers", "augmented_controllers"):
            values[k] = tuple(str(c) for c in v)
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
    comparisons: dict[str, dict[str, Any]] = dataclasses.field(default_factory=dict)  # "<run> vs <baseline>"
    diagnosis: dict[str, Any] | None = None  # the named effects, and each augmented controller before and after


DEMO_RECORD = "demo.json"  # written last: a folder that holds it holds a finished demo


def run_demo(options: DemoOptions = DemoOptions(),
             progress: Callable[[str, str], None] | None = None,
             campaign_progress: Callable[[float, float], None] | None = None,
             observe: Callable[[str], dict[str, Any]] | None = None) -> DemoResult:
    """Run every stage; ``progress(stage, message)`` is called as each starts and ends (and per round flown),
    ``campaign_progress(simulated_s, total_s)`` every 2 s of the campaign. A complete demo already at
    ``options.out`` is kept until this one completes. ``observe(folder)`` may give each run flown one after
    another (``fly_workers`` 1) the ``session_hook`` and ``on_step`` of :func:`ndp_cli.fly.stage.fly`
    (benchmarks that score a flight against the SITL's truth)."""
    from ndp_cli.plan.files import load_plan
    from ndp_cli.sim.scenario import load_scenario

    load_plan(options.plan)  # a bad plan or scenario is refused before anything is written
    load_scenario(options.scenario)
    out = Path(options.out)
    with kept_until_done(out, DEMO_RECORD):
        return _run_stages(out, options, progress, campaign_progress, observe)


def _run_stages(out: Path, options: DemoOptions, progress: Callable[[str, str], None] | None,
                campaign_progress: Callable[[float, float], None] | None,
                observe: Callable[[str], dict[str, Any]] | None = None) -> DemoResult:
    from ndp_cli.fly.summary import compare
    from ndp_cli.pipeline.chain import ChainOptions, run_chain

    names = ", ".join(DISPLAY[c] for c in options.controllers)
    air = air_of(options.scenario)
    chain = run_chain(out, ChainOptions(
        plan=options.plan, campaign_s=options.campaign_s, seed=options.seed, controllers=options.controllers,
        report_title=f"ndp demo: {names}" + (f" in {air['name']}" if options.scenario is not None else ""),
        campaign_style=options.campaign_style, scenario=options.scenario, diagnose=options.diagnose,
        label_zero_phase=options.label_zero_phase, label_tau_s=options.label_tau_s, gammas=tuple(options.gammas),
        fly_gamma=options.fly_gamma, train_focus_weight=options.train_focus_weight,
        train_inputs=options.train_inputs, train_wake_speed_mps=options.train_wake_speed_mps, rounds=options.rounds,
        fly_workers=options.fly_workers, augmented_controllers=options.augmented_controllers,
        overlap=options.overlap),
        progress, campaign_progress, observe)
    summaries, walls, diagnosis = chain.summaries, chain.stage_wall_s, chain.diagnosis
    if diagnosis is None:
        diagnosis_doc = None
    elif diagnosis.augmented_model is None:
        diagnosis_doc = {"verdict": diagnosis.verdict, "augmented_model": None}
    else:
        before_after = None if chain.augmented is None else {
            c: _before_after(summaries[c], r.summary) for c, r in chain.augmented.items()}
        diagnosis_doc = {"verdict": diagnosis.verdict, "augmented_model": str(diagnosis.augmented_model),
                         "named": [{"name": e.name, "regime": e.regime,
                                    "heldout_variance_explained": e.heldout_variance_explained,
                                    "parameters": {k: dict(v) for k, v in e.parameters.items()}}
                                   for e in diagnosis.named],
                         "left_out_of_the_nmpc": list(chain.left_out), "before_after": before_after}
    comparison = compare(summaries["nmpc"], summaries["ndp-nmpc"])  # the paper's headline
    comparison["gamma"] = options.fly_gamma
    comparisons = {f"{c} vs {b}": compare(summaries[b], summaries[c])
                   for b in BASELINES if b in summaries for c in summaries if c not in ("nmpc", b)}
    coverage = chain.coverage
    write_json_atomic(out / DEMO_RECORD, {
        "comparison": comparison, "comparisons": comparisons, "controllers": list(options.controllers),
        "adaptation_fallbacks": {c: s["adaptation_fallbacks"] for c, s in summaries.items()
                                 if "adaptation_fallbacks" in s},
        "stage_wall_s": walls, "campaign_s": options.campaign_s,
        "campaign_style": options.campaign_style, "coverage": coverage,
        "gammas": list(options.gammas), "fly_gamma": options.fly_gamma, "rounds": options.rounds,
        "plan": str(options.plan), "report": str(chain.report.html), "label_zero_phase": options.label_zero_phase,
        "label_tau_s": options.label_tau_s, "train_focus_weight": options.train_focus_weight,
        "fly_workers": options.fly_workers, "diagnosis": diagnosis_doc, "air": air,
    } | ({} if options.train_inputs == "paper" else {"train_inputs": options.train_inputs})
      | ({} if options.train_wake_speed_mps is None else {"train_wake_speed_mps": options.train_wake_speed_mps}))
    return DemoResult(out, comparison, chain.report.html, walls, summaries, coverage, comparisons, diagnosis_doc)


def air_of(scenario: str | Path | None) -> dict[str, Any]:
    """The air a chain flies in, by name: the scenario file and its downwash's shape, scale and bundle."""
    from ndp_cli.sim.scenario import load_scenario

    s = load_scenario(scenario)
    shape = "bundle" if s.downwash_bundle is not None else s.disturbances.downwash.shape
    name = "the built-in air" if scenario is None else f"{Path(scenario).name} ({shape}"
    if scenario is not None:
        name += (f" x{s.downwash_scale:g}" if s.downwash_scale != 1.0 else "") + ")"
    return {"name": name, "scenario": None if scenario is None else str(scenario), "shape": shape,
            "downwash_scale": s.downwash_scale, "downwash_bundle": s.downwash_bundle,
            "downwash_enabled": s.disturbances.downwash.enabled}


def _before_after(before: dict[str, Any], after: dict[str, Any]) -> dict[str, Any]:
    """Each vehicle's z and 3-D RMSE (m, mean over rounds) flown with the nominal and the augmented model."""
    out = {}
    for veh, b in before["vehicles"].items():
        a = after["vehicles"].get(veh)
        if a is None:
            continue
        out[veh] = {f"{key}_{when}": s["over_rounds"][f"all.{key}"]["mean"]
                    for when, s in (("before", b), ("after", a)) for key in ("z_m", "xyz_m")}
    return out
