import json
import shutil

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner
from ulog_fixture import write_ulog

from ndp_cli import tables
from ndp_cli.cli import app
from ndp_cli.errors import InputDataError
from ndp_cli.logs.canonical import CanonicalOptions, build_flight_table, clean_mask
from ndp_cli.logs.ingest import IngestOptions, ingest, read_flight_table
from ndp_cli.logs.mavros_writer import write_mavros_log
from ndp_cli.logs.streams import BatteryStream, EscStream, ImuStream, OdometryStream, VehicleStreams
from ndp_cli.model.frames import (
    enu_to_ned,
    flu_to_frd,
    quat_enu_flu_to_ned_frd,
    quat_from_euler,
    quat_rotate,
)


def flight_streams(ns: str, t0: float = 2.0, n: int = 400, phase: float = 0.0) -> VehicleStreams:
    """Smooth flight at 100 Hz: circle, yawing, with tilts; integer-microsecond stamps."""
    t = t0 + 0.01 * np.arange(n)
    p = np.stack([np.sin(0.8 * t + phase), np.cos(0.8 * t), 1.0 + 0.2 * np.sin(0.5 * t)], axis=1)
    q = quat_from_euler(0.1 * np.sin(t), 0.1 * np.cos(1.3 * t), 0.4 * t + phase)
    v_W = np.stack([0.8 * np.cos(0.8 * t + phase), -0.8 * np.sin(0.8 * t), 0.1 * np.cos(0.5 * t)], axis=1)
    from ndp_cli.model.frames import quat_conjugate

    v_B = quat_rotate(quat_conjugate(q), v_W)
    w = np.stack([0.1 * np.cos(t), -0.13 * np.sin(1.3 * t), 0.4 + 0 * t], axis=1)
    rpm = np.round(11000 + 500 * np.sin(np.outer(t, [1, 2, 3, 4]))).astype(np.int64)
    f = np.stack([0.1 * np.sin(t), 0.2 * np.cos(t), 9.81 + 0.1 * np.sin(2 * t)], axis=1)
    return VehicleStreams(
        ns,
        OdometryStream(t, p, q, v_B, w),
        esc=EscStream(t, rpm),
        imu=ImuStream(t, q, w, f),
        battery=BatteryStream(t, 15.0 + 0.001 * np.arange(n)),
    )


def write_csv(path, streams):
    """NED / FRD, mm, ms, deg/s, rpm and g: exercises every conversion of the column map."""
    frames = []
    for vs in streams:
        o = vs.odometry
        q = quat_enu_flu_to_ned_frd(o.q_WB)
        p = enu_to_ned(o.position_W_m) * 1000.0
        v = enu_to_ned(quat_rotate(o.q_WB, o.velocity_B_mps))
        w = np.degrees(flu_to_frd(o.omega_B_radps))
        a = flu_to_frd(vs.imu.specific_force_B_mps2) / 9.80665
        frame = pd.DataFrame(
            {"time_ms": o.t_s * 1000.0, "id": vs.ns, "n": p[:, 0], "e": p[:, 1], "d": p[:, 2]}
            | {f"v{c}": v[:, i] for i, c in enumerate("ned")}
            | {f"q{i}": q[:, i] for i in range(4)}
            | {f"w{i}": w[:, i] for i in range(3)}
            | {f"m{i}": vs.esc.rpm[:, i] for i in range(4)}
            | {f"a{i}": a[:, i] for i in range(3)}
            | {"vbat_mv": vs.battery.voltage_v * 1000.0}
        )
        frames.append(frame)
    pd.concat(frames).to_csv(path, index=False)
    return path


