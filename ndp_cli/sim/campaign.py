"""``ndp sitl collect``: the paper's downwash data campaign, flown through MAVLink.

Vehicle 0 (``uav0``, the lower one) takes off and holds its position; vehicle
1 (``uav1``) makes straight passes over it at heights between 0.4 and 1.6 m
above and at varied speeds, turning and changing height well clear of it, as
the paper's pilots did. Both are flown by :class:`~ndp_cli.link.pilot.PositionPilot`
through their :class:`~ndp_cli.link.client.Px4Client`, in lockstep with the
SITL over UDP; the world is never touched directly. Telemetry is logged at
100 Hz as MAVROS topics (ROS2 MCAP and ROS1 bag) and the SITL's truth file is
written beside the logs.

Time line: take-off (``takeoff_s``), settle, passes for ``duration_s``, land.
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
from ndp_cli.link.pilot import PositionPilot, Reference
from ndp_cli.sim.scenario import Scenario

CAMPAIGN_SCHEMA_VERSION = 1
LOG_FORMATS = {"mcap": "campaign.mcap", "bag": "campaign.bag", "db3": "campaign_db3"}


@dataclasses.dataclass(frozen=True)
class CampaignOptions:
    duration_s: float = 570.0
    seed: int = 0
    lower_position_m: tuple[float, float, float] = (0.0, 0.0, 1.0)
    height_range_m: tuple[float, float] = (0.4, 1.6)  # upper above lower
    # Pass heights: ``near_fraction`` of them uniform over ``near_height_range_m`` (where the downwash is
    # strong and changes fastest), the rest uniform over the whole ``height_range_m``; heights and speeds are
    # stratified, ``strata`` equal-probability strata visited once per run of ``strata`` passes.
    near_height_range_m: tuple[float, float] = (0.4, 0.9)
    near_fraction: float = 0.5
    strata: int = 6
    speed_range_mps: tuple[float, float] = (0.3, 1.5)  # peak speed of a pass
    lateral_offset_max_m: float = 0.25
    pass_half_length_m: float = 1.5  # turns 1.5 m clear horizontally, outside the 1 m interaction radius
    turn_s: float = 2.5
    # The lower vehicle sways along x around its position after take-off and settling (amplitude m, period s;
    # 0: it holds), so the relative velocity of a pass is not just the upper vehicle's velocity.
    lower_sway_m: float = 0.0
    lower_sway_period_s: float = 8.0
    control_hz: float = 50.0  # the pilots' setpoint rate (the authors' code ran 50 Hz); telemetry stays 100 Hz
    takeoff_s: float = 6.0
    settle_s: float = 2.0
    land_timeout_s: float = 20.0
    formats: tuple[str, ...] = ("mcap", "bag")


@dataclasses.dataclass(frozen=True)
class Segment:
    """A min-jerk move from ``start`` to ``end`` (ENU, m) over ``[t0_s, t0_s + duration_s]``."""

    t0_s: float
    duration_s: float
    start: np.ndarray
    end: np.ndarray
    kind: str  # "takeoff", "pass", "turn", "hover"

    def reference(self, t_s: float) -> Reference:
        tau = min(max((t_s - self.t0_s) / self.duration_s, 0.0), 1.0)
        d = self.end - self.start
        s = 10 * tau**3 - 15 * tau**4 + 6 * tau**5
        ds = (30 * tau**2 - 60 * tau**3 + 30 * tau**4) / self.duration_s
        dds = (60 * tau - 180 * tau**2 + 120 * tau**3) / self.duration_s**2
        return Reference(self.start + s * d, ds * d, dds * d)


class _Strata:
    """Draws in [0, 1): every run of ``n`` draws puts one in each of ``n`` equal strata, in random order.

    So even a short campaign covers the whole range (``n`` ≤ 1: plain uniform draws).
    """

    def __init__(self, rng: np.random.Generator, n: int) -> None:
        self.rng, self.n, self.queue = rng, max(int(n), 1), []

    def __call__(self) -> float:
        if not self.queue:
            self.queue = [int(k) for k in self.rng.permutation(self.n)]
        return (self.queue.pop() + float(self.rng.uniform())) / self.n


def _height_quantile(u: float, opts: CampaignOptions) -> float:
    """Quantile ``u`` of the pass-height distribution: ``near_fraction`` of it uniform over the near band,
    the rest uniform over the whole range (m above the lower vehicle)."""
    lo, hi = opts.height_range_m
    grid = np.linspace(lo, hi, 1201)
    n_lo, n_hi = opts.near_height_range_m
    near = np.clip((grid - n_lo) / max(n_hi - n_lo, 1e-9), 0.0, 1.0)
    cdf = opts.near_fraction * near + (1.0 - opts.near_fraction) * (grid - lo) / (hi - lo)
    return float(np.interp(u, cdf, grid))


def plan_upper(opts: CampaignOptions) -> list[Segment]:
    """The upper vehicle's segments: take-off beside the lower one, passes and turns, hover to the end."""
    rng = np.random.default_rng(opts.seed)
    height_u, speed_u = _Strata(rng, opts.strata), _Strata(rng, opts.strata)
    low = np.asarray(opts.lower_position_m, dtype=float)
    L = opts.pass_half_length_m
    segs: list[Segment] = []
    side = -1.0
    first = low + np.array([side * L, 0.0, _height_quantile(height_u(), opts)])
    ground = np.array([first[0], first[1], 0.0])
    segs.append(Segment(0.0, opts.takeoff_s, ground, first, "takeoff"))
    t = opts.takeoff_s + opts.settle_s
    segs.append(Segment(opts.takeoff_s, opts.settle_s, first, first, "hover"))
    end_t = t + opts.duration_s
    pos = first
    while True:
        v_lo, v_hi = opts.speed_range_mps
        speed = v_lo + (v_hi - v_lo) * speed_u()
        T = 1.875 * 2 * L / speed  # min-jerk peak speed = 1.875 D / T
        if t + T > end_t:
            break
        target = pos.copy()
        target[0] = low[0] - side * L
        segs.append(Segment(t, T, pos, target, "pass"))
        t += T
        pos = target
        side = -side
        nxt = pos.copy()
        nxt[1] = low[1] + float(rng.uniform(-opts.lateral_offset_max_m, opts.lateral_offset_max_m))
        nxt[2] = low[2] + _height_quantile(height_u(), opts)
        if t + opts.turn_s > end_t:
            break
        segs.append(Segment(t, opts.turn_s, pos, nxt, "turn"))
        t += opts.turn_s
        pos = nxt
    segs.append(Segment(t, max(end_t - t, 1e-3), pos, pos, "hover"))
    return segs


