"""A ULog with a valid header and a damaged body: a one-line error in bounded time, never a hang."""

import struct
import subprocess
import sys

import pytest
from test_ingest import flight_streams
from ulog_fixture import write_ulog

from ndp_cli.logs.ingest import ingest


def _info(key: str, value: bytes) -> bytes:
    k = f"char[{len(value)}] {key}".encode()
    payload = bytes([len(k)]) + k + value
    return struct.pack("<HB", len(payload), ord("I")) + payload


def _damaged(good: bytes) -> bytes:
    """The definitions of ``good`` padded past 64 KB, then a message whose size runs past the end of the file.

    pyulog seeks back by that size and parses the same definitions again, forever (100 % CPU, no output).
    """
    pos = 16
    while True:
        size, kind = struct.unpack_from("<HB", good, pos)
        if kind == ord("A"):
            break
        pos += 3 + size
    pad = b"".join(_info(f"pad_{i}", b"x" * 200) for i in range(400))
    return good[:pos] + pad + struct.pack("<HB", 0xFFFF, 0x01) + bytes(range(256)) * 2


def test_damaged_body_is_a_one_line_error_not_a_hang(tmp_path):
    good = write_ulog(tmp_path / "good.ulg", flight_streams("uav0"))
    bad = tmp_path / "uav1.ulg"
    bad.write_bytes(_damaged(good.read_bytes()))
    out = tmp_path / "out"
    try:
        proc = subprocess.run([sys.executable, "-m", "ndp_cli", "ingest", str(good), str(bad), "--out", str(out)],
                              capture_output=True, text=True, timeout=60)
    except subprocess.TimeoutExpired:
        pytest.fail("ndp ingest hung on a damaged ULog")
    assert proc.returncode == 2, proc.stdout + proc.stderr
    lines = (proc.stdout + proc.stderr).strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"ERROR: {bad}: damaged ULog"), lines
    assert "Traceback" not in proc.stderr and not out.exists()


def test_a_damaged_message_in_the_data_is_skipped_and_noted(tmp_path):
    good = write_ulog(tmp_path / "uav0.ulg", flight_streams("uav0"))
    data = bytearray(good.read_bytes())
    middle = 16  # the first message that starts past the middle of the file
    while middle < len(data) // 2:
        middle += 3 + struct.unpack_from("<H", data, middle)[0]
    data[middle:middle + 2048] = bytes(2048)  # zeros: messages of size 0 and type 0, stepped over byte by byte
    good.write_bytes(bytes(data))
    result = ingest([good], tmp_path / "out")
    assert result.manifest["sources"][0]["notes"] == ["file corruption detected: damaged messages were skipped"]
    assert 0 < len(result.flight.table) < 400
