"""MCAP recordings: round trips per encoding, ROS 2 bags, truncated/corrupt/foreign files, machines, gaps."""

from __future__ import annotations

import io
import struct

import numpy as np
import pytest
from google.protobuf import descriptor_pool, message_factory
from google.protobuf.descriptor_pb2 import FileDescriptorSet
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from diagnostics.errors import RecordFormatError
from diagnostics.io import read_all
from diagnostics.mcapio import (
    decode_ros2_multiarray,
    decode_waveform_protobuf,
    encode_waveform_protobuf,
    read_mcap,
    waveform_descriptor_set,
    write_mcap,
)
from diagnostics.records import Channel, Record

ROS2_MSGDEF = """std_msgs/MultiArrayLayout layout
float64[] data
================================================================================
MSG: std_msgs/MultiArrayLayout
MultiArrayDimension[] dim
uint32 data_offset
================================================================================
MSG: std_msgs/MultiArrayDimension
string label
uint32 size
uint32 stride
"""


def _record(machine="k101", n=5000, fs=2000.0, seed=0):
    rng = np.random.default_rng(seed)
    t = np.arange(n) / fs
    return Record(machine_id=machine, sample_rate_hz=fs, speed_hz=40.0, channels=(
        Channel(name="st4_x", kind="lateral_x", station=4, probe_angle_rad=np.pi / 4,
                samples=1e-6 * np.sin(2 * np.pi * 40 * t) + 1e-7 * rng.standard_normal(n)),
        Channel(name="st4_theta", kind="torsional", samples=3e-5 * np.cos(2 * np.pi * 40 * t), station=4),
        Channel(name="keyphasor", kind="keyphasor", samples=((t * 40) % 1 < 0.03).astype(float)),
    ))


def _bytes(records, **kw):
    buf = io.BytesIO()
    write_mcap(records, buf, **kw)
    return buf.getvalue()


def _same(a: Record, b: Record) -> bool:
    ca = {c.name: c for c in a.channels}
    return all(np.array_equal(ca[c.name].samples, c.samples) and ca[c.name].kind == c.kind
               and ca[c.name].station == c.station for c in b.channels) and len(a.channels) == len(b.channels)


@pytest.mark.parametrize("encoding", ["protobuf", "json"])
@pytest.mark.parametrize("compression", ["lz4", "none", "zstd"])
def test_round_trip(encoding, compression):
    record = _record()
    contents = read_mcap(_bytes([record], encoding=encoding, compression=compression))
    (again,) = contents.records
    assert _same(again, record) and not contents.truncated and not contents.warnings
    assert again.speed_hz == 40.0 and again.sample_rate_hz == 2000.0
    assert again.channel("st4_x").probe_angle_rad == pytest.approx(np.pi / 4)


def test_our_files_pass_the_mcap_library_with_crc_validation():
    data = _bytes([_record()])
    reader = make_reader(io.BytesIO(data), validate_crcs=True)
    topics = {channel.topic for _, channel, _ in reader.iter_messages()}
    assert {"/k101/st4/x", "/k101/st4/theta", "/k101/keyphasor", "/k101/st4/x/orders"} <= topics
    assert {m.name for m in make_reader(io.BytesIO(data)).iter_metadata()} == {"machine"}


def test_protobuf_fast_path_matches_the_protobuf_library(rng):
    pool = descriptor_pool.DescriptorPool()
    for fd in FileDescriptorSet.FromString(waveform_descriptor_set()).file:
        pool.Add(fd)
    cls = message_factory.GetMessageClass(pool.FindMessageTypeByName("couplingdx.WaveformBlock"))
    samples = rng.standard_normal(257)
    ours = encode_waveform_protobuf(8000.0, "um", samples, 42)
    reference = cls(sample_rate_hz=8000.0, unit="um", samples=samples.tolist(), sequence=42)
    assert ours == reference.SerializeToString()
    rate, unit, decoded, seq = decode_waveform_protobuf(reference.SerializeToString())
    assert (rate, unit, seq) == (8000.0, "um", 42) and np.array_equal(decoded, samples)


