"""SITL speed: in-process lockstep, lockstep over UDP, real-time telemetry jitter.

    .venv/bin/python benchmarks/sitl_speed.py [--seconds 10] [--reps 3] [--vehicles 2]

1. In-process lockstep, ``--vehicles`` vehicles (2 by default; spaced 1 m apart
   in x, every other one 0.8 m higher), physics 500 Hz, sensors/frames 100 Hz,
   all in OFFBOARD: the world alone, and the world with a position pilot per
   vehicle reading the sensors (in-process). Baseline in the same process: the
   same world with its frame function interpreted by CasADi instead of
   compiled (NDP_SITL_NO_JIT). With more than two vehicles also a whole
   ``ndp fly`` round in the in-process lockstep SITL (NMPC per vehicle, 50 Hz)
   of ``pipelines/crossing5.toml`` (five vehicles; its first ``--vehicles`` when fewer).
2. Lockstep over UDP: the SITL in its own process, two Px4Clients with
   position pilots, one datagram per vehicle and frame each way; and the same
   datagrams with the SITL served in the clients' thread whenever they wait
   (``SitlInline``, what ``ndp sitl collect`` and the demo's campaign fly).
3. Real time over UDP: ODOMETRY inter-arrival period at a client (target
   10 ms) and the SITL's own frame period, jitter = |period - 10 ms|; again
   with SCHED_FIFO for the SITL process and the client where the system allows.

Figures are medians over repetitions; the machine is shared, so they are noisy.

Where the time goes (per frame of 10 ms, medians; load 7-10 on the 2 shared cores, so every figure is
2-4x an idle core's):

- In process, 2 vehicles, no pilot: 270 us a frame before the sensor and truth work was batched, of
  which the disturbance field (the downwash of every pair in range, ``sim/disturbances.py`` and
  ``sim/air``) 97 us, the sensors 93 us (now 48 us: the noise drawn 250 frames at once, the Hamilton
  product and norm as whole-array operations), two setpoints 30 us, two commanders 19 us, the truth
  row 15 us (now kept as the frame's arrays and built once), the compiled physics (5 substeps at 500 Hz)
  8 us. 5 vehicles: 366 us, the field 136 us, the setpoints 69 us. The field is now the largest share.
- With a position pilot per vehicle: each pilot adds about as much as the world's own vehicle work
  (its observer, attitude and rotation matrix from the frames module, 2.7x faster now for one vehicle).
- Over UDP in lockstep: one datagram per vehicle and frame each way already; under load the frame
  waits on the scheduler: a frame wakes the SITL process and the client twice each (one datagram per
  vehicle endpoint), and the time inside ``sendto`` and ``select`` is most of the wall time; the CPU
  of the client is its pilots and parsing six messages a vehicle, the SITL's the world plus five
  encoded messages a vehicle. Served in the clients' thread (the same datagrams, byte for byte the same
  logs and truth: ``tests/speed/test_lockstep_bits.py``) no frame waits on a wake-up: 7.6x against the
  SITL process's 3.7x in the same run (load 3.3-3.8), 0.100 CPU s per simulated s against 0.142 for the
  two processes together; what is left is Python on both sides of the wire (the pilots, pymavlink's
  packing and parsing, the world's field and sensors).
- Since (2 vehicles with a position pilot each, the telemetry the UDP server builds each frame; load 0.8-1.4):
  368 us a frame against 493 us before: the pilots 62 us (130: their arithmetic on floats, 42 -> 14 us a
  command on a quiet core), the field 148 us (171: the sources' history in one array, the rotor torque's cross
  product as two permuted products), the sensors 30 us, the telemetry's frame conversions 102 us (136: the
  frames module's batched quaternion products and rotation matrices). The field is the largest share now. Over
  UDP a client's MAVLink parsing was a fifth of the frame: a datagram's whole packets are now decoded in one pass
  (``ndp_cli.link.datagrams``), not byte by byte.
- A whole ``ndp fly`` round, 5 vehicles (cProfile, 38.6 s simulated): the flight paths' flat outputs
  for the 21-node references were 39 % of the time (12 piecewise-polynomial evaluations per vehicle and
  step, now one segment search per phase), the world's frames 9 %, the NMPC steps 4 %, the log writer 3 %.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

import numpy as np


def _positions(n: int) -> tuple[tuple[float, float, float], ...]:
    """Two vehicles as before (the upper one 0.2 m aside, 0.8 m up); more spaced 1 m along x, alternating height."""
    if n == 2:
        return ((0.0, 0.0, 1.0), (0.2, 0.0, 1.8))
    return tuple((-2.0 + 1.0 * i, 0.0, 1.0 + 0.8 * (i % 2)) for i in range(n))


def _world(jit: bool, n: int = 2):
    if jit:
        os.environ.pop("NDP_SITL_NO_JIT", None)
    else:
        os.environ["NDP_SITL_NO_JIT"] = "1"
    from ndp_cli.link import px4
    from ndp_cli.sim.scenario import Scenario
    from ndp_cli.sim.world import World

    w = World(Scenario(vehicles=n, initial_positions_m=_positions(n)))
    os.environ.pop("NDP_SITL_NO_JIT", None)
    w.state[:, 13:17] = w.vehicle.hover_rotor_speed_krpm
    for i in range(n):
        w.set_attitude_target(i, px4.TYPE_MASK_BODY_RATES, [0, 0, 0, 0], [0, 0, 0], 0.3)
        w.set_mode(i, px4.MAIN_OFFBOARD)
        w.arm(i)
    return w


def in_process(seconds: float, jit: bool, pilot: bool, n: int = 2) -> tuple[float, float]:
    """(x real time on the wall clock, x real time per second of this thread's CPU time)."""
    from ndp_cli.control.pilot import PositionPilot, Reference
    from ndp_cli.link.client import VehicleState

    w = _world(jit, n)
    frames = int(seconds / w.dt_s)
    pilots = [PositionPilot() for _ in range(n)]
    refs = [Reference(np.array(p)) for p in _positions(n)]
    t0 = time.perf_counter()
    c0 = time.thread_time()
    for _ in range(frames):
        r = w.reading
        for i in range(n):
            if pilot:
                st = VehicleState(t_s=r.t_s, position_W_m=r.position_W_m[i], velocity_W_mps=r.velocity_W_mps[i],
                                  q_WB=r.q_WB[i], omega_B_radps=r.omega_B_radps[i])
                rates, thrust = pilots[i].command(st, refs[i], w.dt_s)
            else:
                rates, thrust = np.zeros(3), 0.3
            w.set_attitude_target(i, 128, [0, 0, 0, 0], rates, thrust)
        w.step()
    cpu_s = time.thread_time() - c0
    return frames * w.dt_s / (time.perf_counter() - t0), frames * w.dt_s / cpu_s


def fly_round_speed(n: int) -> tuple[float, float, int]:
    """(x real time, simulated s, vehicles) of one ``ndp fly`` NMPC round of crossing5.toml in the in-process
    lockstep SITL (its first ``n`` vehicles), pre-arm to landing."""
    import tempfile
    from pathlib import Path

    from ndp_cli.fly.options import FlyOptions
    from ndp_cli.fly.stage import fly
    from ndp_cli.plan.files import load_plan

    plan = load_plan(Path(__file__).resolve().parents[1] / "pipelines" / "crossing5.toml")
    plan = plan.replace(rounds=1, vehicles=plan.vehicles[:n])
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        sim = {}
        result = fly(plan, Path(tmp) / "run", FlyOptions(controller="nmpc"),
                     session_hook=lambda session, controllers: sim.setdefault("world", session.world))
        wall = time.perf_counter() - t0
        if result.status != "complete":
            raise RuntimeError(f"the round did not complete: {result.failure}")
    return sim["world"].t_s / wall, sim["world"].t_s, len(plan.vehicles)


def lockstep_udp(seconds: float, served_here: bool = False) -> tuple[float, float, float]:
    """(x real time, client CPU s per simulated s, SITL CPU s per simulated s while serving); ``served_here``: the
    SITL served in the clients' thread whenever they wait (:class:`~ndp_cli.sim.server.SitlInline`, the same UDP
    datagrams; the client's CPU then includes the SITL's)."""
    import contextlib
    import json
    import tempfile
    from pathlib import Path

    from ndp_cli.control.pilot import PositionPilot, Reference
    from ndp_cli.link.client import Px4Client, lockstep_wait
    from ndp_cli.link.ports import free_port_bases
    from ndp_cli.sim.scenario import Scenario
    from ndp_cli.sim.server import Ports, SitlInline, SitlProcess

    v, c = free_port_bases(2)
    scen = Scenario(vehicles=2, initial_positions_m=((0.0, 0.0, 0.0), (1.5, 0.0, 0.0)))
    tmp = tempfile.TemporaryDirectory()
    report = Path(tmp.name) / "report.json"
    with contextlib.ExitStack() as stack:
        if not served_here:
            stack.enter_context(SitlProcess(scen, lockstep=True, ports=Ports(v, c), report_path=report))
        clients = [Px4Client(f"udpin:127.0.0.1:{c + i}", target_system=i + 1) for i in range(2)]
        if served_here:
            server = stack.enter_context(SitlInline(scen, ports=Ports(v, c), report_path=report))
            for cl in clients:
                cl.on_wait = server.serve
        from ndp_cli.link.dialect import mavlink

        for cl in clients:
            cl.connect(20.0)
            for mid in (mavlink.MAVLINK_MSG_ID_ATTITUDE, mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION,
                        mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED):
                cl.set_message_interval(mid, None)
            cl.set_body_rates([0, 0, 0], 0.0)
            cl.start_offboard()
            cl.arm()
        pilots = [PositionPilot(), PositionPilot()]
        refs = [Reference(np.array([0.0, 0.0, 1.0])), Reference(np.array([1.5, 0.0, 2.0]))]
        frames = int(seconds * 100)
        cpu0 = time.process_time()
        t0 = time.perf_counter()
        for k in range(1, frames + 1):
            for cl, p, r in zip(clients, pilots, refs, strict=True):
                rates, thrust = p.command(cl.state, r, 0.01)
                with cl.batch():
                    cl.set_body_rates(rates, thrust)
                    cl.grant(k)
            lockstep_wait(clients, k)
        ratio = frames * 0.01 / (time.perf_counter() - t0)
        client_cpu = (time.process_time() - cpu0) / (frames * 0.01)
        for cl in clients:
            cl.close()
    rep = json.loads(report.read_text())
    tmp.cleanup()
    sitl_cpu = rep["cpu_s_serving"] / rep["sim_time_s"]  # includes the connection and arming phase
    return ratio, client_cpu, sitl_cpu


def _fifo(pid: int, priority: int) -> bool:
    try:
        os.sched_setscheduler(pid, os.SCHED_FIFO, os.sched_param(priority))
        return True
    except (AttributeError, OSError):
        return False


def realtime_jitter(seconds: float, fifo: bool = False) -> tuple[float, float, float, float]:
    """Jitter p50/p99 at the client and in the SITL; ``fifo``: SCHED_FIFO for both (as ``ndp fly`` asks)."""
    import json
    import tempfile
    from pathlib import Path

    from ndp_cli.link.client import Px4Client
    from ndp_cli.link.ports import free_port_bases
    from ndp_cli.sim.scenario import Scenario
    from ndp_cli.sim.server import Ports, SitlProcess

    v, c = free_port_bases(2)
    with tempfile.TemporaryDirectory() as tmp:
        report = Path(tmp) / "report.json"
        proc = SitlProcess(Scenario(vehicles=2), lockstep=False, ports=Ports(v, c), report_path=report).start()
        if fifo and not (_fifo(proc.process.pid, 20) and _fifo(0, 10)):
            proc.stop()
            raise PermissionError("SCHED_FIFO refused")
        try:
            cl = Px4Client(f"udpin:127.0.0.1:{c}", target_system=1)
            cl.connect(20.0)
            arrivals = []
            cl.listeners.append(lambda m: arrivals.append(time.perf_counter()) if m.get_type() == "ODOMETRY" else None)
            t_end = time.perf_counter() + seconds
            while time.perf_counter() < t_end:
                cl.poll(0.05)
            cl.close()
        finally:
            if fifo:
                os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
            proc.stop()
        sitl = json.loads(report.read_text())["frame_jitter_ms"]
    jitter = np.abs(np.diff(arrivals) - 0.01) * 1e3
    return float(np.median(jitter)), float(np.percentile(jitter, 99)), sitl["p50"], sitl["p99"]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=10.0, help="simulated seconds per measurement")
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--vehicles", type=int, default=2, help="vehicles of the in-process lockstep figures (2-8)")
    args = ap.parse_args()
    med = statistics.median
    n = args.vehicles
    base = med(in_process(args.seconds / 2, jit=False, pilot=False, n=n)[0] for _ in range(args.reps))
    runs = [in_process(args.seconds, jit=True, pilot=False, n=n) for _ in range(args.reps)]
    world, world_cpu = med(r[0] for r in runs), med(r[1] for r in runs)
    runs = [in_process(args.seconds, jit=True, pilot=True, n=n) for _ in range(args.reps)]
    with_pilot, pilot_cpu = med(r[0] for r in runs), med(r[1] for r in runs)
    print(f"in-process lockstep, {n} vehicles, 500 Hz physics, 100 Hz sensors: {world:.1f}x real time "
          f"(interpreted baseline {base:.1f}x, compiled/interpreted {world / base:.2f}); with pilots {with_pilot:.1f}x")
    print(f"  per second of CPU time (what an idle core gives): world {world_cpu:.1f}x, with pilots {pilot_cpu:.1f}x")
    fly_x = fly_s = float("nan")
    if n > 2:
        fly_x, fly_s, fly_n = fly_round_speed(n)
        print(f"  ndp fly, in-process lockstep, {fly_n} vehicles with an NMPC each at 50 Hz (crossing5.toml, "
              f"{fly_s:.1f} s simulated, pre-arm to landed): {fly_x:.1f}x real time")
    runs = [lockstep_udp(args.seconds) for _ in range(args.reps)]
    udp, ccpu, scpu = (med(r[k] for r in runs) for k in range(3))
    print(f"lockstep over UDP, SITL process + 2 Px4Clients with pilots: {udp:.1f}x real time; CPU per simulated s: "
          f"clients {ccpu:.3f} s, SITL process {scpu:.3f} s -> "
          f"{1 / max(ccpu, scpu):.1f}x bound on two idle cores")
    runs = [lockstep_udp(args.seconds, served_here=True) for _ in range(args.reps)]
    here, here_cpu = med(r[0] for r in runs), med(r[1] for r in runs)
    print(f"  the same datagrams, the SITL served in the clients' thread (what the campaign flies): {here:.1f}x real "
          f"time, {here_cpu:.3f} CPU s per simulated s ({1 / here_cpu:.1f}x on one idle core)")
    jit = [realtime_jitter(args.seconds) for _ in range(args.reps)]
    c50, c99, s50, s99 = (med(j[k] for j in jit) for k in range(4))
    print(f"real time over UDP: ODOMETRY period jitter at the client p50 {c50:.3f} ms p99 {c99:.3f} ms; "
          f"SITL frame period jitter p50 {s50:.3f} ms p99 {s99:.3f} ms")
    try:
        jf = [realtime_jitter(args.seconds, fifo=True) for _ in range(args.reps)]
        f50, f99, fs50, fs99 = (med(j[k] for j in jf) for k in range(4))
        print(f"  with SCHED_FIFO (SITL 20, client 10): client p50 {f50:.3f} ms p99 {f99:.3f} ms; "
              f"SITL p50 {fs50:.3f} ms p99 {fs99:.3f} ms")
    except PermissionError:
        f99 = fs99 = float("nan")
        print("  SCHED_FIFO refused here: no figure with real-time priority")
    print(f"sitl_speed vehicles={n} inprocess_x={world:.1f} inprocess_pilots_x={with_pilot:.1f} "
          f"inprocess_cpu_x={world_cpu:.1f} inprocess_pilots_cpu_x={pilot_cpu:.1f} "
          f"fly_nmpc_x={fly_x:.1f} interpreted_x={base:.1f} "
          f"udp_lockstep_x={udp:.1f} udp_client_cpu_s_per_s={ccpu:.3f} udp_sitl_cpu_s_per_s={scpu:.3f} "
          f"udp_served_here_x={here:.1f} udp_served_here_cpu_s_per_s={here_cpu:.3f} "
          f"rt_client_jitter_p50_ms={c50:.3f} rt_client_jitter_p99_ms={c99:.3f} "
          f"rt_sitl_jitter_p99_ms={s99:.3f} rt_fifo_client_jitter_p99_ms={f99:.3f} "
          f"rt_fifo_sitl_jitter_p99_ms={fs99:.3f} "
          f"load1={os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main()
