"""ndp fly against a real PX4 (PX4 SITL with SIH, in real time): arming and spin-up, frames, the flight record,
PX4's own position controller, refusals in PX4's words, two instances in one process and over the bus.

Short flights (about 20 s each, PX4 runs in real time); every instance is stopped and its ports freed.
"""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from benchmarks.scripted.px4_sih import ground_truth
from ndp_cli.cli import app

pytestmark = pytest.mark.px4
REPO = Path(__file__).resolve().parents[2]
VEHICLE = REPO / "datasets" / "vehicles" / "px4_sih.toml"
NDP = [sys.executable, "-c", "from ndp_cli.cli import app; app(prog_name='ndp')"]
runner = CliRunner()

ONE = """
name = "px4_short"
rounds = 1
control_rate_hz = 50.0
takeoff_s = 2.0
settle_s = 1.0
leg_s = 2.0
descent_s = 2.0

[frames]
mode = "arming"

[[vehicles]]
name = "uav0"
start_m = [0.0, 0.0, 0.0]
waypoints_m = [[0.0, 0.0, 1.0], [0.8, 0.0, 1.3], [0.0, 0.0, 1.0]]
"""
TWO = ONE + """
[[vehicles]]
name = "uav1"
start_m = [0.0, 1.0, 0.0]
waypoints_m = [[0.0, 1.0, 1.0], [0.8, 1.0, 1.3], [0.0, 1.0, 1.0]]
"""