CSV_MAP = """
[time]
column = "time_ms"
unit = "ms"
[vehicle]
column = "id"
[fields]
px_m = { column = "n", unit = "mm", frame = "ned" }
py_m = { column = "e", unit = "mm", frame = "ned" }
pz_m = { column = "d", unit = "mm", frame = "ned" }
vx_mps = { column = "vn", unit = "m/s", frame = "ned" }
vy_mps = { column = "ve", unit = "m/s", frame = "ned" }
vz_mps = { column = "vd", unit = "m/s", frame = "ned" }
qw = { column = "q0", frame = "ned_frd" }
qx = { column = "q1", frame = "ned_frd" }
qy = { column = "q2", frame = "ned_frd" }
qz = { column = "q3", frame = "ned_frd" }
wx_radps = { column = "w0", unit = "deg/s", frame = "frd" }
wy_radps = { column = "w1", unit = "deg/s", frame = "frd" }
wz_radps = { column = "w2", unit = "deg/s", frame = "frd" }
rotor1_krpm = { column = "m0", unit = "rpm" }
rotor2_krpm = { column = "m1", unit = "rpm" }
rotor3_krpm = { column = "m2", unit = "rpm" }
rotor4_krpm = { column = "m3", unit = "rpm" }
ax_mps2 = { column = "a0", unit = "g", frame = "frd" }
ay_mps2 = { column = "a1", unit = "g", frame = "frd" }
az_mps2 = { column = "a2", unit = "g", frame = "frd" }
vbat_v = { column = "vbat_mv", unit = "mV" }
"""


def _write_map(path, text=CSV_MAP):
    path.write_text(text)
    return path


@pytest.fixture()
def two_vehicles():
    return [flight_streams("uav0"), flight_streams("uav1", t0=2.05, phase=1.0)]


def test_all_formats_ingest_to_the_same_table(tmp_path, two_vehicles):
    """ROS1 bag, ROS2 MCAP and sqlite bags, bare MCAP, PX4 ULog and CSV give one canonical table."""
    logs = {
        "bag": [write_mavros_log(tmp_path / "f.bag", two_vehicles, "bag")],
        "mcap_folder": [write_mavros_log(tmp_path / "mcapbag", two_vehicles, "mcap")],
        "db3_folder": [write_mavros_log(tmp_path / "db3bag", two_vehicles, "db3")],
        "bare_mcap": [write_mavros_log(tmp_path / "f.mcap", two_vehicles, "mcap")],
        "ulog": [write_ulog(tmp_path / f"{vs.ns}.ulg", vs) for vs in two_vehicles],
        "csv": [write_csv(tmp_path / "f.csv", two_vehicles)],
    }
    # content detection, not the extension: a bag and an MCAP under misleading names
    shutil.copy(tmp_path / "f.bag", tmp_path / "renamed.log")
    logs["bag_renamed"] = [tmp_path / "renamed.log"]
    shutil.copy(tmp_path / "f.mcap", tmp_path / "renamed.dat")
    logs["mcap_renamed"] = [tmp_path / "renamed.dat"]
    csv_map = _write_map(tmp_path / "map.toml")
    result = {
        name: ingest(paths, tmp_path / f"out_{name}", IngestOptions(csv_map=csv_map)).flight.table
        for name, paths in logs.items()
    }
    ref = result["bag"]
    assert list(ref.columns) == list(
        tables.FLIGHT_REQUIRED + tables.ROTOR_SPEED + tables.SPECIFIC_FORCE + tables.BATTERY
    )
    assert sorted(ref.vehicle.unique()) == ["uav0", "uav1"]
    assert ref.t_s.min() == pytest.approx(2.05) and ref.t_s.max() == pytest.approx(2.0 + 3.99)
    for name, table in result.items():
        assert list(table.columns) == list(ref.columns), name
        assert len(table) == len(ref), name
        numeric = [c for c in ref.columns if c != "vehicle"]
        np.testing.assert_allclose(table[numeric].to_numpy(), ref[numeric].to_numpy(), atol=2e-5, err_msg=name)
    # world velocity: the body twist rotated to ENU equals the true world velocity
    row = ref[ref.vehicle == "uav0"].iloc[100]
    t = row.t_s
    assert row.vx_mps == pytest.approx(0.8 * np.cos(0.8 * t), abs=1e-3)
    assert row.vy_mps == pytest.approx(-0.8 * np.sin(0.8 * t), abs=1e-3)
    assert row.rotor1_krpm == pytest.approx(round(11000 + 500 * np.sin(t)) / 1000, abs=0.01)


