import numpy as np
import pytest

from ndp_cli.link import px4
from ndp_cli.link.convert import attitude_q_from_wire, attitude_q_to_wire
from ndp_cli.link.dialect import mavlink
from ndp_cli.model.frames import quat_from_euler, quat_to_euler


def test_esc_status_and_esc_info_round_trip():
    tx = mavlink.MAVLink(None, srcSystem=3, srcComponent=1)
    rx = mavlink.MAVLink(None)
    buf = tx.esc_status_encode(0, 123456789, [11000, 11500, 0, 24000], [16.0] * 4, [1.0, 2.0, 3.0, 4.0]).pack(tx)
    (msg,) = rx.parse_buffer(buf)
    assert msg.get_type() == "ESC_STATUS" and msg.get_srcSystem() == 3
    assert list(msg.rpm) == [11000, 11500, 0, 24000] and msg.time_usec == 123456789
    buf = tx.esc_info_encode(1, 5, 7, 4, 1, 0, [1, 2, 3, 4], [5, 6, 7, 8], [20, 21, 22, -23]).pack(tx)
    (msg,) = rx.parse_buffer(buf)
    assert msg.get_type() == "ESC_INFO" and list(msg.temperature) == [20, 21, 22, -23]
    assert mavlink.mavlink_map[291].crc_extra == 10


def test_custom_mode_encoding():
    cm = px4.encode_custom_mode(px4.MAIN_AUTO, px4.SUB_AUTO_LOITER)
    assert cm == (4 << 16) | (3 << 24)
    assert px4.decode_custom_mode(cm) == (4, 3)
    assert px4.mode_name(*px4.decode_custom_mode(px4.encode_custom_mode(6))) == "OFFBOARD"


def test_attitude_boundary_conversion_as_mavros():
    # yaw 90 deg in ENU (nose north) is yaw 0 in NED (nose north)
    q = quat_from_euler(0.0, 0.0, np.pi / 2)
    wire = np.asarray(attitude_q_to_wire(q))
    assert quat_to_euler(wire) == pytest.approx([0.0, 0.0, 0.0], abs=1e-12)
    # a positive ENU/FLU roll (left side up) stays a positive roll in NED/FRD
    q = quat_from_euler(0.2, 0.0, np.pi / 2)
    assert quat_to_euler(np.asarray(attitude_q_to_wire(q)))[0] == pytest.approx(0.2)
    assert attitude_q_from_wire(attitude_q_to_wire(q)) == pytest.approx(q)
