"""Whole MAVLink 2 packets of one UDP datagram, decoded in one pass.

pymavlink's ``MAVLink.parse_buffer`` walks a datagram byte by byte through its stream parser. A UDP
datagram from PX4 or the SITL holds whole packets, so :func:`parse_datagram` reads each packet's header,
checks its CRC and unpacks its payload with the message class's own ``struct``, and builds the message as
``MAVLink.decode`` does: the same class, fields, header, ``_msgbuf``, ``_payload``, ``_crc`` and counters
(``tests/link/test_datagrams.py`` holds the two together). Anything it does not take whole (a torn or
signed packet, a bad CRC, an unknown message, MAVLink 1, bytes already waiting in the parser, a parser
with a callback or a signing key) it leaves to ``parse_buffer``, which then parses the datagram as before.

The other way, :func:`pack_message` gives the bytes ``msg.pack(mav)`` gives, in one step: the class's
``struct`` over the fields in wire order, the payload's trailing zeros dropped, the header and the CRC with
the message's CRC extra byte. A message with a text field, a signing link or a parser without fastcrc is
left to ``msg.pack`` (``tests/link/test_datagrams.py`` holds the two together for every message of the
dialect).
"""

from __future__ import annotations

import struct
import sys

HEADER_LEN = 10  # MAVLink 2: magic, len, incompat, compat, seq, sysid, compid, msgid (3 bytes)
MAGIC_V2 = 0xFD
_HEADER = struct.Struct("<BBBBBBBHB")
_CRC = struct.Struct("<H")
_plans: dict[type, tuple] = {}
_pack_plans: dict[type, tuple | None] = {}
_dialects: dict[type, tuple] = {}


def _plan(msgtype) -> tuple:
    """How ``decode`` turns the class's unpacked tuple into constructor arguments: (size, the CRC extra byte,
    None for a message without arrays else [(start, length)] in the order map, the order map, whether a field
    is a string)."""
    plan = _plans.get(msgtype)
    if plan is None:
        lengths, orders = msgtype.lengths, msgtype.orders
        if sum(lengths) == len(lengths):
            layout = None
        else:
            layout = [(sum(lengths[:o]), lengths[o]) for o in orders]
        strings = any(c in msgtype.unpacker.format for c in "sc")  # char arrays and single chars: bytes
        plan = _plans[msgtype] = (msgtype.unpacker.size, bytes((msgtype.crc_extra,)), layout, list(orders), strings)
    return plan


def _dialect(mav) -> tuple:
    """The parser's generated module's message map, CRC function and header class."""
    found = _dialects.get(type(mav))
    if found is None:
        module = sys.modules[type(mav).__module__]
        found = _dialects[type(mav)] = (module.mavlink_map, module.mcrf4xx, module.MAVLink_header)
    return found


def parse_datagram(mav, data: bytes) -> list | None:
    """The datagram's messages as ``mav.parse_buffer(data)`` gives them, or None where it must parse them."""
    if not data or mav.buf_len() or mav.callback is not None or mav.signing.secret_key is not None:
        return None
    mavlink_map, crc16, header_cls = _dialect(mav)
    if crc16 is None:  # no fastcrc: pymavlink's own CRC would be the slow part anyway
        return None
    n = len(data)
    at = 0
    messages = []  # nothing is written into the parser until every packet is taken
    while at < n:
        if n - at < HEADER_LEN + 2 or data[at] != MAGIC_V2:
            return None
        magic, mlen, incompat, compat, seq, src_system, src_component, id_low, id_high = _HEADER.unpack_from(data, at)
        end = at + HEADER_LEN + mlen + 2
        msg_id = id_low | (id_high << 16)
        msgtype = mavlink_map.get(msg_id)
        if incompat != 0 or end > n or msgtype is None:
            return None
        size, crc_extra, layout, orders, strings = _plan(msgtype)
        crc = data[end - 2] | (data[end - 1] << 8)
        if crc16(crc_extra, crc16(bytes(data[at + 1 : end - 2]), 0xFFFF)) != crc:
            return None
        payload = bytes(data[at + HEADER_LEN : end - 2])
        if len(payload) < size:
            payload += bytes(size - len(payload))  # MAVLink 2 drops a payload's trailing zeros
        t = msgtype.unpacker.unpack(payload[:size])
        if layout is None:
            fields = [t[o] for o in orders]
        else:
            fields = [t[start] if length == 1 or isinstance(t[start], bytes) else list(t[start : start + length])
                      for start, length in layout]
        if strings:
            fields = [f.rstrip(b"\x00") if isinstance(f, bytes) else f for f in fields]
        try:
            m = msgtype(*fields)
        except Exception:  # noqa: BLE001 - parse_buffer reports it (a bad-data message or MAVError)
            return None
        m._signed = False
        m._msgbuf = bytearray(data[at:end])
        m._payload = m._msgbuf[6:-2]
        m._crc = crc
        m._header = header_cls(msg_id, incompat, compat, mlen, seq, src_system, src_component)
        messages.append(m)
        at = end
    mav.total_bytes_received += n
    mav.total_packets_received += len(messages)
    if messages:
        mav.expected_length = HEADER_LEN + 2
        mav.have_prefix_error = False
    return messages


def _pack_plan(msgtype) -> tuple | None:
    """How :func:`pack_message` packs the class: ((field, array length or 0) in wire order, the CRC extra byte,
    the id's low 16 and high 8 bits); None for a class with a text field (left to its own ``pack``)."""
    if msgtype in _pack_plans:
        return _pack_plans[msgtype]
    plan = None
    wire_v2 = float(getattr(sys.modules[msgtype.__module__], "WIRE_PROTOCOL_VERSION", "1.0")) == 2.0
    if wire_v2 and not any(c in msgtype.unpacker.format for c in "sc"):
        plan = (tuple(zip(msgtype.ordered_fieldnames, msgtype.array_lengths, strict=True)),
                bytes((msgtype.crc_extra,)), msgtype.id & 0xFFFF, msgtype.id >> 16)
    _pack_plans[msgtype] = plan
    return plan


def pack_message(mav, msg) -> bytes:
    """The packet ``msg.pack(mav)`` gives (MAVLink 2, unsigned; the parser's sequence number and ids)."""
    plan = _pack_plan(type(msg))
    crc16 = _dialect(mav)[1]
    if plan is None or crc16 is None or mav.signing.sign_outgoing:
        return msg.pack(mav)
    fields, crc_extra, id_low, id_high = plan
    values = msg.__dict__
    args = []
    for name, length in fields:
        if length:
            args.extend(values[name])
        else:
            args.append(values[name])
    payload = msg.unpacker.pack(*args)
    body = payload.rstrip(b"\x00") or payload[:1]  # MAVLink 2 keeps at least one payload byte
    head = _HEADER.pack(MAGIC_V2, len(body), 0, 0, mav.seq, mav.srcSystem, mav.srcComponent, id_low, id_high)
    return head + body + _CRC.pack(crc16(crc_extra, crc16(head[1:] + body, 0xFFFF)))