def test_manifest_and_cli(tmp_path, two_vehicles):
    log = write_mavros_log(tmp_path / "f.bag", two_vehicles, "bag")
    res = CliRunner().invoke(app, ["ingest", str(log), "--out", str(tmp_path / "out")])
    assert res.exit_code == 0, res.output
    table, m = read_flight_table(tmp_path / "out")
    assert len(table) == 2 * 395
    assert m["inputs"][0]["sha256"] and m["sources"][0]["format"] == "ros1-bag"
    used = {u["topic"] for u in m["sources"][0]["topics_used"]}
    assert "/uav1/mavros/local_position/odom" in used and "/uav0/mavros/esc_status" in used
    rates = {(s["vehicle"], s["stream"]): s["rate_hz"] for s in m["streams"]}
    assert rates[("uav0", "odometry")] == pytest.approx(100.0, rel=1e-6)
    assert m["vehicle_file"]["note"].startswith("default vehicle")
    assert m["time_range_s"] == pytest.approx([2.05, 5.99])
    json.dumps(m)


def test_gap_splits_segments_and_slerp(tmp_path):
    vs = flight_streams("uav0")
    keep = np.ones(400, bool)
    keep[200:205] = False  # 60 ms gap > 3 periods
    keep[300] = False  # 20 ms gap: interpolated
    o = vs.odometry
    vs = VehicleStreams(
        "uav0",
        OdometryStream(o.t_s[keep], o.position_W_m[keep], o.q_WB[keep], o.velocity_B_mps[keep], o.omega_B_radps[keep]),
    )
    ft = build_flight_table([vs])
    table = ft.table
    assert ft.segments["uav0"] == 2
    assert not np.any((table.t_s > 3.995) & (table.t_s < 4.045))
    row = table[np.isclose(table.t_s, 5.0)].iloc[0]
    # slerp midpoint equals the true attitude (smooth rotation) to second order
    q_true = quat_from_euler(0.1 * np.sin(5.0), 0.1 * np.cos(6.5), 2.0)
    assert abs(np.dot(row[list(tables.QUATERNION)].to_numpy(float), q_true)) == pytest.approx(1.0, abs=1e-6)
    assert "rotor1_krpm" not in table.columns  # no ESC stream: column absent


def test_clean_mask_counts_reasons():
    t = np.array([0.0, 0.01, 0.01, 0.02, 0.015, np.nan, 0.03, 0.04])
    x = np.array([[0.0], [1], [1], [2], [3], [4], [np.inf], [5]])
    keep, dropped = clean_mask(t, [x])
    assert keep.tolist() == [True, True, False, True, False, False, False, True]
    assert dropped == {"nan_or_inf": 2, "duplicate": 1, "out_of_order": 1}


def test_duplicate_nonmonotonic_and_nan_stamps_are_dropped_and_counted(tmp_path):
    vs = flight_streams("uav0")
    o = vs.odometry
    t = o.t_s.copy()
    t[50] = t[49]  # duplicate
    t[120] = t[100]  # out of order
    p = o.position_W_m.copy()
    p[200, 1] = np.nan
    bad = VehicleStreams(
        "uav0",
        OdometryStream(t, p, o.q_WB, o.velocity_B_mps, o.omega_B_radps),
        esc=vs.esc,
        imu=vs.imu,
        battery=vs.battery,
    )
    # a CSV's rows are sorted by time (counted in a note): the out-of-order row becomes a duplicate of t[100]
    log = write_csv(tmp_path / "f.csv", [bad, flight_streams("uav1")])
    res = ingest([log], tmp_path / "out", IngestOptions(csv_map=_write_map(tmp_path / "map.toml")))
    odo = [s for s in res.flight.streams if s.vehicle == "uav0" and s.stream == "odometry"][0]
    assert odo.dropped == {"nan_or_inf": 1, "duplicate": 2, "out_of_order": 0, "invalid_quaternion": 0}
    assert res.manifest["dropped_total"]["duplicate"] == 8  # the CSV time column serves all 4 streams
    assert res.manifest["sources"][0]["notes"] == ["vehicle 'uav0': 1 of 400 rows out of time order, sorted by time"]
    assert np.all(np.isfinite(res.flight.table[list(tables.POSITION)].to_numpy()))


