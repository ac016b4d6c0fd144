"""MCAP logs read chunk by chunk give the same messages, flight table and manifest as rosbags' own iteration."""

import json

import numpy as np
import pandas as pd
import pytest

from ndp_cli.logs import mcap_chunks, rosbag_reader
from ndp_cli.logs.ingest import ingest
from ndp_cli.logs.layout import Layout, decode_at, message_layout
from ndp_cli.logs.mavros_writer import write_mavros_log
from ndp_cli.logs.streams import (
    AttitudeSetpointStream,
    BatteryStream,
    EscStream,
    ImuStream,
    OdometryStream,
    ServoOutputStream,
    VehicleStreams,
)
from ndp_cli.logs.typestore import mavros_typestore

# The plain reference: messages of one length stacked as (n, size) rows, each field read as a column of them.


def rows_of(messages: list[bytes], size: int) -> np.ndarray:
    return np.frombuffer(b"".join(messages), dtype=np.uint8).reshape(len(messages), size)


def rows_match(layout: Layout, rows: np.ndarray) -> np.ndarray:
    ok = np.ones(rows.shape[0], dtype=bool)
    for offset, value in layout.length_prefixes:
        ok &= rows[:, offset : offset + 4].copy().view("<u4")[:, 0] == value
    return ok


def decode_many(rows: np.ndarray, layout: Layout, names: list[str]) -> np.ndarray:
    def column(name: str) -> np.ndarray:
        offset, dtype = layout.fields[name]
        size = np.dtype(dtype).itemsize
        return np.ascontiguousarray(rows[:, offset : offset + size]).view(dtype)[:, 0].astype(np.float64)

    return np.stack([column(n) for n in names], axis=1) if names else np.empty((len(rows), 0))