def lower_reference(opts: CampaignOptions, t_s: float) -> Reference:
    """The lower vehicle's reference: take-off, then hold or sway along x (ENU)."""
    low = np.asarray(opts.lower_position_m, dtype=float)
    if t_s < opts.takeoff_s:
        return Segment(0.0, opts.takeoff_s, np.array([low[0], low[1], 0.0]), low, "takeoff").reference(t_s)
    t = t_s - opts.takeoff_s - opts.settle_s
    if opts.lower_sway_m <= 0.0 or t <= 0.0:
        return Reference(low.copy())
    w = 2.0 * math.pi / opts.lower_sway_period_s
    a = opts.lower_sway_m
    e = np.array([1.0, 0.0, 0.0])
    return Reference(low + a * math.sin(w * t) * e, a * w * math.cos(w * t) * e, -a * w * w * math.sin(w * t) * e)


def _reference_at(segs: list[Segment], t_s: float) -> Reference:
    for s in segs:
        if t_s < s.t0_s + s.duration_s:
            return s.reference(t_s)
    return segs[-1].reference(t_s)


def campaign_scenario(scenario: Scenario, opts: CampaignOptions) -> Scenario:
    low = tuple(opts.lower_position_m)
    upper0 = plan_upper(opts)[0].start
    return scenario.replace(vehicles=2, initial_positions_m=((low[0], low[1], 0.0), tuple(float(v) for v in upper0)))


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


