import struct

import numpy as np
import pytest

from ndp_cli.link import px4
from ndp_cli.link.convert import attitude_q_from_wire, attitude_q_to_wire
from ndp_cli.link.dialect import mavlink
from ndp_cli.model.frames import quat_from_euler, quat_to_euler


def _x25(data: bytes, crc: int = 0xFFFF) -> int:
    """CRC-16/MCRF4XX, MAVLink's checksum, written out from its definition."""
    for b in data:
        tmp = (b ^ (crc & 0xFF)) & 0xFF
        tmp = (tmp ^ (tmp << 4)) & 0xFF
        crc = ((crc >> 8) ^ (tmp << 8) ^ (tmp << 3) ^ (tmp >> 4)) & 0xFFFF
    return crc


# (type, name, array length) in MAVLink's wire order: by type size, largest first, declaration order otherwise
ESC_STATUS_WIRE = [("uint64_t", "time_usec", 0), ("int32_t", "rpm", 4), ("float", "voltage", 4),
                   ("float", "current", 4), ("uint8_t", "index", 0)]
ESC_INFO_WIRE = [("uint64_t", "time_usec", 0), ("uint32_t", "error_count", 4), ("uint16_t", "counter", 0),
                 ("uint16_t", "failure_flags", 4), ("int16_t", "temperature", 4), ("uint8_t", "index", 0),
                 ("uint8_t", "count", 0), ("uint8_t", "connection_type", 0), ("uint8_t", "info", 0)]


def _crc_extra(name: str, wire: list) -> int:
    crc = _x25(f"{name} ".encode())
    for ftype, fname, n in wire:
        crc = _x25(f"{ftype} {fname} ".encode(), crc)
        if n:
            crc = _x25(bytes([n]), crc)
    return (crc & 0xFF) ^ (crc >> 8)


def _frame(msg_id: int, crc_extra: int, payload: bytes, seq: int, sysid: int, compid: int) -> bytes:
    """A MAVLink 2 frame by hand: trailing zero bytes of the payload dropped, CRC over header and payload."""
    payload = payload.rstrip(b"\0") or b"\0"
    header = bytes([0xFD, len(payload), 0, 0, seq, sysid, compid]) + msg_id.to_bytes(3, "little")
    crc = _x25(bytes([crc_extra]), _x25(header[1:] + payload))
    return header + payload + crc.to_bytes(2, "little")


def test_esc_status_matches_a_hand_built_frame():
    assert _crc_extra("ESC_STATUS", ESC_STATUS_WIRE) == 10  # the upstream figure DESIGN.md records
    rpm, volts, amps = [11000, 11500, 0, -24000], [16.0, 15.5, 15.25, 15.0], [1.0, 2.0, 3.0, 4.5]
    payload = struct.pack("<Q4i4f4fB", 123456789, *rpm, *volts, *amps, 4)
    expected = _frame(291, 10, payload, seq=0, sysid=3, compid=1)
    tx = mavlink.MAVLink(None, srcSystem=3, srcComponent=1)
    assert tx.esc_status_encode(4, 123456789, rpm, volts, amps).pack(tx) == expected
    (msg,) = mavlink.MAVLink(None).parse_buffer(expected)
    assert msg.get_type() == "ESC_STATUS" and msg.get_srcSystem() == 3 and msg.index == 4
    assert list(msg.rpm) == rpm and list(msg.voltage) == volts and list(msg.current) == amps
    assert msg.time_usec == 123456789
    # index 0 is the payload's last byte: MAVLink 2 drops it on the wire, the decoder restores it
    short = _frame(291, 10, struct.pack("<Q4i4f4fB", 7, *rpm, *volts, *amps, 0), seq=0, sysid=3, compid=1)
    (msg,) = mavlink.MAVLink(None).parse_buffer(short)
    assert msg.index == 0 and list(msg.rpm) == rpm
    bad = bytearray(expected)
    bad[-1] ^= 0x55
    with pytest.raises(mavlink.MAVError, match="CRC"):
        mavlink.MAVLink(None).parse_buffer(bytes(bad))


def test_esc_info_matches_a_hand_built_frame():
    crc_extra = _crc_extra("ESC_INFO", ESC_INFO_WIRE)
    assert crc_extra == mavlink.mavlink_map[290].crc_extra == 251
    payload = struct.pack("<Q4IH4H4h4B", 5, 5, 6, 7, 8, 9, 1, 2, 3, 4, 20, 21, 22, -23, 0, 4, 1, 15)
    expected = _frame(290, crc_extra, payload, seq=0, sysid=1, compid=1)
    tx = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    assert tx.esc_info_encode(0, 5, 9, 4, 1, 15, [1, 2, 3, 4], [5, 6, 7, 8], [20, 21, 22, -23]).pack(tx) == expected
    (msg,) = mavlink.MAVLink(None).parse_buffer(expected)
    assert msg.get_type() == "ESC_INFO" and list(msg.temperature) == [20, 21, 22, -23] and msg.info == 15


def test_dialect_is_generated_by_mavgen_from_the_xml():
    from ndp_cli.link import dialect

    assert dialect.DIALECT_NAME in ("ndp", "common")
    assert mavlink.MAVLink_esc_status_message.__module__ == mavlink.__name__  # one generated module
    assert "mavgen" in (mavlink.__doc__ or "")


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
