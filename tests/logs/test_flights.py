"""Several flights of one vehicle, setpoints kept on the time base, and clock refinement that cannot
make an alignment worse."""

import numpy as np
import pytest
from test_ingest import CSV_MAP, flight_streams, write_csv
from typer.testing import CliRunner
from ulog_fixture import write_ulog

from ndp_cli import tables
from ndp_cli.cli import app
from ndp_cli.errors import InputDataError
from ndp_cli.logs.canonical import CanonicalOptions, build_flight_table
from ndp_cli.logs.flights import load_flights
from ndp_cli.logs.ingest import IngestOptions, ingest
from ndp_cli.logs.mavros_writer import write_mavros_log
from ndp_cli.logs.streams import AttitudeSetpointStream, OdometryStream, VehicleStreams
from ndp_cli.model.frames import quat_conjugate, quat_from_euler, quat_rotate

runner = CliRunner()


def test_the_same_vehicle_in_three_logs_is_three_flights(tmp_path):
    """Was refused: "vehicle 'uav1' is also in ...". Each CSV's clock starts at zero."""
    csv_map = tmp_path / "map.toml"
    csv_map.write_text(CSV_MAP.replace('column = "id"', 'name = "cf1"'))
    logs = [write_csv(tmp_path / f"flight{k}.csv", [flight_streams("x", t0=0.0, n=300 + 50 * k, phase=k)])
            for k in range(3)]
    res = ingest(logs, tmp_path / "out", IngestOptions(csv_map=csv_map))
    table = res.flight.table
    assert table.columns[0] == tables.FLIGHT and sorted(table.flight.unique()) == [0, 1, 2]
    assert [int((table.flight == k).sum()) for k in range(3)] == [300, 350, 400]
    assert list(table.vehicle.unique()) == ["cf1"]
    m = res.manifest
    assert [f["sources"] for f in m["flights"]] == [[str(p)] for p in logs]
    assert m["vehicles"]["cf1"]["flights"] == [0, 1, 2]
    # each flight on its own time base: every flight starts at its own first stamp, never interpolated across
    for k in range(3):
        t = table[table.flight == k].t_s.to_numpy()
        assert t[0] == pytest.approx(0.0) and np.allclose(np.diff(t), 0.01)
    data = load_flights([tmp_path / "out"])
    assert data.n_flights == 3 and data.flights[2]["sources"] == [str(logs[2])]


def test_flights_of_several_vehicles_group_by_time_overlap(tmp_path):
    """One ULog per vehicle per flight: the logs that overlap in time make one flight."""
    logs = []
    for k, t0 in enumerate((100.0, 400.0)):
        for ns in ("uav0", "uav1"):
            vs = flight_streams(ns, t0=t0 + (0.05 if ns == "uav1" else 0.0), phase=k)
            logs.append(write_ulog(tmp_path / f"{ns}_f{k}.ulg", vs))
    res = ingest(logs, tmp_path / "out")
    assert [f["vehicles"] for f in res.manifest["flights"]] == [["uav0_f0", "uav1_f0"], ["uav0_f1", "uav1_f1"]]
    assert len(res.flights) == 2 and res.flights[1].t_start_s == pytest.approx(400.05)
    from ndp_cli.logs.ingest import _rename, assign_flights, read_log

    # named alike (the same two vehicles in both flights), the overlap and the names decide the same way
    sources = [_rename(read_log(p), p.stem.split("_")[0]) for p in logs]
    assert assign_flights(sources) == [[0, 1], [2, 3]]
    assert assign_flights(sources, per_log=True) == [[0], [1], [2], [3]]
    # clocks that all start at zero: the same vehicle twice still makes a second flight
    zero = [_rename(read_log(write_ulog(tmp_path / f"z{k}.ulg", flight_streams("x", t0=0.0))), "uav0")
            for k in range(2)]
    assert assign_flights(zero) == [[0], [1]]


