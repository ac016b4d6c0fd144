"""Fly scripted references through MAVLink against the lockstep SITL and record what a log would hold.

Each vehicle follows its reference (a function of time) with the pilot it is handed (a
:class:`~ndp_cli.sim.inprocess.Pilot`, e.g. :class:`~ndp_cli.control.pilot.PositionPilot`), through its
:class:`~ndp_cli.link.client.Px4Client`
(body rates and thrust, as any offboard client); the SITL speaks UDP on its own ports and advances only when
every client has granted the frame, served in this thread whenever a client waits (no process wake-up a
frame) or, with ``sitl_process``, in its own process. The recording is the MAVROS-style telemetry and setpoints of
:class:`~ndp_cli.link.recorder.StreamRecorder`; the SITL's truth file is written beside, for scoring only.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ndp_cli.logs.streams import VehicleStreams
from ndp_cli.sim.inprocess import Pilot
from ndp_cli.sim.scenario import Scenario


def fly_references(
    scenario: Scenario,
    references: Sequence[Callable[[float], Any]],
    duration_s: float,
    truth_path: str | Path,
    *,
    pilots: Sequence[Pilot],
    names: Sequence[str] | None = None,
    port_bases: tuple[int, int] = (14580, 14540),
    control_hz: float = 50.0,
    land_timeout_s: float = 20.0,
    report_path: str | Path | None = None,
    on_step: Callable[[int, float, list], None] | None = None,
    sitl_process: bool | None = None,
) -> list[VehicleStreams]:
    """Fly ``references`` (one per vehicle of ``scenario``, each with its one of ``pilots``) for ``duration_s``,
    land, and return the streams. A reference is called with each control instant (s); one with ``at_times(t)``
    is asked for all of them at once, before the flight.

    ``on_step(step, t_s, clients)`` after each control step is flown; ``report_path``: where the SITL writes its
    report as it stops. ``sitl_process``: the SITL in its own process (:class:`~ndp_cli.sim.server.SitlProcess`)
    rather than served in this thread whenever a client waits (:class:`~ndp_cli.sim.server.SitlInline`); the
    same datagrams either way, so the same streams. None: in this thread, unless the deterministic mode is on in a
    process that did not start with its pinned environment (then a fresh process computes the world's bits).
    Ctrl-C lands every vehicle before it is raised."""
    from ndp_cli.link.client import Px4Client, lockstep_land, lockstep_wait
    from ndp_cli.link.recorder import StreamRecorder, request_recording_streams
    from ndp_cli.sim.server import Ports, SitlInline, SitlProcess

    if len(references) != scenario.vehicles or len(pilots) != scenario.vehicles:
        raise ValueError(f"{len(references)} references and {len(pilots)} pilots for {scenario.vehicles} vehicles")
    names = list(names or [f"uav{i}" for i in range(scenario.vehicles)])
    dt = scenario.frame_dt_s
    ports = Ports(port_bases[0], port_bases[1])
    if sitl_process is None:
        from ndp_cli import numerics

        sitl_process = numerics.deterministic() and not numerics.process_started_pinned()
    if sitl_process:
        server = SitlProcess(scenario, lockstep=True, ports=ports, truth_path=truth_path, report_path=report_path)
        server.start()
    clients = [Px4Client(f"udpin:127.0.0.1:{port_bases[1] + i}", target_system=i + 1)
               for i in range(scenario.vehicles)]
    if not sitl_process:
        try:
            server = SitlInline(scenario, ports=ports, truth_path=truth_path, report_path=report_path).start()
        except BaseException:
            for c in clients:
                c.close()
            raise
        for c in clients:
            c.on_wait = server.serve
    step = max(1, int(round(1.0 / (control_hz * dt))))  # frames per control period
    frames = range(0, int(math.ceil(duration_s / dt)), step)
    frame = 0
    try:
        # a reference with at_times(t) gives every control instant's at once (the instants k dt, as below), before
        # any vehicle is armed
        tables = [ref.at_times(np.arange(frames.start, frames.stop, step) * dt) if hasattr(ref, "at_times")
                  else None for ref in references]
        for c in clients:
            c.connect(10.0)
            request_recording_streams(c)
        recorders = [StreamRecorder(c, n) for c, n in zip(clients, names, strict=True)]
        for c in clients:
            c.set_body_rates([0.0, 0.0, 0.0], 0.0)
            c.start_offboard()
            c.arm()
        try:
            for j, k in enumerate(frames):
                t = k * dt
                frame += step
                for c, pilot, ref, table in zip(clients, pilots, references, tables, strict=True):
                    rates, thrust = pilot.command(c.state, ref(t) if table is None else table[j], step * dt)
                    with c.batch():
                        c.set_body_rates(rates, thrust)
                        c.grant(frame)
                lockstep_wait(clients, frame)
                if on_step is not None:
                    on_step(k // step, t, clients)
        except KeyboardInterrupt:
            lockstep_land(clients, frame, dt, land_timeout_s)  # every vehicle down before the flight is given up
            raise
        frame = lockstep_land(clients, frame, dt, land_timeout_s)
        for r in recorders:
            r.recording = False
        streams = [r.streams() for r in recorders]
    finally:
        for c in clients:
            c.close()
        server.stop()
    return streams
