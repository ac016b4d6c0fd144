import random
import socket
import time

import numpy as np

from ndp_cli.link import px4
from ndp_cli.link.client import lockstep_advance
from ndp_cli.link.dialect import mavlink
from ndp_cli.sim.scenario import Scenario

ACCEPTED = mavlink.MAV_RESULT_ACCEPTED
DENIED = mavlink.MAV_RESULT_DENIED


def _fly(server, clients, frames, thrust=None):
    frame = server.world.frame
    for _ in range(frames):
        if thrust is not None:
            for c in clients:
                c.set_body_rates([0.0, 0.0, 0.0], thrust)
        frame += 1
        lockstep_advance(clients, frame)


def test_offboard_handshake_arm_and_thrust_step(sitl):
    server, (c,) = sitl(Scenario(vehicles=1, initial_positions_m=((0.0, 0.0, 0.0),)))
    ned_z = []
    c.listeners.append(lambda m: ned_z.append(m.z) if m.get_type() == "LOCAL_POSITION_NED" else None)
    assert c.state.mode_name == "AUTO.LOITER" and c.state.on_ground
    _fly(server, [c], 2)
    assert np.allclose(c.state.specific_force_B_mps2, [0.0, 0.0, 9.81], atol=0.3)  # IMU at rest, FLU
    assert c.command_long(mavlink.MAV_CMD_DO_SET_MODE, c._mode_params(px4.MAIN_OFFBOARD)) == DENIED
    c.set_body_rates([0.0, 0.0, 0.0], 0.0)
    c.start_offboard()
    c.arm()
    assert c.set_message_interval(mavlink.MAVLINK_MSG_ID_HEARTBEAT, 20.0) == ACCEPTED
    _fly(server, [c], 5, thrust=0.0)
    assert c.state.armed and c.state.in_offboard
    z0 = ned_z[-1]
    _fly(server, [c], 100, thrust=0.55)
    assert ned_z[-1] < z0 - 0.5  # NED z falls ...
    assert c.state.position_W_m[2] > 0.5  # ... the ENU altitude rises
    assert not c.state.on_ground
    truth = server.world.true_state(0)
    assert np.allclose(c.state.position_W_m, truth[0:3], atol=0.01)  # ENU at the boundary, 1 mm noise
    assert np.allclose(c.state.velocity_W_mps, truth[3:6], atol=0.1)
    assert np.allclose(c.state.q_WB, truth[6:10], atol=0.02)
    # offboard-loss failsafe: no setpoints for 0.5 s -> Hold, 2 s later -> Land
    _fly(server, [c], 45)
    assert c.state.in_offboard
    _fly(server, [c], 15)
    assert c.state.mode_name == "AUTO.LOITER"
    _fly(server, [c], 210)
    assert c.state.mode_name == "AUTO.LAND"
    counters = server.counters()[0]
    assert counters["commands"] >= 4 and counters.get("malformed", 0) == 0


def test_message_interval_and_request_message(sitl):
    server, (c,) = sitl(Scenario(vehicles=1))
    got = []
    c.listeners.append(lambda m: got.append(m.get_type()))
    assert c.request_message(mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION) == ACCEPTED
    c.poll(0.2)
    assert "AUTOPILOT_VERSION" in got
    assert c.request_message(mavlink.MAVLINK_MSG_ID_HOME_POSITION) == ACCEPTED
    assert c.set_message_interval(mavlink.MAVLINK_MSG_ID_ESC_STATUS, 10.0) == ACCEPTED
    assert c.set_message_interval(mavlink.MAVLINK_MSG_ID_ATTITUDE, None) == ACCEPTED
    assert c.request_message(424242) == DENIED
    c.poll(0.2)
    assert "HOME_POSITION" in got
    got.clear()
    _fly(server, [c], 100)
    assert got.count("ESC_STATUS") in (10, 11)
    assert got.count("ODOMETRY") == 100
    assert got.count("ATTITUDE") == 0
    assert got.count("HIGHRES_IMU") == 100 and got.count("SYS_STATUS") == 100


def test_corrupt_and_foreign_packets_are_ignored_and_counted(sitl):
    server, (c,) = sitl(Scenario(vehicles=1))
    port = server.endpoints[0].port
    tx = mavlink.MAVLink(None, srcSystem=200, srcComponent=1)
    good = tx.command_long_encode(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0).pack(tx)
    foreign = tx.command_long_encode(9, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0).pack(tx)
    bad_crc = bytearray(good)
    bad_crc[-1] ^= 0xFF
    unknown = bytearray(good)
    unknown[7:10] = (0xABCDE).to_bytes(3, "little")
    rng = random.Random(5)
    junk = [bytes(rng.randrange(256) for _ in range(rng.randrange(1, 300))) for _ in range(200)]
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        for payload in [*junk, good[:9], bytes(bad_crc), bytes(unknown), foreign, b"\xfd" * 50]:
            s.sendto(payload, ("127.0.0.1", port))
    time.sleep(0.3)
    _fly(server, [c], 10)
    counters = server.counters()[0]
    assert counters.get("other_system", 0) == 1
    assert counters.get("unknown_id", 0) >= 1
    assert counters.get("malformed", 0) >= 1
    assert not c.state.armed  # the foreign arm command was not obeyed
    assert c.request_message(mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION) == ACCEPTED  # still serving
    assert server.error is None


def test_lockstep_over_udp_is_deterministic(sitl):
    def run():
        server, clients = sitl(Scenario(vehicles=2, seed=9, initial_positions_m=((0, 0, 0), (0.1, 0, 0))))
        seen = [[], []]
        for i, c in enumerate(clients):
            def on(m, i=i):
                if m.get_type() == "ODOMETRY":
                    seen[i].append((m.time_usec, m.x, m.y, m.z, *m.q))

            c.listeners.append(on)
            c.set_body_rates([0, 0, 0], 0.0)
            c.start_offboard()
            c.arm()
        frame = server.world.frame
        for k in range(60):
            for i, c in enumerate(clients):
                c.set_body_rates([0.1 * i, 0.0, 0.2], 0.3 + 0.002 * k + 0.05 * i)
            frame += 1
            lockstep_advance(clients, frame)
        return [[row for row in s if row[0] > 0] for s in seen]

    a, b = run(), run()
    assert len(a[0]) == 60 and a == b
    assert np.ptp([row[3] for row in a[1]]) > 0.05


def test_real_time_telemetry_rate(sitl):
    server, (c,) = sitl(Scenario(vehicles=1), lockstep=False)
    got = []
    c.listeners.append(lambda m: got.append(m.time_usec) if m.get_type() == "ODOMETRY" else None)
    t_end = time.monotonic() + 1.0
    while time.monotonic() < t_end:
        c.poll(0.02)
    assert 70 <= len(got) <= 110
    assert np.all(np.diff(got) > 0)