def run_campaign(
    out_dir: str | Path,
    opts: CampaignOptions = CampaignOptions(),
    scenario: Scenario | None = None,
    *,
    port_bases: tuple[int, int] = (14580, 14540),
    progress: Callable[[float, float], None] | None = None,
) -> CampaignResult:
    """Fly the campaign against a lockstep SITL over UDP and write logs, truth and a manifest into ``out_dir``."""
    from ndp_cli.link.client import Px4Client, lockstep_advance, lockstep_wait
    from ndp_cli.link.dialect import mavlink
    from ndp_cli.link.recorder import StreamRecorder
    from ndp_cli.logs.mavros_writer import write_mavros_log
    from ndp_cli.sim.server import Ports, SitlProcess

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    scen = campaign_scenario(scenario or Scenario(), opts)
    segs = plan_upper(opts)
    dt = scen.frame_dt_s
    wall0 = time.monotonic()
    truth_path = out / "truth.parquet"
    report_path = out / ".sitl_report.json"
    server = SitlProcess(scen, lockstep=True, ports=Ports(port_bases[0], port_bases[1]), truth_path=truth_path,
                         report_path=report_path)
    server.start()
    clients = [Px4Client(f"udpin:127.0.0.1:{port_bases[1] + i}", target_system=i + 1) for i in range(2)]
    try:
        for c in clients:
            c.connect(10.0)
            for msg_id in (mavlink.MAVLINK_MSG_ID_ATTITUDE, mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION,
                           mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED):
                c.set_message_interval(msg_id, None)
            c.set_message_interval(mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, 10.0)
            c.set_message_interval(mavlink.MAVLINK_MSG_ID_HEARTBEAT, 5.0)
        recorders = [StreamRecorder(c, f"uav{i}") for i, c in enumerate(clients)]
        pilots = [PositionPilot(), PositionPilot()]
        for c in clients:
            c.set_body_rates([0.0, 0.0, 0.0], 0.0)
            c.start_offboard()
            c.arm()
        frame = 0
        t_end = segs[-1].t0_s + segs[-1].duration_s
        step = max(1, int(round(1.0 / (opts.control_hz * dt))))  # frames per control period
        n_frames = int(math.ceil(t_end / dt))
        min_sep = math.inf
        for k in range(0, n_frames, step):
            t = k * dt
            refs = [lower_reference(opts, t), _reference_at(segs, t)]
            frame += step
            for c, p, r in zip(clients, pilots, refs, strict=True):
                rates, thrust = p.command(c.state, r, step * dt)
                with c.batch():
                    c.set_body_rates(rates, thrust)
                    c.grant(frame)
            lockstep_wait(clients, frame)
            min_sep = min(min_sep, float(np.linalg.norm(clients[0].state.position_W_m - clients[1].state.position_W_m)))
            if progress is not None and k % (100 * step) == 0:
                progress(t, t_end)
        for c in clients:
            c.land()
        t_land = 0.0
        while t_land < opts.land_timeout_s and any(c.state.armed for c in clients):
            frame += 10
            lockstep_advance(clients, frame)
            t_land += 10 * dt
        for r in recorders:
            r.recording = False
        streams = [r.streams() for r in recorders]
    finally:
        for c in clients:
            c.close()
        server.stop()
    if not report_path.is_file() or not truth_path.is_file():
        raise RuntimeError("the SITL process stopped without writing its truth file")
    report = json.loads(report_path.read_text())
    report_path.unlink()
    logs = {}
    for fmt in opts.formats:
        logs[fmt] = write_mavros_log(out / LOG_FORMATS[fmt], streams, fmt)
    wall = time.monotonic() - wall0
    result = CampaignResult(out, logs, truth_path, report["sim_time_s"], wall, len(streams[0].odometry.t_s),
                            sum(s.kind == "pass" for s in segs), min_sep)
    manifest = make_manifest(
        stage="sitl-collect",
        schema_version=CAMPAIGN_SCHEMA_VERSION,
        inputs=[scen.vehicle_file] if scen.vehicle_file else [],
        parameters={"campaign": dataclasses.asdict(opts), "seed": scen.seed, "vehicles": 2},
    )
    manifest["outputs"] = {k: v.name for k, v in logs.items()} | {"truth": truth_path.name}
    manifest["summary"] = {"sim_time_s": report["sim_time_s"], "wall_time_s": wall, "passes": result.passes,
                           "odometry_samples_per_vehicle": result.samples, "min_separation_m": min_sep,
                           "hard_landings": report["hard_landings"], "max_impact_mps": report["max_impact_mps"],
                           "link_counters": report["counters"]}
    write_json_atomic(out / "manifest.json", manifest)
    return result
