"""The one-pass datagram decoder gives pymavlink's parse_buffer messages and counters, or leaves the datagram to it;
the one-step packer gives pymavlink's packets byte for byte."""

import random
import struct

import pytest

from ndp_cli.link.datagrams import pack_message, parse_datagram
from ndp_cli.link.dialect import mavlink

INT_RANGES = {"int8_t": (-128, 127), "uint8_t": (0, 255), "int16_t": (-32768, 32767), "uint16_t": (0, 65535),
              "int32_t": (-2**31, 2**31 - 1), "uint32_t": (0, 2**32 - 1), "int64_t": (-2**63, 2**63 - 1),
              "uint64_t": (0, 2**64 - 1)}


def _value(rng: random.Random, ftype: str, zero: bool):
    if ftype == "char":
        raise AssertionError("char arrays are made whole")
    if zero:
        return 0
    if ftype in ("float", "double"):
        v = rng.choice([rng.uniform(-1e6, 1e6), float("nan"), float("inf"), -0.0, 1e-40])
        return struct.unpack("<f", struct.pack("<f", v))[0] if ftype == "float" else v
    lo, hi = INT_RANGES[ftype]
    return rng.randint(lo, hi)


def _random_message(rng: random.Random, msgtype, zeros: float):
    args = []
    lengths = dict(zip(msgtype.ordered_fieldnames, msgtype.array_lengths, strict=True))  # wire order
    for name, ftype in zip(msgtype.fieldnames, msgtype.fieldtypes, strict=True):
        n = lengths[name]
        if ftype == "char":
            k = rng.randint(0, max(n, 1))
            args.append(bytes(rng.choice(b"abcXYZ09 _") for _ in range(k)) + b"\0" * rng.randint(0, 2))
        elif n:
            args.append([_value(rng, ftype, rng.random() < zeros) for _ in range(n)])
        else:
            args.append(_value(rng, ftype, rng.random() < zeros))
    return msgtype(*args)


def _packer(seed: int) -> mavlink.MAVLink:
    mav = mavlink.MAVLink(None, srcSystem=seed % 250 + 1, srcComponent=1)
    mav.seq = seed % 256
    return mav


def _seen(msgs, mav):
    out = []
    for m in msgs or []:
        h = m.get_header()
        fields = {k: getattr(m, k) for k in m.get_fieldnames()} if m.get_type() != "BAD_DATA" else m.data
        out.append((m.get_type(), type(m).__name__, repr(fields), bytes(m.get_msgbuf()), type(m.get_msgbuf()),
                    bytes(m.get_payload() or b""), m.get_crc(), m.get_signed(),
                    (h.msgId, h.incompat_flags, h.compat_flags, h.mlen, h.seq, h.srcSystem, h.srcComponent)))
    counters = (mav.total_bytes_received, mav.total_packets_received, mav.total_receive_errors, mav.buf_len(),
                mav.expected_length, mav.have_prefix_error)
    return out, counters


def _both(datagrams):
    """(what parse_buffer made of every datagram, what the decoder with parse_buffer behind it made)."""
    plain, fast = mavlink.MAVLink(None), mavlink.MAVLink(None)
    plain.robust_parsing = fast.robust_parsing = True
    a, b, taken = [], [], 0
    for data in datagrams:
        a.append(_seen(plain.parse_buffer(data), plain))
        msgs = parse_datagram(fast, data)
        taken += msgs is not None
        if msgs is None:
            msgs = fast.parse_buffer(data)
        b.append(_seen(msgs, fast))
    return a, b, taken


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_every_message_of_the_dialect_decodes_as_pymavlink_decodes_it(seed):
    rng = random.Random(seed)
    types = sorted({t for t in mavlink.mavlink_map.values()}, key=lambda t: t.id)
    datagrams = []
    for k, msgtype in enumerate(types):
        packer = _packer(seed + k)
        packets = [_random_message(rng, rng.choice(types) if j else msgtype, zeros=rng.choice([0.0, 0.5, 1.0]))
                   .pack(packer) for j in range(rng.randint(1, 4))]
        datagrams.append(b"".join(packets))
    a, b, taken = _both(datagrams)
    assert a == b
    assert taken == len(datagrams)  # all of them whole MAVLink 2 packets: none left to parse_buffer


def test_damaged_torn_signed_unknown_and_mavlink1_datagrams_are_left_to_parse_buffer():
    rng = random.Random(7)
    odo = mavlink.mavlink_map[mavlink.MAVLINK_MSG_ID_ODOMETRY]
    hb = mavlink.mavlink_map[mavlink.MAVLINK_MSG_ID_HEARTBEAT]
    good = [_random_message(rng, t, 0.3).pack(_packer(i)) for i, t in enumerate([odo, hb, odo, hb])]
    bad_crc = bytearray(good[0])
    bad_crc[-1] ^= 0x55
    signed = bytearray(good[1])
    signed[2] |= mavlink.MAVLINK_IFLAG_SIGNED
    unknown = bytearray(good[1])
    unknown[7:10] = (54321).to_bytes(3, "little")
    mav1 = hb(1, 2, 3, 4, 5, 3).pack(mavlink.MAVLink(None, srcSystem=3, srcComponent=1), force_mavlink1=True)
    cases = [good[0] + good[3], bytes(bad_crc), good[0] + bytes(bad_crc), good[2][:-3], good[2][:5],
             b"\x00\x01garbage" + good[3], bytes(signed), bytes(unknown), mav1, good[0] + mav1, b"",
             good[0] + good[1][:4], good[0] + good[3]]
    a, b, taken = _both(cases)
    assert a == b
    assert taken == 1  # only the first, two whole packets: the last comes after a torn tail the parser holds


def test_a_datagram_after_a_torn_tail_goes_to_the_parser_that_holds_the_tail():
    rng = random.Random(9)
    odo = mavlink.mavlink_map[mavlink.MAVLINK_MSG_ID_ODOMETRY]
    p = [_random_message(rng, odo, 0.2).pack(_packer(i)) for i in range(3)]
    a, b, taken = _both([p[0] + p[1][:20], p[1][20:] + p[2], p[2]])
    assert a == b
    assert taken == 1  # the third: the parser is empty again


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_every_message_of_the_dialect_packs_as_pymavlink_packs_it(seed):
    """Random values (NaN, infinities, -0.0, subnormals, all-zero payloads whose last byte MAVLink 2 keeps), every
    sequence number and system id: the same bytes as ``msg.pack``; text messages go to ``msg.pack`` itself."""
    rng = random.Random(seed)
    types = sorted({t for t in mavlink.mavlink_map.values()}, key=lambda t: t.id)
    fast_path = 0
    for k, msgtype in enumerate(types):
        for zeros in (0.0, 0.5, 1.0):
            msg = _random_message(rng, msgtype, zeros)
            packer = _packer(seed * 1000 + k)
            got = pack_message(packer, msg)
            assert got == msg.pack(packer), msgtype.__name__
            fast_path += "s" not in msgtype.unpacker.format and "c" not in msgtype.unpacker.format
    assert fast_path > len(types)  # most messages take the one-step path


def test_a_signing_link_packs_through_pymavlink():
    mav = _packer(5)
    mav.signing.secret_key = bytes(range(32))
    mav.signing.sign_outgoing = True
    mav.signing.link_id = 1
    msg = mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3)
    got = pack_message(mav, msg)
    assert got[2] & mavlink.MAVLINK_IFLAG_SIGNED and len(got) == 12 + 9 + 13  # header, payload, CRC and signature