def test_a_rosbag_written_by_mcap_ros2_is_read(rng):
    from mcap_ros2.decoder import DecoderFactory
    from mcap_ros2.writer import Writer as Ros2Writer

    buf = io.BytesIO()
    writer = Ros2Writer(buf)
    schema = writer.register_msgdef("std_msgs/msg/Float64MultiArray", ROS2_MSGDEF)
    fs, block = 1000.0, 250
    data = {topic: rng.standard_normal(4 * block) for topic in ("/pump7/st3/x", "/pump7/st3/y", "/pump7/st3/theta")}
    for k in range(4):
        for topic, x in data.items():
            msg = {"layout": {"dim": [{"label": "samples", "size": block, "stride": block}], "data_offset": 0},
                   "data": x[k * block : (k + 1) * block].tolist()}
            writer.write_message(topic, schema, msg, log_time=int(k * block / fs * 1e9))
    writer.finish()
    raw = buf.getvalue()
    contents = read_mcap(raw)
    (record,) = contents.records
    assert record.machine_id == "pump7" and record.sample_rate_hz == pytest.approx(fs)
    assert np.array_equal(record.channel("st3_x").samples, data["/pump7/st3/x"])
    assert record.channel("st3_theta").kind == "torsional"
    assert any("inferred from the blocks' spacing" in w for w in contents.warnings)
    assert any("no unit given" in w for w in contents.warnings)
    decoder = None  # our CDR decoder agrees with the stock one
    for schema_, _channel, message in make_reader(io.BytesIO(raw)).iter_messages():
        decoder = decoder or DecoderFactory().decoder_for("cdr", schema_)
        assert np.array_equal(decode_ros2_multiarray(message.data, "<f8"), np.array(decoder(message.data).data))


def test_truncated_recording_keeps_its_complete_blocks():
    data = _bytes([_record(n=200_000, fs=10000.0)], block_samples=1000)
    contents = read_mcap(data[: int(len(data) * 0.6)])
    (record,) = contents.records
    assert contents.truncated and "truncated" in contents.warnings[0]
    assert 0 < record.n_samples < 200_000 and len(record.channels) == 3
    assert "truncated recording" in record.provenance[0]
    with pytest.raises(RecordFormatError, match="truncated before its first complete block"):
        read_mcap(data[:300])


@pytest.mark.parametrize(
    ("mutate", "match"),
    [
        (lambda d: b"NOT AN MCAP FILE" + d[16:], "not an MCAP file"),
        (lambda d: d[:2000] + bytes([d[2000] ^ 0xFF]) + d[2001:], "corrupt MCAP file"),
        (lambda d: b"", "not an MCAP file"),
    ],
)
def test_corrupt_and_foreign_files_are_one_clear_error(mutate, match):
    data = _bytes([_record()], compression="none")
    with pytest.raises(RecordFormatError, match=match):
        read_mcap(mutate(data))


def test_chunk_bombs_are_refused_before_decompression():
    zeros = Record(machine_id="m", sample_rate_hz=1000.0, channels=(
        Channel(name="a", kind="torsional", samples=np.zeros(400_000), station=1),))
    data = _bytes([zeros], compression="zstd")  # ~1 MB chunks that compress to almost nothing
    assert len(data) < 100_000
    with pytest.raises(RecordFormatError, match="uncompressed bytes, more than the limit"):
        read_mcap(data, max_chunk_bytes=100_000)


def test_unknown_schema_is_a_clear_error():
    buf = io.BytesIO()
    writer = Writer(buf, compression=CompressionType.NONE)
    writer.start()
    sid = writer.register_schema("my.Custom", "protobuf", b"")
    cid = writer.register_channel("/m/st1/x", "protobuf", sid)
    writer.add_message(cid, log_time=0, data=b"", publish_time=0)
    writer.finish()
    with pytest.raises(RecordFormatError, match="unsupported schema 'my.Custom'"):
        read_mcap(buf.getvalue())


def test_several_machines_and_time_windows_become_several_records():
    a, b = _record("k101", n=3000), _record("k202", n=2000, seed=1)
    late = _record("k101", n=1000, seed=2)
    buf = io.BytesIO()
    write_mcap([a, b], buf)
    first = read_mcap(buf.getvalue()).records
    assert [r.machine_id for r in first] == ["k101", "k202"]
    # a second window of k101 after a gap
    gap = _bytes([a])
    second = _bytes([late], start_ns=int(10e9))
    merged = read_mcap(_merge(gap, second))
    assert [(r.machine_id, r.n_samples) for r in merged.records] == [("k101", 3000), ("k101", 1000)]
    assert any("gap" in w for w in merged.warnings)