def _plan(tmp_path, text, name="plan.toml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def _fly(plan, urls, out, *extra):
    args = ["fly", str(plan), *[a for u in urls for a in ("--connect", u)], "--arm", "--yes", "--vehicle",
            str(VEHICLE), "--out", str(out), *extra]
    return runner.invoke(app, args)


def _metrics(run: Path) -> dict:
    return json.loads((run / "rounds" / "round_01" / "metrics.json").read_text())


def _events(rm: dict, vehicle: str) -> dict[str, str]:
    return {e["event"]: e["reason"] for e in rm["events"] if e["vehicle"] == vehicle}


def test_one_vehicle_flies_px4_from_where_it_stands_and_records_at_px4s_rates(px4, tmp_path):
    from ndp_cli.logs.ingest import read_log
    from ndp_cli.model.vehicle import load_vehicle

    inst = px4()
    run = tmp_path / "run"
    res = _fly(_plan(tmp_path, ONE), [inst.url], run, "--controller", "nmpc")
    assert res.exit_code == 0, res.output
    rm = _metrics(run)
    assert rm["status"] == "complete", rm["failure"]
    ev = _events(rm, "uav0")
    # on the ground PX4 says "in air" once the throttle is up: the spin-up judges by the estimate's own noise
    assert "spin-up_lifted_off" not in ev and "rose" in ev["spun_up"] and "airborne" in ev
    frame = rm["vehicles"]["uav0"]["frame"]  # EKF2 puts the resting vehicle decimetres from its origin
    assert 0.0 < np.linalg.norm(frame["shift_m"]) < 1.5 and frame["origin_m"] == frame["shift_m"]
    v = rm["vehicles"]["uav0"]
    assert v["metrics"]["all.xyz_m"] < 0.3 and v["deadlines_missed_all_steps"] <= 0.05 * v["steps_flown"]
    assert v["command_latency_us"]["median_us"] < 5000
    # the record: each stream at PX4's own rate and stamps, the outputs as rc/out, the commands as sent
    vehicle = load_vehicle(VEHICLE)
    src = read_log(run / "rounds" / "round_01" / "log.mcap", vehicle=vehicle)
    vs = src.streams[0]
    dt = np.diff(vs.odometry.t_s)
    assert np.median(dt) == pytest.approx(0.01, abs=0.002) and dt.max() < 0.1  # ODOMETRY at 100 Hz, no gaps
    assert np.median(np.diff(vs.setpoint.t_s)) == pytest.approx(0.02, abs=0.003)  # every 50 Hz command
    assert vs.servo is not None and np.median(np.diff(vs.servo.t_s)) == pytest.approx(0.01, abs=0.003)
    assert vs.thrust is not None and "rc/out" in vs.thrust.source
    # PX4's ULog of the same flight: on the same clock, the same positions less the frame's origin
    (ulog,) = inst.ulogs()
    truth = ground_truth(ulog)
    # in the air by SIH's truth: EKF2's height climbs by decimetres while the rotors still push on the ground
    up = np.interp(vs.thrust.t_s, truth["t_s"], truth["position_W_m"][:, 2]) > 0.5
    hover = np.median(vs.thrust.thrust_n.sum(axis=1)[up])
    assert hover == pytest.approx(vehicle.weight_n, rel=0.15)  # SIH's 4 x 5 N x command holds 1 kg
    t = vs.odometry.t_s
    inside = (t > truth["t_s"][0] + 1) & (t < truth["t_s"][-1] - 1)
    assert inside.sum() > 1000
    est = np.stack([np.interp(t[inside], truth["t_s"], truth["estimate_W_m"][:, k]) for k in range(3)], axis=1)
    offset = vs.odometry.position_W_m[inside] - est
    assert offset.mean(axis=0) == pytest.approx(frame["origin_m"], abs=0.05) and offset.std(axis=0).max() < 0.05


def test_px4s_own_position_controller_is_a_reference_row(px4, tmp_path):
    inst = px4()
    plan = _plan(tmp_path, ONE)
    res = _fly(plan, [inst.url], tmp_path / "pos", "--controller", "px4-position")
    assert res.exit_code == 0, res.output
    rm = _metrics(tmp_path / "pos")
    assert rm["status"] == "complete", rm["failure"]
    m = rm["vehicles"]["uav0"]["metrics"]
    assert 0.0 < m["all.xyz_m"] < 0.5 and 0.0 < m["all.z_m"] < 0.3
    manifest = json.loads((tmp_path / "pos" / "manifest.json").read_text())
    assert manifest["controller"] == "px4-position" and manifest["mode"] == "connect"
    # the built-in SITL takes no position targets: refused before anything flies
    res = runner.invoke(app, ["fly", str(plan), "--sitl", "--lockstep", "--controller", "px4-position", "--out",
                              str(tmp_path / "sitl")])
    assert res.exit_code == 2 and "needs a PX4 over MAVLink" in res.output and not (tmp_path / "sitl").exists()


def test_a_refusal_is_reported_in_px4s_own_words(px4):
    from ndp_cli.link.client import LinkError, Px4Client

    inst = px4()
    inst.set_param("NAV_DLL_ACT", 2)  # a ground-station link required: none is connected, PX4 refuses to arm
    client = Px4Client(inst.url, target_system=None)
    try:
        client.connect(20)
        for _ in range(30):  # its health checks catch up with the parameter
            client.poll(0.1)
        with pytest.raises(LinkError) as exc:
            client.arm()
        msg = str(exc.value)
        assert "arming refused by system" in msg and "autopilot: Arming denied" in msg
        assert not client.state.armed
    finally:
        if client.state.armed:
            client.disarm(force=True)
        client.close()


def test_two_px4_instances_fly_one_plan_from_one_process(px4, tmp_path):
    a, b = px4(), px4()
    run = tmp_path / "two"
    res = _fly(_plan(tmp_path, TWO), [a.url, b.url], run, "--controller", "nmpc")
    assert res.exit_code == 0, res.output
    rm = _metrics(run)
    assert rm["status"] == "complete", rm["failure"]
    for name in ("uav0", "uav1"):
        v = rm["vehicles"][name]
        assert v["metrics"]["all.xyz_m"] < 0.3
        assert np.linalg.norm(v["frame"]["shift_m"]) < 1.5  # each instance's own local frame, put on its start
    # both ULogs, one per instance: each vehicle flew its own pattern in its own frame
    assert len(a.ulogs()) == 1 and len(b.ulogs()) == 1


def test_two_fly_only_processes_over_the_bus(px4, tmp_path):
    from ndp_cli.link.ports import free_port_bases

    a, b = px4(), px4()
    plan = _plan(tmp_path, TWO)
    key = tmp_path / "bus.key"
    env = dict(os.environ, PYTHONPATH=str(REPO))
    made = subprocess.run(NDP + ["fly", "--new-bus-key", str(key)], cwd=REPO, env=env, capture_output=True,
                          text=True)
    assert made.returncode == 0, made.stderr
    base, _ = free_port_bases(2)
    procs = []
    try:
        for k, (name, inst) in enumerate((("uav0", a), ("uav1", b))):
            cmd = NDP + ["fly", str(plan), "--only", name, "--connect", inst.url, "--arm", "--yes", "--vehicle",
                         str(VEHICLE), "--controller", "nmpc", "--bus-bind", f"127.0.0.1:{base + k}", "--bus-peer",
                         f"127.0.0.1:{base + 1 - k}", "--bus-key", str(key), "--out", str(tmp_path / f"run_{name}")]
            procs.append(subprocess.Popen(cmd, cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                          text=True))
        outputs = [p.communicate(timeout=120)[0] for p in procs]
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.wait()
    for p, out in zip(procs, outputs, strict=True):
        assert p.returncode == 0, out
    for name in ("uav0", "uav1"):
        rm = _metrics(tmp_path / f"run_{name}")
        v = rm["vehicles"][name]
        assert rm["status"] == "complete" and v["metrics"]["all.xyz_m"] < 0.3
        assert v["peer_plans"]["degraded_steps"] <= 0.02 * v["peer_plans"]["steps"]  # the other's plan, fresh
        assert "start_missed" not in _events(rm, "*")


def test_diagnose_names_sihs_linear_drag_from_the_run_record_and_from_px4s_ulog(px4, tmp_path):
    """SIH's drag is -SIH_KDV v (1.0 N s/m, every world axis): the run's log.mcap and PX4's ULog of the same
    flight, each ingested and diagnosed, name it as linear_drag within 15 %, the nominal vehicle file lacking it."""
    inst = px4()
    run = tmp_path / "excite"
    res = _fly(REPO / "pipelines" / "px4_sih_excite.toml", [inst.url], run, "--controller", "nmpc")
    assert res.exit_code == 0, res.output
    (ulog,) = inst.ulogs()
    found = {}
    for name, log, extra in (("mcap", run / "rounds" / "round_01" / "log.mcap", []),
                             ("ulog", ulog, ["--vehicle-name", "uav0"])):
        flight, diag = tmp_path / f"{name}_flight", tmp_path / f"{name}_diag"
        res = runner.invoke(app, ["ingest", str(log), "--vehicle", str(VEHICLE), "--out", str(flight), *extra])
        assert res.exit_code == 0, res.output
        res = runner.invoke(app, ["diagnose", str(flight), "--vehicle", str(VEHICLE), "--out", str(diag)])
        assert res.exit_code == 0, res.output
        named = json.loads((diag / "diagnosis.json").read_text())["named"]
        drag = next(e for e in named if e["kind"] == "force")
        values = {drag["name"]: drag["parameters"], **{k: {p: {"value": v} for p, v in ps.items()}
                                                     for k, ps in drag["ambiguous_with"].items()}}
        assert "linear_drag" in values, named  # the one-coefficient form, as large along z
        found[name] = values["linear_drag"]["d_nspm"]["value"]
        assert found[name] == pytest.approx(1.0, rel=0.15), (name, found)
    assert found["mcap"] == pytest.approx(found["ulog"], rel=0.1)  # the same effect from either record
