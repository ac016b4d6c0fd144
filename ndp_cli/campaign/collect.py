"""``ndp sitl collect``: a downwash data campaign, flown through MAVLink in the lockstep SITL.

The campaign is a flight plan (:mod:`ndp_cli.campaign`): the paper's pilot style
(``style = "paper"``: passes of the upper vehicle over a holding lower one) or one
designed from a deployment plan (``style = "cover"``: passes that cover the
relative states that plan visits, both vehicles moving; with ``vehicles`` > 2 the others
stacked above the pair, where a vehicle has neighbours at two heights). Every vehicle is flown
along the plan's reference paths by :class:`~ndp_cli.control.pilot.PositionPilot`
through their :class:`~ndp_cli.link.client.Px4Client`, in lockstep with the SITL
over UDP; the world is never touched directly. Telemetry is logged at 100 Hz as
MAVROS topics (ROS2 MCAP and ROS1 bag), the SITL's truth file is written beside
the logs, and so is the campaign plan (``campaign_plan.toml``), which ``ndp fly``
flies on real vehicles with its safety layer.

Time line: take-off (``takeoff_s``), settle, the pattern for about ``duration_s``,
settle, descent, land.
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from ndp_cli.artifacts import make_manifest, write_json_atomic
from ndp_cli.campaign.cover import CampaignPlan, CoverOptions, design_cover_campaign
from ndp_cli.campaign.paper import PaperStyleOptions, paper_campaign
from ndp_cli.control.pilot import PositionPilot, Reference
from ndp_cli.errors import InputDataError
from ndp_cli.plan.experiment import FlightPlan
from ndp_cli.plan.files import load_plan, write_plan
from ndp_cli.plan.path import FlightPath
from ndp_cli.sim.scenario import Scenario

CAMPAIGN_SCHEMA_VERSION = 2
LOG_FORMATS = {"mcap": "campaign.mcap", "bag": "campaign.bag", "db3": "campaign_db3"}
PLAN_NAME = "campaign_plan.toml"
TRUTH_NAME = "truth.parquet"
STAGE = "sitl-collect"
STYLES = ("paper", "cover")


@dataclasses.dataclass(frozen=True)
class CampaignOptions:
    duration_s: float = 570.0  # pattern time
    seed: int = 0
    style: str = "paper"  # "paper" | "cover"
    cover_plan: str | None = None  # the deployment plan (TOML) a "cover" campaign is designed from
    paper: PaperStyleOptions = PaperStyleOptions()  # its duration, seed and timing come from the fields here
    cover: CoverOptions = CoverOptions()
    control_hz: float = 50.0  # the pilots' setpoint rate (the authors' code ran 50 Hz); telemetry stays 100 Hz
    takeoff_s: float = 6.0
    settle_s: float = 2.0
    land_timeout_s: float = 20.0
    formats: tuple[str, ...] = ("mcap", "bag")
    vehicles: int = 2  # a cover campaign with more stacks them above its pair (:mod:`ndp_cli.campaign.stacked`)

    def __post_init__(self) -> None:
        if self.style not in STYLES:
            raise InputDataError(f"expected a campaign style from {list(STYLES)}, got {self.style!r}", field="style")
        if self.style == "cover" and not self.cover_plan:
            raise InputDataError("a cover campaign needs the deployment plan it covers", field="cover_plan")
        if isinstance(self.vehicles, bool) or not isinstance(self.vehicles, int) or not 2 <= self.vehicles <= 8:
            raise InputDataError(f"expected 2 to 8 vehicles, got {self.vehicles!r}", field="vehicles")
        if self.style == "paper" and self.vehicles != 2:
            raise InputDataError(f"the pilots' style flies two vehicles, not {self.vehicles}; a cover campaign "
                                 "(--cover PLAN) stacks more", field="vehicles")
        if not (math.isfinite(self.duration_s) and self.duration_s > 0):
            raise InputDataError(f"expected a positive duration, got {self.duration_s}", field="duration_s")


def campaign_plan(opts: CampaignOptions) -> CampaignPlan:
    """The campaign ``opts`` describe, as a flight plan."""
    if opts.style == "cover":
        deployment: FlightPlan = load_plan(opts.cover_plan)
        cover = dataclasses.replace(opts.cover, duration_s=opts.duration_s, seed=opts.seed,
                                    takeoff_s=opts.takeoff_s, settle_s=opts.settle_s, vehicles=opts.vehicles)
        return design_cover_campaign(deployment, cover)
    paper = dataclasses.replace(opts.paper, duration_s=opts.duration_s, seed=opts.seed, takeoff_s=opts.takeoff_s,
                                settle_s=opts.settle_s, control_rate_hz=opts.control_hz)
    return paper_campaign(paper)


def _reference(path: FlightPath, t_s: float) -> Reference:
    flat = path.flat_outputs(t_s)  # one segment search for every derivative: path.derivative's bits
    return Reference(flat.position_m[0], flat.velocity_mps[0], flat.acceleration_mps2[0], path.yaw_rad)


class PathReference:
    """A position pilot's reference along ``path``: at one instant (a call), or at many at once (:meth:`at_times`,
    one evaluation of the path for all of them, each the bits of the call at its instant)."""

    def __init__(self, path: FlightPath):
        self.path = path

    def __call__(self, t_s: float) -> Reference:
        return _reference(self.path, t_s)

    def at_times(self, t_s: np.ndarray) -> list[Reference]:
        flat = self.path.flat_outputs(np.asarray(t_s, dtype=float))
        rows = (flat.position_m, flat.velocity_mps, flat.acceleration_mps2)
        for a in rows:
            a.setflags(write=False)  # rows of one array serve many steps: no pilot may write into them
        return [Reference(p, v, a, self.path.yaw_rad) for p, v, a in zip(*rows, strict=True)]


def campaign_scenario(scenario: Scenario, plan: FlightPlan) -> Scenario:
    starts = tuple(tuple(float(c) for c in v.start_m) for v in plan.vehicles)
    return scenario.replace(vehicles=len(plan.vehicles), initial_positions_m=starts)


@dataclasses.dataclass(frozen=True)
class CampaignResult:
    out_dir: Path
    logs: dict[str, Path]
    truth: Path
    sim_time_s: float
    wall_time_s: float
    samples: int
    passes: int
    min_separation_m: float
    plan: Path


def run_campaign(
    out_dir: str | Path,
    opts: CampaignOptions = CampaignOptions(),
    scenario: Scenario | None = None,
    *,
    port_bases: tuple[int, int] = (14580, 14540),
    progress: Callable[[float, float], None] | None = None,
    overwrite: bool = False,
) -> CampaignResult:
    """Fly the campaign against a lockstep SITL over UDP; write logs, truth, plan and manifest into ``out_dir``.

    The folder is written whole or not at all: a failed or interrupted campaign (Ctrl-C lands both
    vehicles first) leaves an earlier one as it was.
    """
    from ndp_cli.artifacts import atomic_dir

    out = Path(out_dir)
    campaign = campaign_plan(opts)
    scen = campaign_scenario(scenario or Scenario(), campaign.plan)
    inputs = ([scen.vehicle_file] if scen.vehicle_file else []) + ([opts.cover_plan] if opts.cover_plan else [])
    wall0 = time.monotonic()
    with atomic_dir(out, inputs, stage=STAGE, overwrite=overwrite) as staging:
        streams, report, min_sep = _fly(staging, campaign.plan, scen, opts, port_bases, progress)
        plan_path = write_plan(campaign.plan, staging / PLAN_NAME)
        from ndp_cli.logs.mavros_writer import write_mavros_log

        logs = {fmt: write_mavros_log(staging / LOG_FORMATS[fmt], streams, fmt).name for fmt in opts.formats}
        wall = time.monotonic() - wall0
        passes = sum(k not in ("turn", "hover") for k in campaign.leg_kinds)
        manifest = make_manifest(
            stage=STAGE,
            schema_version=CAMPAIGN_SCHEMA_VERSION,
            inputs=inputs,
            parameters={"campaign": dataclasses.asdict(opts), "seed": scen.seed,
                        "vehicles": len(campaign.plan.vehicles)},
        )
        manifest["outputs"] = logs | {"truth": TRUTH_NAME, "plan": plan_path.name}
        manifest["summary"] = {"sim_time_s": report["sim_time_s"], "wall_time_s": wall, "passes": passes,
                               "legs": campaign.kind_counts(),
                               "odometry_samples_per_vehicle": len(streams[0].odometry.t_s),
                               "min_separation_m": min_sep,
                               "hard_landings": report["hard_landings"], "max_impact_mps": report["max_impact_mps"],
                               "link_counters": report["counters"]}
        write_json_atomic(staging / "manifest.json", manifest)
    return CampaignResult(out, {fmt: out / name for fmt, name in logs.items()}, out / TRUTH_NAME,
                          report["sim_time_s"], wall, len(streams[0].odometry.t_s), passes, min_sep, out / PLAN_NAME)


def _fly(folder: Path, plan: FlightPlan, scen: Scenario, opts: CampaignOptions, port_bases: tuple[int, int],
         progress: Callable[[float, float], None] | None):
    """Fly ``plan`` with one position pilot per vehicle; return the recorded streams, the SITL's report and the
    closest approach (m). The SITL writes its truth file into ``folder``."""
    from ndp_cli.sim.lockstep import fly_references

    paths = [FlightPath(plan, v) for v in plan.vehicles]
    truth_path = folder / TRUTH_NAME
    report_path = folder / ".sitl_report.json"
    closest = [math.inf]

    def on_step(step: int, t_s: float, clients: list) -> None:
        positions = [c.state.position_W_m for c in clients]
        closest[0] = min(closest[0], min(float(np.linalg.norm(a - b)) for i, a in enumerate(positions)
                                         for b in positions[i + 1:]))
        if progress is not None and step % 100 == 0:
            progress(t_s, plan.flight_s)

    streams = fly_references(scen, [PathReference(p) for p in paths], plan.flight_s, truth_path,
                             pilots=[PositionPilot() for _ in paths], names=[v.name for v in plan.vehicles],
                             port_bases=port_bases, control_hz=opts.control_hz, land_timeout_s=opts.land_timeout_s,
                             report_path=report_path, on_step=on_step)
    if not report_path.is_file() or not truth_path.is_file():
        raise RuntimeError("the SITL process stopped without writing its truth file")
    report = json.loads(report_path.read_text())
    report_path.unlink()
    return streams, report, closest[0]