def _merge(*files: bytes) -> bytes:
    """One MCAP file holding the messages of several (re-written with the mcap library)."""
    out = io.BytesIO()
    writer = Writer(out, compression=CompressionType.NONE)
    writer.start()
    schemas, channels = {}, {}
    for data in files:
        reader = make_reader(io.BytesIO(data))
        for meta in reader.iter_metadata():
            writer.add_metadata(meta.name, meta.metadata)
        for schema, channel, message in reader.iter_messages():
            if schema.name not in schemas:
                schemas[schema.name] = writer.register_schema(schema.name, schema.encoding, schema.data)
            if channel.topic not in channels:
                channels[channel.topic] = writer.register_channel(channel.topic, channel.message_encoding,
                                                                  schemas[schema.name], channel.metadata)
            writer.add_message(channels[channel.topic], log_time=message.log_time, data=message.data,
                               publish_time=message.publish_time, sequence=message.sequence)
    writer.finish()
    return out.getvalue()


def test_sample_rate_change_splits_the_record():
    slow = _record("k101", n=2000, fs=2000.0)
    fast = Record(machine_id="k101", sample_rate_hz=4000.0, speed_hz=40.0,
                  channels=tuple(Channel(name=c.name, kind=c.kind, samples=np.repeat(c.samples, 2), station=c.station,
                                         probe_angle_rad=c.probe_angle_rad) for c in slow.channels))
    with pytest.raises(RecordFormatError, match="different sample rates"):
        read_mcap(_merge(_bytes([slow]), _bytes([fast], start_ns=int(1e9))))


def test_registry_reads_mcap_and_diagnosis_metadata():
    data = _bytes([_record()], diagnoses={"k101": {"condition": "healthy", "confidence": 0.98}})
    (record,) = read_all(data)
    assert record.machine_id == "k101"
    meta = {m.name: m.metadata for m in make_reader(io.BytesIO(data)).iter_metadata()}
    assert meta["diagnosis"]["condition"] == "healthy"
    assert struct.unpack("<8B", data[:8]) == (137, 77, 67, 65, 80, 48, 13, 10)


@pytest.mark.parametrize("codec", ["lz4", "zstd"])
def test_a_chunk_that_lies_about_its_size_cannot_expand_past_the_limit(codec):
    import lz4.frame
    import zstandard
    from mcap.records import Chunk

    from diagnostics.mcapio import _decompressed

    payload = b"\0" * 5_000_000
    data = lz4.frame.compress(payload) if codec == "lz4" else zstandard.ZstdCompressor().compress(payload)
    liar = Chunk(message_start_time=0, message_end_time=0, uncompressed_size=1000, uncompressed_crc=0,
                 compression=codec, data=data)
    with pytest.raises(RecordFormatError, match="expands past the 1000 bytes it declares"):
        _decompressed(liar, 100_000)


def test_a_malformed_message_is_an_error_not_a_truncation():
    buf = io.BytesIO()
    writer = Writer(buf, compression=CompressionType.NONE)
    writer.start()
    sid = writer.register_schema("std_msgs/msg/Float64MultiArray", "ros2msg", b"")
    cid = writer.register_channel("/m/st1/theta", "cdr", sid, {"sample_rate_hz": "1000"})
    good = b"\x00\x01\x00\x00" + struct.pack("<III", 0, 0, 2) + b"\x00" * 4 + np.zeros(2).tobytes()
    for k, data in enumerate((good, b"\x00\x01\x00\x00\x05", good)):
        writer.add_message(cid, log_time=k * 2_000_000, data=data, publish_time=0, sequence=k)
    writer.finish()
    with pytest.raises(RecordFormatError, match="message 1 cannot be decoded"):
        read_mcap(buf.getvalue())


class _Unseekable(io.RawIOBase):
    """A pipe-like stream: no summary can be read ahead, so arrays grow as blocks arrive."""

    def __init__(self, data: bytes):
        self._inner = io.BytesIO(data)

    def readable(self) -> bool:
        return True

    def seekable(self) -> bool:
        return False

    def readinto(self, b) -> int:
        chunk = self._inner.read(len(b))
        b[: len(chunk)] = chunk
        return len(chunk)