def test_clock_refinement_recovers_offset():
    a = flight_streams("uav0", n=1500)
    b = flight_streams("uav1", n=1500)
    shift = 0.137
    o = b.odometry
    b = VehicleStreams("uav1", OdometryStream(o.t_s + shift, o.position_W_m, o.q_WB, o.velocity_B_mps, o.omega_B_radps))
    ft = build_flight_table([a, b], CanonicalOptions(refine_clock=True))
    assert ft.clock_offsets_s["uav1"] == pytest.approx(-shift, abs=0.003)
    assert ft.clock_offsets_s["uav0"] == 0.0


def test_topic_override(tmp_path, two_vehicles):
    from ndp_cli.logs.topics import TopicLayout

    layout = TopicLayout({**TopicLayout().suffixes, "odometry": "mavros/odometry/in"})
    from ndp_cli.logs.mavros_writer import encode_streams

    assert encode_streams(two_vehicles, 2, layout)[0][0] == "/uav0/mavros/odometry/in"
    log = write_mavros_log(tmp_path / "f.bag", two_vehicles, "bag")
    topics = tmp_path / "topics.toml"
    topics.write_text('[topics]\nodometry = "mavros/odometry/in"\n')
    with pytest.raises(InputDataError, match="topics present: .*/uav0/mavros/local_position/odom"):
        ingest([log], tmp_path / "out", IngestOptions(topics_file=topics))
    topics.write_text('[topics]\nodom = "x"\n')
    with pytest.raises(InputDataError, match="unknown stream 'odom'"):
        ingest([log], tmp_path / "out", IngestOptions(topics_file=topics))


def test_fallback_deserialization_for_other_layouts(tmp_path):
    """Messages whose frame ids differ in length from the topic's first take the full deserializer."""
    from rosbags.rosbag2 import Writer

    from ndp_cli.logs.mavros_writer import _template
    from ndp_cli.logs.rosbag_reader import read_rosbag
    from ndp_cli.logs.typestore import mavros_typestore

    store = mavros_typestore(2)
    with Writer(tmp_path / "bag", version=9) as w:
        conn = w.add_connection("/uav0/mavros/local_position/odom", "nav_msgs/msg/Odometry", typestore=store)
        for k in range(20):
            m = _template(store, "nav_msgs/msg/Odometry", child_frame_id="base_link")
            m.header.frame_id = "map" if k % 3 else "odom_ned"
            m.header.stamp.sec, m.header.stamp.nanosec = 1, k * 10_000_000
            m.pose.pose.position.x = float(k)
            m.pose.pose.orientation.w = 1.0
            w.write(conn, 10**9 + k * 10**7, store.serialize_cdr(m, "nav_msgs/msg/Odometry"))
    src = read_rosbag(tmp_path / "bag", "ros2-bag")
    assert src.streams[0].odometry.position_W_m[:, 0].tolist() == [float(k) for k in range(20)]
    assert "7 messages decoded by full deserialization" in src.notes[0]


# --- bad input -------------------------------------------------------------------------------


