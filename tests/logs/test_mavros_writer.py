import numpy as np
import pytest

from ndp_cli.errors import InputDataError
from ndp_cli.logs.layout import message_layout
from ndp_cli.logs.mavros_writer import write_mavros_log
from ndp_cli.logs.streams import (
    AttitudeSetpointStream,
    BatteryStream,
    EscStream,
    ImuStream,
    OdometryStream,
    VehicleStreams,
)
from ndp_cli.logs.typestore import mavros_typestore


def _random_streams(ns: str, n: int = 50, seed: int = 0) -> VehicleStreams:
    rng = np.random.default_rng(seed)
    t = 2.0 + 0.01 * np.arange(n)
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    return VehicleStreams(
        ns,
        OdometryStream(t, rng.normal(size=(n, 3)), q, rng.normal(size=(n, 3)), rng.normal(size=(n, 3))),
        esc=EscStream(t + 0.003, rng.integers(2600, 24000, size=(n, 4))),
        imu=ImuStream(t + 0.001, q, rng.normal(size=(n, 3)), rng.normal(size=(n, 3))),
        setpoint=AttitudeSetpointStream(t + 0.002, rng.normal(size=(n, 3)), rng.uniform(size=n)),
        battery=BatteryStream(t[::10], rng.uniform(14.0, 16.8, size=len(t[::10]))),
    )


def _read_all(path, ros_version):
    from rosbags.highlevel import AnyReader

    out = {}
    with AnyReader([path], default_typestore=mavros_typestore(ros_version)) as reader:
        for conn, t_ns, raw in reader.messages():
            out.setdefault(conn.topic, []).append((t_ns, reader.deserialize(raw, conn.msgtype)))
    return out


@pytest.mark.parametrize(
    "fmt,name,ros", [("mcap", "log", 2), ("mcap", "log.mcap", 2), ("db3", "log", 2), ("bag", "log.bag", 1)]
)
def test_round_trip_through_rosbags(tmp_path, fmt, name, ros):
    streams = [_random_streams("uav0", seed=1), _random_streams("uav1", seed=2)]
    path = write_mavros_log(tmp_path / name, streams, fmt)
    assert path == tmp_path / name and path.exists()
    assert [p.name for p in tmp_path.iterdir()] == [name]  # nothing left beside it
    msgs = _read_all(path, ros)
    assert sorted(msgs) == sorted(
        f"/{ns}/mavros/{s}"
        for ns in ("uav0", "uav1")
        for s in ("local_position/odom", "esc_status", "imu/data", "setpoint_raw/attitude", "battery")
    )
    vs = streams[1]
    odom = msgs["/uav1/mavros/local_position/odom"]
    assert len(odom) == 50
    t_ns, m = odom[7]
    assert t_ns == round(vs.odometry.t_s[7] * 1e9)
    assert m.header.stamp.sec * 10**9 + m.header.stamp.nanosec == t_ns
    assert (m.header.frame_id, m.child_frame_id) == ("map", "base_link")
    p = m.pose.pose.position
    assert [p.x, p.y, p.z] == list(vs.odometry.position_W_m[7])
    o = m.pose.pose.orientation
    assert [o.w, o.x, o.y, o.z] == list(vs.odometry.q_WB[7])
    lin = m.twist.twist.linear
    assert [lin.x, lin.y, lin.z] == list(vs.odometry.velocity_B_mps[7])
    esc = msgs["/uav1/mavros/esc_status"][3][1]
    assert [item.rpm for item in esc.esc_status] == list(vs.esc.rpm[3])
    sp = msgs["/uav1/mavros/setpoint_raw/attitude"][4][1]
    assert sp.type_mask == 128
    assert sp.body_rate.y == vs.setpoint.body_rate_B_radps[4, 1]
    assert sp.thrust == pytest.approx(vs.setpoint.thrust_normalized[4], rel=1e-6)
    imu = msgs["/uav1/mavros/imu/data"][5][1]
    assert imu.linear_acceleration.z == vs.imu.specific_force_B_mps2[5, 2]
    bat = msgs["/uav1/mavros/battery"][2][1]
    assert bat.voltage == pytest.approx(vs.battery.voltage_v[2], rel=1e-6)
    # receive times are in order across topics
    all_t = []
    from rosbags.highlevel import AnyReader

    with AnyReader([path], default_typestore=mavros_typestore(ros)) as reader:
        all_t = [t for _, t, _ in reader.messages()]
    assert all_t == sorted(all_t)


def test_overwrite_is_atomic_and_bad_input_keeps_old_file(tmp_path):
    path = write_mavros_log(tmp_path / "a.bag", [_random_streams("uav0")], "bag")
    before = path.read_bytes()
    bad = _random_streams("uav0")
    bad = VehicleStreams("uav0", bad.odometry, esc=EscStream(bad.esc.t_s, bad.esc.rpm[:, :3]))
    with pytest.raises(InputDataError, match="ESC rpm"):
        write_mavros_log(path, [bad], "bag")
    assert path.read_bytes() == before
    with pytest.raises(InputDataError, match="unknown log format"):
        write_mavros_log(tmp_path / "x", [bad], "rosbag3")
    with pytest.raises(InputDataError, match="unique"):
        write_mavros_log(tmp_path / "y.bag", [_random_streams("uav0"), _random_streams("uav0")], "bag")
    write_mavros_log(path, [_random_streams("uav0", seed=5)], "bag")
    assert path.read_bytes() != before


@pytest.mark.parametrize("ros", [1, 2])
def test_layout_offsets_agree_with_rosbags_serializer(ros):
    store = mavros_typestore(ros)
    cdr = ros == 2
    Odometry = store.types["nav_msgs/msg/Odometry"]
    msg = store.deserialize_cdr if cdr else store.deserialize_ros1
    ser = store.serialize_cdr if cdr else store.serialize_ros1
    for frame in ("", "m", "map", "odom_frame"):
        from ndp_cli.logs.mavros_writer import _template

        m = _template(store, "nav_msgs/msg/Odometry", child_frame_id="base_link" + frame)
        m.header.frame_id = frame
        m.pose.pose.position.y = 1.25
        m.twist.twist.angular.z = -3.5
        raw = bytes(ser(m, "nav_msgs/msg/Odometry"))
        layout = message_layout(store.fielddefs, "nav_msgs/msg/Odometry", raw, cdr)
        for name, want in (("pose.pose.position.y", 1.25), ("twist.twist.angular.z", -3.5)):
            off, dtype = layout.fields[name]
            assert np.frombuffer(raw, dtype=dtype, count=1, offset=off)[0] == want
        assert msg(raw, "nav_msgs/msg/Odometry").pose.pose.position.y == 1.25
    assert Odometry is not None
