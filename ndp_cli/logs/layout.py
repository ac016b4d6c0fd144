"""Fixed byte layouts of serialized ROS messages, for vectorized encoding and decoding.

A message whose strings and sequences have the same lengths in every sample of
a topic (frame ids, the four ESC items) has every primitive field at the same
byte offset. :func:`message_layout` walks one serialized sample with the type's
field definitions and returns those offsets; :func:`decode_at` then reads the fields of many
messages at once with numpy, straight from the buffer that holds them, and
:func:`encode_fixed` writes them into copies of a template message. Messages that do not match the layout
(other lengths) are left to the full deserializer.

Serialization rules: ROS2 CDR (4-byte encapsulation header, little-endian,
each primitive aligned to its size from the end of that header, strings with a
terminating NUL) and ROS1 (no alignment, strings without NUL).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

_PRIMITIVES = {
    "bool": "u1",
    "byte": "u1",
    "char": "u1",
    "int8": "i1",
    "uint8": "u1",
    "int16": "<i2",
    "uint16": "<u2",
    "int32": "<i4",
    "uint32": "<u4",
    "int64": "<i8",
    "uint64": "<u8",
    "float32": "<f4",
    "float64": "<f8",
}

_NODE_BASE, _NODE_NAME, _NODE_ARRAY, _NODE_SEQUENCE = 1, 2, 3, 4


class LayoutError(ValueError):
    """The sample cannot be walked (truncated, big-endian, or an unsupported field)."""


@dataclasses.dataclass(frozen=True)
class Layout:
    """Offsets of every primitive leaf of one message shape."""

    size: int  # bytes of the whole serialized message
    fields: dict[str, tuple[int, str]]  # dotted path -> (offset, numpy dtype)
    length_prefixes: tuple[tuple[int, int], ...]  # (offset, value) of every string/sequence length

    def matches_at(self, buf: np.ndarray, starts: np.ndarray) -> np.ndarray:
        """Which messages of this size at ``starts`` in the uint8 buffer ``buf`` share this layout's string and
        sequence lengths."""
        ok = np.ones(len(starts), dtype=bool)
        for offset, value in self.length_prefixes:
            ok &= gather(buf, starts, offset, "<u4") == value
        return ok


class _Walker:
    def __init__(self, fielddefs: dict, data: bytes, cdr: bool):
        self.fielddefs = fielddefs
        self.data = data
        self.cdr = cdr
        self.origin = 4 if cdr else 0
        self.pos = self.origin
        self.fields: dict[str, tuple[int, str]] = {}
        self.prefixes: list[tuple[int, int]] = []

    def _align(self, size: int) -> None:
        if self.cdr and size > 1:
            rel = self.pos - self.origin
            self.pos += (-rel) % size

    def _take(self, name: str, typ: str) -> None:
        dtype = _PRIMITIVES[typ]
        size = np.dtype(dtype).itemsize
        self._align(size)
        if self.pos + size > len(self.data):
            raise LayoutError("message shorter than its definition")
        self.fields[name] = (self.pos, dtype)
        self.pos += size

    def _length(self) -> int:
        self._align(4)
        if self.pos + 4 > len(self.data):
            raise LayoutError("message shorter than its definition")
        value = int.from_bytes(self.data[self.pos : self.pos + 4], "little")
        self.prefixes.append((self.pos, value))
        self.pos += 4
        return value

    def _string(self) -> None:
        n = self._length()
        self.pos += n
        if self.pos > len(self.data):
            raise LayoutError("string runs past the end of the message")

    def node(self, name: str, node: tuple) -> None:
        kind, arg = node
        if kind == _NODE_BASE:
            typ = arg[0]
            if typ == "string":
                self._string()
            elif typ in _PRIMITIVES:
                self._take(name, typ)
            else:
                raise LayoutError(f"unsupported primitive {typ}")
        elif kind == _NODE_NAME:
            self.message(name, arg)
        elif kind in (_NODE_ARRAY, _NODE_SEQUENCE):
            sub, count = arg
            if kind == _NODE_SEQUENCE:
                count = self._length()
            for i in range(count):
                self.node(f"{name}[{i}]", sub)
        else:
            raise LayoutError(f"unsupported node {kind}")

    def message(self, prefix: str, msgtype: str) -> None:
        _, fields = self.fielddefs[msgtype]
        for fname, node in fields:
            self.node(f"{prefix}.{fname}" if prefix else fname, node)


def message_layout(fielddefs: dict, msgtype: str, sample: bytes, cdr: bool) -> Layout:
    """Layout of ``msgtype`` as serialized in ``sample`` (CDR if ``cdr`` else ROS1)."""
    sample = bytes(sample)
    if cdr:
        if len(sample) < 4 or sample[:2] != b"\x00\x01":
            raise LayoutError("not little-endian CDR")
    walker = _Walker(fielddefs, sample, cdr)
    walker.message("", msgtype)
    end = walker.pos
    if cdr:
        # CDR pads the message to a multiple of 4 bytes after the last field.
        if len(sample) < end or len(sample) - end >= 4 + ((-(end - 4)) % 4):
            raise LayoutError("message longer than its definition")
    elif len(sample) != end:
        raise LayoutError("message length differs from its definition")
    return Layout(len(sample), walker.fields, tuple(walker.prefixes))


def gather(buf: np.ndarray, starts: np.ndarray, offset: int, dtype: str) -> np.ndarray:
    """The ``dtype`` value at ``offset`` of every message starting at ``starts`` in the uint8 buffer ``buf``.

    Read through views of ``buf`` as ``dtype`` at each byte shift below the item size, so that each value is
    one indexed element (no per-byte index)."""
    dt = np.dtype(dtype)
    size = dt.itemsize
    pos = np.asarray(starts, dtype=np.int64) + offset
    if size == 1:
        return buf[pos].view(dt)
    shift = pos % size
    present = np.flatnonzero(np.bincount(shift, minlength=size))
    out = np.empty(len(pos), dtype=dt)
    for r in present:
        view = np.frombuffer(buf, dtype=dt, offset=int(r), count=(len(buf) - int(r)) // size)
        if len(present) == 1:
            return view[(pos - r) // size]
        sel = np.flatnonzero(shift == r)
        out[sel] = view[(pos[sel] - r) // size]
    return out


def decode_at(buf: np.ndarray, starts: np.ndarray, layout: Layout, names: list[str]) -> np.ndarray:
    """Fields ``names`` (float64 ``(n, len(names))``) of the messages of ``layout``'s size at ``starts`` in the uint8
    buffer ``buf``.

    The messages are taken in groups of one start modulo 8, where every field lies at one byte shift of its
    item size: each field of a group is then one indexed read of one view of ``buf``."""
    starts = np.asarray(starts, dtype=np.int64)
    if not names:
        return np.empty((len(starts), 0))
    shift = (starts % 8).astype(np.uint8)
    order = np.argsort(shift, kind="stable")
    bounds = np.searchsorted(shift[order], np.arange(9))
    grouped = np.empty((len(starts), len(names)))
    sorted_starts = starts[order]
    for g in range(8):
        a, b = int(bounds[g]), int(bounds[g + 1])
        if a == b:
            continue
        s_g = sorted_starts[a:b]
        for j, name in enumerate(names):
            offset, dtype = layout.fields[name]
            dt = np.dtype(dtype)
            r = (g + offset) % dt.itemsize
            view = np.frombuffer(buf, dtype=dt, offset=r, count=(len(buf) - r) // dt.itemsize)
            grouped[a:b, j] = view[(s_g + (offset - r)) // dt.itemsize]
    out = np.empty_like(grouped)
    out[order] = grouped
    return out


def encode_fixed(template: bytes, layout: Layout, values: dict[str, Any], n: int) -> np.ndarray:
    """``n`` copies of ``template`` with the named fields set from arrays of length ``n``."""
    rows = np.tile(np.frombuffer(template, dtype=np.uint8), (n, 1))
    for name, column in values.items():
        offset, dtype = layout.fields[name]
        size = np.dtype(dtype).itemsize
        arr = np.ascontiguousarray(np.broadcast_to(np.asarray(column).astype(dtype), (n,)))
        rows[:, offset : offset + size] = arr.view(np.uint8).reshape(n, size)
    return rows