def test_truncated_and_corrupt_logs(tmp_path, two_vehicles):
    log = write_mavros_log(tmp_path / "f.bag", two_vehicles, "bag")
    data = log.read_bytes()
    (tmp_path / "trunc.bag").write_bytes(data[: len(data) // 2])
    mc = write_mavros_log(tmp_path / "f.mcap", two_vehicles, "mcap").read_bytes()
    (tmp_path / "trunc.mcap").write_bytes(mc[: len(mc) // 3])
    (tmp_path / "junk.bag").write_bytes(b"\x00\x01garbage" * 100)
    out = tmp_path / "out"
    ingest([log], out)
    before = (out / "flight.parquet").read_bytes()
    for name, match in (
        ("trunc.bag", "cannot read log"),
        ("trunc.mcap", "cannot read log"),
        ("junk.bag", "unrecognized"),
    ):
        with pytest.raises(InputDataError, match=match) as err:
            ingest([tmp_path / name], out)
        assert name in str(err.value) and "\n" not in str(err.value)
    assert (out / "flight.parquet").read_bytes() == before  # nothing replaced
    res = CliRunner().invoke(app, ["ingest", str(tmp_path / "trunc.bag"), "--out", str(out)])
    assert res.exit_code == 2 and res.output.startswith("ERROR: ") and "trunc.bag" in res.output


def test_missing_odometry_topic_lists_topics(tmp_path):
    vs = flight_streams("uav0")
    log = write_mavros_log(tmp_path / "f.bag", [vs], "bag")
    from ndp_cli.logs.topics import load_topic_layout

    (tmp_path / "t.toml").write_text('[topics]\nodometry = "mavros/global_position/odom"\n')
    with pytest.raises(InputDataError) as err:
        ingest([log], tmp_path / "out", IngestOptions(topics_file=tmp_path / "t.toml"))
    msg = str(err.value)
    assert "no odometry topic" in msg and "/uav0/mavros/esc_status" in msg and "/uav0/mavros/imu/data" in msg
    assert load_topic_layout(None).topic("uav3", "esc") == "/uav3/mavros/esc_status"


def test_no_esc_data_still_ingests(tmp_path):
    a, b = flight_streams("uav0"), flight_streams("uav1")
    a = VehicleStreams("uav0", a.odometry)
    b = VehicleStreams("uav1", b.odometry, imu=b.imu)
    res = ingest([write_mavros_log(tmp_path / "f.bag", [a, b], "bag")], tmp_path / "out")
    assert "rotor1_krpm" not in res.flight.table.columns
    assert res.manifest["vehicles"]["uav0"]["streams"] == ["odometry"]


def test_vehicles_that_never_overlap(tmp_path):
    a, b = flight_streams("uav0", t0=2.0), flight_streams("uav1", t0=20.0)
    log = write_mavros_log(tmp_path / "f.bag", [a, b], "bag")
    with pytest.raises(InputDataError, match=r"never overlap in time: uav0 \[2.000, 5.990\] s, uav1 \[20.000"):
        ingest([log], tmp_path / "out")
    assert not (tmp_path / "out").exists()


def test_csv_map_errors(tmp_path, two_vehicles):
    csv = write_csv(tmp_path / "f.csv", two_vehicles)
    bad_column = _write_map(tmp_path / "m1.toml", CSV_MAP.replace('column = "e",', 'column = "east",'))
    with pytest.raises(
        InputDataError, match=r"columns \['east'\] named in .* not in the CSV; columns present: \['time_ms'"
    ):
        ingest([csv], tmp_path / "out", IngestOptions(csv_map=bad_column))
    bad_unit = _write_map(
        tmp_path / "m2.toml",
        CSV_MAP.replace('unit = "mm", frame = "ned" }\npy_m', 'unit = "furlong", frame = "ned" }\npy_m'),
    )
    with pytest.raises(InputDataError, match=r"unit 'furlong' not known for px_m; expected one of \['m', 'cm', 'mm'\]"):
        ingest([csv], tmp_path / "out", IngestOptions(csv_map=bad_unit))
    bad_time = _write_map(tmp_path / "m3.toml", CSV_MAP.replace('unit = "ms"', 'unit = "fortnight"'))
    with pytest.raises(InputDataError, match="time.unit"):
        ingest([csv], tmp_path / "out", IngestOptions(csv_map=bad_time))
    bad_field = _write_map(tmp_path / "m4.toml", CSV_MAP + 'speed = { column = "ve" }\n')
    with pytest.raises(InputDataError, match="unknown field 'speed'"):
        ingest([csv], tmp_path / "out", IngestOptions(csv_map=bad_field))
    with pytest.raises(InputDataError, match="needs a column map"):
        ingest([csv], tmp_path / "out")