def _waveform_file(blocks: list[tuple[int, bytes]], rate_hz: float = 1000.0) -> bytes:
    """One protobuf waveform channel whose messages are the given (log_time_ns, payload), in that file order."""
    buf = io.BytesIO()
    writer = Writer(buf, compression=CompressionType.LZ4, chunk_size=4096)
    writer.start()
    sid = writer.register_schema("couplingdx.WaveformBlock", "protobuf", waveform_descriptor_set())
    cid = writer.register_channel("/m/st1/theta", "protobuf", sid, {"sample_rate_hz": repr(rate_hz), "unit": "rad"})
    for k, (t, data) in enumerate(blocks):
        writer.add_message(cid, log_time=t, data=data, publish_time=t, sequence=k)
    writer.finish()
    return buf.getvalue()


@pytest.mark.parametrize("unseekable", [False, True])
def test_blocks_of_any_size_in_any_file_order_are_assembled_in_time_order(rng, unseekable):
    fs = 1000.0
    sizes = [3, 500, 1, 37, 2000, 64, 999, 5]  # the first block is small: the array must grow past its hint
    samples = rng.standard_normal(sum(sizes))
    starts = np.concatenate(([0], np.cumsum(sizes)[:-1]))
    blocks = [(round(s / fs * 1e9), encode_waveform_protobuf(fs, "rad", samples[s : s + n], k))
              for k, (s, n) in enumerate(zip(starts, sizes, strict=True))]
    shuffled = [blocks[i] for i in rng.permutation(len(blocks))]
    for order in (blocks, shuffled):
        data = _waveform_file(order, fs)
        (record,) = read_mcap(_Unseekable(data) if unseekable else data).records
        np.testing.assert_array_equal(record.channels[0].samples, samples)
        assert not record.channels[0].samples.flags.writeable


def test_a_summary_that_overstates_the_message_count_changes_nothing(monkeypatch, rng):
    import diagnostics.mcapio as mcapio

    record = _record(n=4000)
    data = _bytes([record], derived=False)
    real_counts = mcapio._message_counts
    counts, cap = real_counts(io.BytesIO(data), 2**20)
    assert counts and cap == 2 * len(data) // 8
    for lie in (10**12, 1):  # overstated (capped by the file's size, then by the limit), understated (grows)
        for lie_cap in (cap, 10**15):
            monkeypatch.setattr(mcapio, "_message_counts",
                                lambda stream, limit, n=lie, c=lie_cap: (dict.fromkeys(range(1, 10), n), c))
            (got,) = read_mcap(data).records
            assert _same(got, record)


def test_a_block_laid_out_unusually_mid_channel_is_decoded_in_full(rng):
    """The per-channel fast path (a cached rate/unit prefix) must hand any other layout to the full decoder:
    here a block whose packed samples are split in two fields, which protobuf parsers concatenate."""
    fs = 1000.0
    parts = [rng.standard_normal(100) for _ in range(3)]
    second_field = b"\x1a" + bytes([60 * 8 & 0x7F | 0x80, 60 * 8 >> 7]) + parts[1][40:].astype("<f8").tobytes()
    split = encode_waveform_protobuf(fs, "rad", parts[1][:40], 0) + second_field
    pool = descriptor_pool.DescriptorPool()
    for fd in FileDescriptorSet.FromString(waveform_descriptor_set()).file:
        pool.Add(fd)
    cls = message_factory.GetMessageClass(pool.FindMessageTypeByName("couplingdx.WaveformBlock"))
    np.testing.assert_array_equal(cls.FromString(split).samples, parts[1])
    data = _waveform_file([(0, encode_waveform_protobuf(fs, "rad", parts[0], 0)), (int(100e6), split),
                           (int(200e6), encode_waveform_protobuf(fs, "rad", parts[2], 2))], fs)
    (record,) = read_mcap(data).records
    np.testing.assert_array_equal(record.channels[0].samples, np.concatenate(parts))


def test_a_rate_that_an_unusual_block_overrides_is_not_taken_for_the_channels_rate(rng):
    """protobuf's last-field-wins: a block whose second rate field says 2000 Hz is read at 2000 Hz, but
    later canonical blocks at 1000 Hz must not inherit it through the per-channel fast path."""
    fs = 1000.0
    first = encode_waveform_protobuf(fs, "rad", rng.standard_normal(100), 0) + b"\x09" + struct.pack("<d", 2000.0)
    blocks = [(0, first), (int(100e6), encode_waveform_protobuf(fs, "rad", rng.standard_normal(100), 1))]
    with pytest.raises(RecordFormatError, match="different sample rates"):
        read_mcap(_waveform_file(blocks, fs))