def _streams(seed: int = 0, n: int = 400) -> list[VehicleStreams]:
    rng = np.random.default_rng(seed)
    out = []
    for i, ns in enumerate(("uav0", "uav1")):
        t = 3.0 + 0.01 * np.arange(n) + 0.0005 * i
        q = rng.normal(size=(n, 4))
        q /= np.linalg.norm(q, axis=1, keepdims=True)
        out.append(
            VehicleStreams(
                ns,
                OdometryStream(t, rng.normal(size=(n, 3)), q, rng.normal(size=(n, 3)), rng.normal(size=(n, 3))),
                esc=EscStream(t + 0.003, rng.integers(2600, 24000, size=(n, 4))) if i == 0 else None,
                imu=ImuStream(t + 0.001, q, rng.normal(size=(n, 3)), rng.normal(size=(n, 3))),
                setpoint=AttitudeSetpointStream(t[::2] + 0.002, rng.normal(size=(n // 2, 3)), rng.uniform(size=n // 2)),
                battery=BatteryStream(t[::10], rng.uniform(14.0, 16.8, size=n // 10)),
                servo=ServoOutputStream(t + 0.004, rng.uniform(1000, 2000, size=(n, 4))) if i == 1 else None,
            )
        )
    return out


def _rewrite(src, dst, compression: str, chunk_size: int) -> None:
    """Copy an MCAP with the mcap writer: other chunking and compression, schemas and channels inside the chunks,
    some odometry with a longer frame id (the general decoder's share) and some equal log times."""
    from mcap.reader import make_reader
    from mcap.writer import CompressionType, Writer

    store = mavros_typestore(2)
    with open(src, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        records = list(reader.iter_messages())
    kind = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "": CompressionType.NONE}[compression]
    with open(dst, "wb") as f:
        w = Writer(f, chunk_size=chunk_size, compression=kind)
        w.start(profile="ros2", library="test")
        schema_ids, channel_ids = {}, {}
        previous: dict[int, int] = {}
        for k, (schema, channel, message) in enumerate(records):
            if schema.id not in schema_ids:
                schema_ids[schema.id] = w.register_schema(schema.name, schema.encoding, schema.data)
            if channel.id not in channel_ids:
                channel_ids[channel.id] = w.register_channel(
                    channel.topic, channel.message_encoding, schema_ids[schema.id], channel.metadata
                )
            data = message.data
            if channel.topic.endswith("odom") and k % 7 == 0:
                msg = store.deserialize_cdr(data, schema.name)
                msg.header.frame_id = "odom_ned_long"
                data = bytes(store.serialize_cdr(msg, schema.name))
            log_time = message.log_time
            if k % 11 == 0 and channel.id in previous:
                log_time = previous[channel.id]  # a tie with the channel's message before
            previous[channel.id] = log_time
            w.add_message(channel_ids[channel.id], log_time, data, message.publish_time, message.sequence)
        w.finish()
    assert summary is not None


def _by_rosbags(monkeypatch):
    def refuse(*args, **kwargs):
        raise mcap_chunks.Unsupported("forced")

    monkeypatch.setattr(rosbag_reader, "_mcap_messages", refuse)


def _both(path, tmp_path, monkeypatch):
    calls = []
    real = rosbag_reader.read_channels

    def counted(*args, **kwargs):
        out = real(*args, **kwargs)
        calls.append(args[0])  # read through, not fallen back from
        return out

    with monkeypatch.context() as m:
        m.setattr(rosbag_reader, "read_channels", counted)
        fast = ingest([path], tmp_path / "fast")
    assert calls, "the chunk reader did not read the log"
    with monkeypatch.context() as m:
        _by_rosbags(m)
        slow = ingest([path], tmp_path / "slow")
    return fast, slow


def _same_outputs(fast, slow):
    a, b = fast.out / "flight.parquet", slow.out / "flight.parquet"
    pd.testing.assert_frame_equal(pd.read_parquet(a), pd.read_parquet(b), check_exact=True)
    assert a.read_bytes() == b.read_bytes()
    ma = json.loads((fast.out / "manifest.json").read_text())
    mb = json.loads((slow.out / "manifest.json").read_text())
    assert ma.pop("created_utc") and mb.pop("created_utc")  # the one wall-time field
    assert ma == mb
    assert fast.sources[0].topics_used == slow.sources[0].topics_used
    assert fast.sources[0].notes == slow.sources[0].notes


@pytest.mark.parametrize("name", ["flight", "flight.mcap"])
def test_rosbags_written_mcap_same_table_and_manifest(tmp_path, monkeypatch, name):
    path = write_mavros_log(tmp_path / name, _streams(), "mcap")
    fast, slow = _both(path, tmp_path, monkeypatch)
    _same_outputs(fast, slow)
    assert sum(u.messages for u in fast.sources[0].topics_used) == 400 * 2 + 400 * 2 + 200 * 2 + 40 * 2 + 400 * 2


@pytest.mark.parametrize("compression,chunk_size", [("zstd", 4096), ("lz4", 20_000), ("", 1500)])
def test_rewritten_mcap_same_messages_table_and_manifest(tmp_path, monkeypatch, compression, chunk_size):
    src = write_mavros_log(tmp_path / "src.mcap", _streams(seed=3), "mcap")
    path = tmp_path / "log.mcap"
    _rewrite(src, path, compression, chunk_size)

    from rosbags.rosbag2 import Reader

    with Reader(path) as reader:
        use = list(reader.connections)
        by_conn = {id(c): c.topic for c in use}
        keys = list(dict.fromkeys(c.topic for c in use))
        fast = rosbag_reader._mcap_messages(reader, use, by_conn, keys)
        with monkeypatch.context() as m:
            _by_rosbags(m)
            slow = rosbag_reader._messages_by_key(reader, use, by_conn, keys, "mcap")
    assert list(fast) == list(slow)
    for key in keys:
        np.testing.assert_array_equal(fast[key][0], slow[key][0])
        assert len(fast[key][1]) == len(slow[key][1]) > 0
        assert [fast[key][1].message(i) for i in range(len(fast[key][1]))] == [
            slow[key][1].message(i) for i in range(len(slow[key][1]))
        ]

    fast_run, slow_run = _both(path, tmp_path, monkeypatch)
    _same_outputs(fast_run, slow_run)
    assert any("full deserialization" in note for note in fast_run.sources[0].notes)


def test_damaged_chunk_falls_back_to_rosbags_and_its_error(tmp_path, monkeypatch):
    src = write_mavros_log(tmp_path / "src.mcap", _streams(seed=4), "mcap")
    path = tmp_path / "log.mcap"
    _rewrite(src, path, "zstd", 4096)
    data = bytearray(path.read_bytes())
    data[2000:2040] = bytes(40)  # inside the first chunk's compressed records
    path.write_bytes(bytes(data))
    with pytest.raises(mcap_chunks.Unsupported):
        from rosbags.rosbag2 import Reader

        with Reader(path) as reader:
            use = list(reader.connections)
            rosbag_reader._mcap_messages(reader, use, {id(c): c.topic for c in use}, [c.topic for c in use])
    with pytest.raises(Exception) as fast_error:
        ingest([path], tmp_path / "fast")
    with monkeypatch.context() as m:
        _by_rosbags(m)
        with pytest.raises(Exception) as slow_error:
            ingest([path], tmp_path / "slow")
    assert type(fast_error.value) is type(slow_error.value)
    assert str(fast_error.value) == str(slow_error.value)
    assert not (tmp_path / "fast").exists()


@pytest.mark.parametrize("ros", [1, 2])
def test_gathered_decode_equals_row_decode(ros):
    """The fields read at message offsets in one buffer equal those of the stacked rows, bit for bit."""
    from ndp_cli.logs.mavros_writer import encode_streams
    from ndp_cli.logs.mcap_chunks import RawMessages

    store = mavros_typestore(ros)
    for stream, msgtype, _, rows, _ in _encoded(encode_streams(_streams(seed=5), ros)):
        raws = [r.tobytes() for r in rows]
        layout = message_layout(store.fielddefs, msgtype, raws[0], ros == 2)
        names = rosbag_reader.stream_fields(stream)
        batch = RawMessages.of([b"\x07" * 3] + raws)  # an offset that is not aligned
        starts = batch.starts[1:]
        got = layout.matches_at(batch.buf, starts)
        want = rows_match(layout, rows_of(raws, len(raws[0])))
        np.testing.assert_array_equal(got, want)
        assert got.all()
        a = decode_at(batch.buf, starts, layout, names)
        b = decode_many(rows_of(raws, len(raws[0])), layout, names)
        assert a.tobytes() == b.tobytes()


def _encoded(encoded):
    from ndp_cli.logs.topics import STREAM_TYPES

    by_type = {v: k for k, v in STREAM_TYPES.items()}
    for _topic, msgtype, _t, rows in encoded:
        yield by_type[msgtype], msgtype, None, rows, None


def _rows_decode(store, msgtype, stream, raws, cdr):
    """The decoder over stacked rows of the topic's common length, as ingest decoded before the gathered reads."""
    names = rosbag_reader.stream_fields(stream)
    msgs = [raws.message(i) for i in range(len(raws))]
    lengths = np.array([len(m) for m in msgs])
    values, counts = np.unique(lengths, return_counts=True)
    common = int(values[np.argmax(counts)])
    out = np.empty((len(msgs), len(names)))
    layout = message_layout(store.fielddefs, msgtype, msgs[int(np.argmax(lengths == common))], cdr)
    idx = np.flatnonzero(lengths == common)
    rows = rows_of([msgs[i] for i in idx], common)
    ok = rows_match(layout, rows)
    out[idx[ok]] = decode_many(rows[ok], layout, names)
    slow = [i for i in range(len(msgs)) if i not in set(idx[ok])]
    deser = store.deserialize_cdr if cdr else store.deserialize_ros1
    for i in slow:
        msg = deser(msgs[i], msgtype)
        out[i] = [rosbag_reader._get_path(msg, name) for name in names]
    return out, len(slow)


@pytest.mark.parametrize("fmt,name", [("bag", "flight.bag"), ("db3", "flight")])
def test_ros1_and_db3_same_table_as_the_rows_decoder(tmp_path, monkeypatch, fmt, name):
    path = write_mavros_log(tmp_path / name, _streams(seed=6, n=200), fmt)
    new = ingest([path], tmp_path / "new")
    with monkeypatch.context() as m:
        m.setattr(rosbag_reader, "decode_messages", _rows_decode)
        old = ingest([path], tmp_path / "old")
    _same_outputs(new, old)
