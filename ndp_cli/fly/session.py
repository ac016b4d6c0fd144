"""A round's connections: the built-in SITL or the vehicles, their links and driver, the controllers and the bus."""

from __future__ import annotations

import random
import socket
from pathlib import Path

from ndp_cli.artifacts import sha256_file
from ndp_cli.errors import InputDataError, NdpError
from ndp_cli.fly.bus import LocalBus, UdpBus
from ndp_cli.fly.bus_auth import NAME_BYTES, read_key
from ndp_cli.fly.bus_checks import RecordChecks
from ndp_cli.fly.controller import NETWORK_CONTROLLERS, POSITION_CONTROLLERS, ControllerOptions, VehicleController
from ndp_cli.fly.links import clear_realtime_priority, set_realtime_priority
from ndp_cli.fly.options import FlyOptions
from ndp_cli.fly.predict import DownwashPredictor
from ndp_cli.plan.experiment import FlightPlan
from ndp_cli.plan.path import FlightPath


def sitl_timing(control_rate_hz: float) -> tuple[float, float, int]:
    """``(frame_hz, physics_hz, frames per control step)``: frames of at most 10 ms, a whole number per step."""
    frames = max(1, int(round(100.0 / control_rate_hz)))
    frame_hz = control_rate_hz * frames
    substeps = max(1, int(-(-500.0 // frame_hz)))
    return frame_hz, frame_hz * substeps, frames


def sitl_scenario(plan: FlightPlan, options: FlyOptions, round_index: int):
    from ndp_cli.sim.scenario import TimingOptions, load_scenario

    frame_hz, physics_hz, frames = sitl_timing(plan.control_rate_hz)
    base = load_scenario(options.scenario)
    scenario = base.replace(
        vehicles=len(plan.vehicles),
        seed=options.seed + round_index - 1,
        initial_positions_m=tuple(v.start_m for v in plan.vehicles),
        initial_yaw_rad=plan.vehicles[0].yaw_rad,
        timing=TimingOptions(physics_hz=physics_hz, frame_hz=frame_hz, lockstep=options.lockstep),
    )
    return scenario, frames


def free_port_base(count: int, attempts: int = 50) -> int:
    """A base port with ``count`` consecutive free UDP ports on 127.0.0.1."""
    for _ in range(attempts):
        base = random.randint(20000, 60000 - count)
        socks = []
        try:
            for k in range(count):
                s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                socks.append(s)
                s.bind(("127.0.0.1", base + k))
            return base
        except OSError:
            continue
        finally:
            for s in socks:
                s.close()
    raise NdpError("no free local UDP ports for the SITL endpoints")


class Session:
    """Links, driver and clean-up for one round."""

    def __init__(self, plan: FlightPlan, options: FlyOptions, round_index: int):
        from ndp_cli.fly.links import (
            InProcessDriver,
            InProcessLink,
            RealtimeDriver,
            UdpLockstepDriver,
            set_realtime_priority,
        )

        self.server = None
        self.world = None
        self.clients: list = []
        self.recorders: dict = {}
        self.priority = False
        n = len(plan.vehicles)
        period = 1.0 / plan.control_rate_hz
        if options.connect:
            from ndp_cli.link.client import Px4Client
            from ndp_cli.link.recorder import StreamRecorder

            # each URL reaches one vehicle: its client takes the system id of the first autopilot it hears
            self.links = [Px4Client(url, target_system=None) for url in options.connect]
            self.clients = self.links
            # the flight record: every stream at the rate and with the stamps the vehicle sent it
            self.recorders = {plan.vehicles[i].name: StreamRecorder(link, plan.vehicles[i].name, vehicle_clock=True)
                              for i, link in zip(flown_indices(plan, options), self.links, strict=True)}
            self.driver = RealtimeDriver(period)
            self._own_priority(options)
            return
        from ndp_cli.sim.world import World

        scenario, frames = sitl_scenario(plan, options, round_index)
        if options.transport == "inprocess":
            if not options.lockstep:
                raise InputDataError("the in-process SITL runs in lockstep; use transport 'udp' for real time",
                                     field="transport")
            self.world = World(scenario, record_truth=False)
            self.links = [InProcessLink(self.world, i) for i in range(n)]
            self.driver = InProcessDriver(self.world, frames)
            return
        from ndp_cli.link.client import Px4Client
        from ndp_cli.sim.server import Ports, SitlProcess, SitlServer

        ports = Ports(vehicle_port_base=free_port_base(n), client_port_base=free_port_base(n))
        self.links = [Px4Client(f"udpin:127.0.0.1:{ports.client_port_base + i}", target_system=i + 1)
                      for i in range(n)]
        for link in self.links:
            link.lands_by_contact = True  # the built-in SITL's landed state is its floor contact
        self.clients = self.links
        if options.lockstep:  # the world in a thread of this process (its counters stay readable)
            self.world = World(scenario, record_truth=False)
            self.server = SitlServer(self.world, lockstep=True, ports=ports).start()
            self.driver = UdpLockstepDriver(self.links, self.world.dt_s, frames)
        else:  # real time: the world in its own process, as a separate autopilot would be
            self.server = SitlProcess(scenario, lockstep=False, ports=ports).start()
            self.driver = RealtimeDriver(period)
            if options.realtime_priority:
                set_realtime_priority(self.server.process.pid, 20)
            self._own_priority(options)

    def _own_priority(self, options: FlyOptions) -> None:
        if options.realtime_priority:
            self.priority = set_realtime_priority(0, 10)

    def close(self) -> None:
        if self.priority:
            clear_realtime_priority(0)
        for c in self.clients:
            try:
                c.close()
            except OSError:
                pass
        if self.server is not None:
            self.server.stop()


def flown_indices(plan: FlightPlan, options: FlyOptions) -> list[int]:
    """The plan indices of the vehicles this process flies: every one, or ``options.only``'s."""
    names = [v.name for v in plan.vehicles]
    if options.only is None:
        return list(range(len(names)))
    if options.only not in names:
        raise InputDataError(f"no vehicle '{options.only}' in the plan (it has {', '.join(names)})",
                             path=plan.source, field="only")
    return [names.index(options.only)]


def controller_model(options: FlyOptions):
    """The controller's vehicle and the effects its NMPC holds (bad or unusable effects raise, naming the field)."""
    from ndp_cli.control.model_effects import model_effects
    from ndp_cli.model.vehicle import load_vehicle

    vehicle = load_vehicle(options.vehicle_file)
    return vehicle, model_effects(vehicle, options.vehicle_file, options.ignore_effects)


def round_controllers(plan: FlightPlan, options: FlyOptions, predictor: DownwashPredictor | None):
    vehicle, effects = controller_model(options)
    observer, adaptation = options.estimator_options()
    copts = ControllerOptions(controller=options.controller, control_rate_hz=plan.control_rate_hz,
                              initial_hover_throttle=options.initial_hover_throttle,
                              prediction_lead_s=options.prediction_lead_s, hover_estimator=options.hover_estimator,
                              observer=observer, adaptation=adaptation)
    kind = VehicleController
    if options.controller in POSITION_CONTROLLERS:
        from ndp_cli.fly.px4_position import Px4PositionController as kind
    keep = bool(options.sitl and options.lockstep and not options.connect)  # the same instants every round
    return [kind(v.name, vehicle, FlightPath(plan, v), copts, predictor, effects=effects, keep_horizons=keep)
            for v in (plan.vehicles[i] for i in flown_indices(plan, options))]


def predictor_for(plan: FlightPlan, options: FlyOptions) -> tuple[DownwashPredictor | None, dict | None]:
    """NDP-NMPC's predictor and the manifest's model entry (path, hash, γ); (None, None) for plain NMPC."""
    if options.controller not in NETWORK_CONTROLLERS:
        return None, None
    from ndp_cli.fly.plausibility import check_model

    predictor = DownwashPredictor(options.model, plan.gating.horizontal_radius_m, plan.gating.above_only,
                                  plan.gating.min_height_m)
    forces = check_model(plan, predictor.bundle, controller_model(options)[0], flown_indices(plan, options))
    entry = {"path": str(options.model), "sha256": sha256_file(Path(options.model) / "model.npz"),
             "gamma": predictor.bundle.gamma, "force_check": forces.to_dict()}
    return predictor, entry


def open_bus(options: FlyOptions, checks: RecordChecks):
    """The in-process bus, or the authenticated UDP bus holding neighbours' records to ``checks``."""
    if options.bus_bind is None:
        return LocalBus()
    return UdpBus(options.bus_bind, list(options.bus_peers), read_key(options.bus_key), checks)


def check_bus(plan: FlightPlan, options: FlyOptions) -> None:
    """A UDP bus's key is usable and every vehicle name fits a datagram (one-line errors before anything flies)."""
    if options.bus_bind is None:
        return
    read_key(options.bus_key)
    for i, v in enumerate(plan.vehicles):
        if len(v.name.encode()) > NAME_BYTES:
            raise InputDataError(f"a name of at most {NAME_BYTES} bytes to travel on the bus, got {v.name!r}",
                                 path=plan.source, field=f"vehicles[{i}].name")
