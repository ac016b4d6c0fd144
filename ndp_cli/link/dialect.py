"""The MAVLink 2 dialect ndp speaks: pymavlink's ``common`` plus ESC_STATUS and ESC_INFO.

pymavlink 2.4.50's dialects lack ESC_INFO (290) and ESC_STATUS (291), which PX4
sends with DShot telemetry; without them they decode as ``UNKNOWN_291``. When
missing, the upstream definitions are registered here for sending and
receiving (encode/send methods on ``MAVLink``, entries in ``mavlink_map``).
Import :data:`mavlink` from this module, never the dialect directly.
"""

from __future__ import annotations

import os
import struct

os.environ.setdefault("MAVLINK20", "1")

from pymavlink import mavutil  # noqa: E402

mavutil.set_dialect("common")
mavlink = mavutil.mavlink

MAV_CMD_NDP_LOCKSTEP_ADVANCE = 31010  # MAV_CMD_USER_1: param1 = frame index the world may advance to


def _define(name: str, msg_id: int, crc_extra: int, fields: list[tuple[str, str, int]]) -> type:
    """A pymavlink message class; ``fields`` are (name, struct code, array length) in declaration order."""
    order = sorted(range(len(fields)), key=lambda k: -struct.calcsize(fields[k][1]))
    ordered = [fields[k] for k in order]
    fmt = "<" + "".join((f"{n}{c}" if n > 1 else c) for _, c, n in ordered)
    fieldnames = [f[0] for f in fields]
    cls_name = f"MAVLink_{name.lower()}_message"

    def __init__(self, *args, **kwargs):
        mavlink.MAVLink_message.__init__(self, msg_id, name)
        self._fieldnames = fieldnames
        self._instance_field = None
        self._instance_offset = -1
        values = dict(zip(fieldnames, args, strict=False))
        values.update(kwargs)
        for fname, _, n in fields:
            setattr(self, fname, values.get(fname, [0] * n if n > 1 else 0))

    def pack(self, mav, force_mavlink1: bool = False) -> bytes:
        flat: list = []
        for fname, _, n in ordered:
            v = getattr(self, fname)
            flat.extend(list(v) if n > 1 else [v])
        return self._pack(mav, crc_extra, cls.unpacker.pack(*flat), force_mavlink1=force_mavlink1)

    attrs = {
        "id": msg_id,
        "msgname": name,
        "fieldnames": fieldnames,
        "ordered_fieldnames": [f[0] for f in ordered],
        "fieldtypes": [c for _, c, _ in fields],
        "fielddisplays_by_name": {},
        "fieldenums_by_name": {},
        "fieldunits_by_name": {},
        "native_format": bytearray(fmt.encode()),
        "orders": [order.index(k) for k in range(len(fields))],
        "lengths": [n for _, _, n in ordered],
        "array_lengths": [n if n > 1 else 0 for _, _, n in ordered],
        "crc_extra": crc_extra,
        "unpacker": struct.Struct(fmt),
        "instance_field": None,
        "instance_offset": -1,
        "__init__": __init__,
        "pack": pack,
    }
    cls = type(cls_name, (mavlink.MAVLink_message,), attrs)
    setattr(mavlink, cls_name, cls)
    setattr(mavlink, f"MAVLINK_MSG_ID_{name}", msg_id)
    mavlink.mavlink_map[msg_id] = cls

    def encode(self, *args, **kwargs):
        return cls(*args, **kwargs)

    def send(self, *args, force_mavlink1: bool = False, **kwargs):
        return self.send(cls(*args, **kwargs), force_mavlink1=force_mavlink1)

    setattr(mavlink.MAVLink, f"{name.lower()}_encode", encode)
    setattr(mavlink.MAVLink, f"{name.lower()}_send", send)
    return cls


def _register() -> None:
    if 291 not in mavlink.mavlink_map:
        _define(
            "ESC_STATUS",
            291,
            10,
            [
                ("index", "B", 1),
                ("time_usec", "Q", 1),
                ("rpm", "i", 4),
                ("voltage", "f", 4),
                ("current", "f", 4),
            ],
        )
    if 290 not in mavlink.mavlink_map:
        _define(
            "ESC_INFO",
            290,
            251,
            [
                ("index", "B", 1),
                ("time_usec", "Q", 1),
                ("counter", "H", 1),
                ("count", "B", 1),
                ("connection_type", "B", 1),
                ("info", "B", 1),
                ("failure_flags", "H", 4),
                ("error_count", "I", 4),
                ("temperature", "h", 4),
            ],
        )


_register()