def test_vehicle_name_option_and_cli(tmp_path):
    logs = [write_ulog(tmp_path / f"log{k}.ulg", flight_streams("x", t0=10.0 * k)) for k in range(2)]
    res = runner.invoke(app, ["ingest", *map(str, logs), "--vehicle-name", "uav7", "--out", str(tmp_path / "o")])
    assert res.exit_code == 0, res.output
    assert "2 flight(s)" in res.output and "uav7: 800 rows" in res.output and "flights [0, 1]" in res.output
    bag = write_mavros_log(tmp_path / "two.bag", [flight_streams("a"), flight_streams("b")], "bag")
    with pytest.raises(InputDataError, match="--vehicle-name names the vehicle of a single-vehicle log"):
        ingest([bag], tmp_path / "o2", IngestOptions(vehicle_name="uav7"))


def test_setpoints_are_kept_on_the_same_time_base(tmp_path):
    """The commanded collective thrust and body rates (50 Hz) land on the 100 Hz grid, held between commands."""
    vs = flight_streams("uav0")
    t_sp = vs.odometry.t_s[::2] + 0.003
    rates = np.stack([np.sin(t_sp), np.cos(t_sp), 0.1 * t_sp], axis=1)
    thrust = 0.4 + 0.1 * np.sin(3 * t_sp)
    vs = VehicleStreams("uav0", vs.odometry, esc=vs.esc, setpoint=AttitudeSetpointStream(t_sp, rates, thrust))
    res = ingest([write_mavros_log(tmp_path / "f.bag", [vs], "bag")], tmp_path / "out")
    table = res.flight.table
    assert list(table.columns[-4:]) == list(tables.SETPOINT)
    for _, row in table.iloc[10:300:37].iterrows():
        k = int(np.searchsorted(t_sp, row.t_s + 1e-9) - 1)  # the last command sent before this sample
        assert row.cmd_thrust == pytest.approx(thrust[k], abs=1e-6)
        assert row.cmd_wx_radps == pytest.approx(rates[k, 0], abs=1e-6)
    assert "setpoint" in res.manifest["vehicles"]["uav0"]["streams"]


def _swap(ns: str, sign: float, clock_offset_s: float, n: int = 3000) -> VehicleStreams:
    """Two vehicles swapping places along x, back and forth: velocities opposite, speeds alike.
    The log's stamps run ``clock_offset_s`` ahead of the true time."""
    t = 0.01 * np.arange(n)
    s = 0.8 * t + 0.3 * np.sin(0.37 * t)  # an irregular pace, so the speed has structure
    x = sign * np.sin(s)
    vx = sign * np.cos(s) * (0.8 + 0.3 * 0.37 * np.cos(0.37 * t))
    p = np.stack([x, 0.2 * sign + 0 * t, 1.0 + 0 * t], axis=1)
    q = quat_from_euler(0 * t, 0 * t, 0 * t)
    v_W = np.stack([vx, 0 * t, 0 * t], axis=1)
    v_B = quat_rotate(quat_conjugate(q), v_W)
    return VehicleStreams(ns, OdometryStream(t + clock_offset_s, p, q, v_B, np.zeros((n, 3))))


def test_clock_refinement_on_a_swap_uses_speed_and_reports_the_correlation():
    """The velocities anti-correlate, so a velocity cue ran to its 0.5 s bound; the speed finds the offset."""
    offset = 0.12
    a, b = _swap("uav0", 1.0, 0.0), _swap("uav1", -1.0, offset)
    ft = build_flight_table([a, b], CanonicalOptions(refine_clock=True))
    assert ft.clock_offsets_s["uav1"] == pytest.approx(-offset, abs=0.005)
    c = ft.clock["uav1"]
    assert c["applied"] and c["correlation_after"] > c["correlation_before"]
    assert c["correlation_after"] > 0.99


def test_clock_refinement_refuses_a_shift_at_the_bound():
    a, b = _swap("uav0", 1.0, 0.0), _swap("uav1", -1.0, 0.9)  # off by more than the 0.5 s bound
    with pytest.raises(InputDataError, match="clock refinement of vehicle 'uav1': the best lag is at the bound"):
        build_flight_table([a, b], CanonicalOptions(refine_clock=True))


def test_clock_refinement_keeps_a_good_alignment():
    a, b = _swap("uav0", 1.0, 0.0), _swap("uav1", -1.0, 0.0)
    ft = build_flight_table([a, b], CanonicalOptions(refine_clock=True))
    assert abs(ft.clock_offsets_s["uav1"]) < 0.002
    assert ft.clock["uav1"]["correlation_after"] >= ft.clock["uav1"]["correlation_before"]
