"""MCAP recordings in and out (the `mcap` library does the container; this module the conventions).

Conventions (README, "MCAP recordings"):

- one channel per sensor signal, topic ``/<machine>/st<station>/<signal>`` with signal ``x``, ``y`` or
  ``theta``, and ``/<machine>/keyphasor``; channel metadata ``machine``, ``station``, ``kind``, ``unit``,
  ``probe_angle_deg`` and ``sample_rate_hz`` (strings, as MCAP metadata are);
- a file-level metadata record ``machine`` per machine: ``machine_id`` and ``speed_hz`` (nominal);
- every message is a block of consecutive samples; its ``log_time`` is the time of the block's first sample.

Message schemas read: ``couplingdx.WaveformBlock`` (sample_rate_hz, unit, samples, sequence) in protobuf
(the default we write) and in JSON, and ROS 2 ``std_msgs/msg/Float64MultiArray`` / ``Float32MultiArray``
(CDR), whose rate and unit come from the channel metadata or, for plain rosbag2 recordings, from the
blocks' spacing (rate) and the SI default (unit, with a warning). Waveform payloads are decoded into
numpy with ``np.frombuffer`` on the packed sample field: the protobuf and ROS 2 Python decoders convert
every sample to a Python float, which is an order of magnitude slower; the tests check our decoders
against theirs. Each block is copied as it is read into one array per channel (sized from the file's
statistics when it has them), so a read needs about the samples' own size in memory beyond the file's
bytes (twice that for blocks out of time order, which are sorted by a copy).

Robustness: records are read in file order with CRC validation, so a truncated recording still yields
its complete blocks (the records are marked truncated, with a warning); a chunk whose declared
uncompressed size exceeds ``max_chunk_bytes`` is refused before it is decompressed; every exception the
reader can raise becomes one `RecordFormatError`.
"""

from __future__ import annotations

import io
import json
import math
import struct
from collections import defaultdict
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np
from google.protobuf import descriptor_pb2
from mcap.reader import SeekingReader
from mcap.records import Channel as McapChannel
from mcap.records import Chunk, Message, Metadata, Schema
from mcap.stream_reader import StreamReader, breakup_chunk
from mcap.writer import CompressionType, Writer

from diagnostics.errors import RecordFormatError
from diagnostics.records import SI_UNIT, UNITS, Channel, Record

__all__ = [
    "DERIVED_SCHEMA",
    "MAX_CHUNK_BYTES",
    "McapContents",
    "WAVEFORM_SCHEMA",
    "read_mcap",
    "waveform_descriptor_set",
    "write_mcap",
]

WAVEFORM_SCHEMA = "couplingdx.WaveformBlock"
DERIVED_SCHEMA = "couplingdx.OrderTrend"
ROS2_SCHEMAS = {"std_msgs/msg/Float64MultiArray": "<f8", "std_msgs/msg/Float32MultiArray": "<f4"}
MAX_CHUNK_BYTES = 256 * 2**20
CHUNK_BYTES = 2**20
MAX_PREALLOCATED_SAMPLES = 2**26
"""A channel's sample array is allocated at once for up to this many samples (512 MiB, virtual until
written) when the file's statistics tell its message count; beyond, it grows as blocks arrive."""
"""Chunks we write: small enough that a recording cut off by a crash loses at most about a megabyte."""
SIGNAL_OF_KIND = {"lateral_x": "x", "lateral_y": "y", "torsional": "theta", "keyphasor": "keyphasor"}
KIND_OF_SIGNAL = {v: k for k, v in SIGNAL_OF_KIND.items()}
WAVEFORM_JSON_SCHEMA = {
    "title": WAVEFORM_SCHEMA, "type": "object",
    "properties": {"sample_rate_hz": {"type": "number"}, "unit": {"type": "string"},
                   "samples": {"type": "array", "items": {"type": "number"}}, "sequence": {"type": "integer"}},
}
DERIVED_JSON_SCHEMA = {
    "title": DERIVED_SCHEMA, "type": "object",
    "properties": {k: {"type": "number"} for k in ("amplitude_1x", "amplitude_2x", "amplitude_3x", "amplitude_4x",
                                                      "pk_pk")},
}


def waveform_descriptor_set() -> bytes:
    """The FileDescriptorSet of ``couplingdx.WaveformBlock`` (the self-describing protobuf schema)."""
    fd = descriptor_pb2.FileDescriptorProto(name="couplingdx/waveform.proto", package="couplingdx", syntax="proto3")
    msg = fd.message_type.add(name="WaveformBlock")
    f = descriptor_pb2.FieldDescriptorProto
    msg.field.add(name="sample_rate_hz", number=1, type=f.TYPE_DOUBLE, label=f.LABEL_OPTIONAL)
    msg.field.add(name="unit", number=2, type=f.TYPE_STRING, label=f.LABEL_OPTIONAL)
    msg.field.add(name="samples", number=3, type=f.TYPE_DOUBLE, label=f.LABEL_REPEATED)
    msg.field.add(name="sequence", number=4, type=f.TYPE_UINT64, label=f.LABEL_OPTIONAL)
    return descriptor_pb2.FileDescriptorSet(file=[fd]).SerializeToString()


# --- protobuf wire format of WaveformBlock (fast path; tests compare it with the protobuf library) ---

def _varint(value: int) -> bytes:
    out = bytearray()
    while True:
        byte = value & 0x7F
        value >>= 7
        if value:
            out.append(byte | 0x80)
        else:
            out.append(byte)
            return bytes(out)


def encode_waveform_protobuf(sample_rate_hz: float, unit: str, samples: np.ndarray, sequence: int) -> bytes:
    """Serialise a WaveformBlock: fields 1 (double), 2 (string), 3 (packed doubles), 4 (varint)."""
    unit_bytes = unit.encode()
    data = np.ascontiguousarray(samples, dtype="<f8").tobytes()
    parts = [b"\x09", struct.pack("<d", sample_rate_hz)]
    if unit_bytes:
        parts += [b"\x12", _varint(len(unit_bytes)), unit_bytes]
    if data:
        parts += [b"\x1a", _varint(len(data)), data]
    if sequence:
        parts += [b"\x20", _varint(sequence)]
    return b"".join(parts)


def _read_varint(buf: bytes, pos: int) -> tuple[int, int]:
    result = shift = 0
    while True:
        if pos >= len(buf):
            raise ValueError("truncated varint")
        byte = buf[pos]
        pos += 1
        result |= (byte & 0x7F) << shift
        if not byte & 0x80:
            return result, pos
        shift += 7
        if shift > 63:
            raise ValueError("varint too long")


def decode_waveform_protobuf(buf: bytes) -> tuple[float, str, np.ndarray, int]:
    """Parse a WaveformBlock into (sample_rate_hz, unit, samples, sequence); samples via np.frombuffer."""
    fast = _decode_canonical(buf)
    return fast if fast is not None else _decode_generic(buf)


def _decode_canonical(buf: bytes) -> tuple[float, str, np.ndarray, int] | None:
    """Fields 1, 2, 3, 4 in order with short lengths, as every protobuf encoder writes them; else None."""
    header = _canonical_header(buf)
    if header is None:
        return None
    packed = _packed_doubles(buf, header)
    if packed is None:
        return None
    samples, sequence = packed
    (rate,) = struct.unpack_from("<d", buf, 1)
    return rate, buf[11 : header - 1].decode(), samples, sequence


def _canonical_header(buf: bytes) -> int | None:
    """Length of the rate and unit fields plus the samples tag of a canonical block (the part every block of a
    channel repeats), or None if the block is not laid out canonically."""
    if len(buf) < 12 or buf[0] != 0x09 or buf[9] != 0x12 or buf[10] > 0x7F:
        return None
    pos = 11 + buf[10]
    if pos >= len(buf) or buf[pos] != 0x1A:
        return None
    return pos + 1


def _packed_doubles(buf: bytes, pos: int) -> tuple[np.ndarray, int] | None:
    """The packed samples whose length varint starts at ``pos``, and the trailing sequence field (0 if
    absent), via np.frombuffer; None unless the samples are followed by nothing or by field 4 alone."""
    end = len(buf)
    length, pos = _read_varint(buf, pos)
    if length % 8 or pos + length > end:
        return None
    samples = np.frombuffer(buf, dtype="<f8", count=length // 8, offset=pos)
    pos += length
    sequence = 0
    if pos < end:
        if buf[pos] != 0x20:
            return None
        sequence, pos = _read_varint(buf, pos + 1)
        if pos != end:
            return None
    return samples, sequence


def _decode_generic(buf: bytes) -> tuple[float, str, np.ndarray, int]:
    rate, unit, sequence = 0.0, "", 0
    chunks: list[np.ndarray] = []
    pos, end = 0, len(buf)
    while pos < end:
        key, pos = _read_varint(buf, pos)
        number, wire = key >> 3, key & 7
        if wire == 1:
            if pos + 8 > end:
                raise ValueError("truncated double")
            value = buf[pos : pos + 8]
            pos += 8
            if number == 1:
                rate = struct.unpack("<d", value)[0]
            elif number == 3:
                chunks.append(np.frombuffer(value, dtype="<f8"))
        elif wire == 2:
            length, pos = _read_varint(buf, pos)
            if pos + length > end:
                raise ValueError("truncated length-delimited field")
            if number == 2:
                unit = buf[pos : pos + length].decode()
            elif number == 3:
                if length % 8:
                    raise ValueError("packed doubles of a length that is not a multiple of 8")
                chunks.append(np.frombuffer(buf, dtype="<f8", count=length // 8, offset=pos))
            pos += length
        elif wire == 0:
            value, pos = _read_varint(buf, pos)
            if number == 4:
                sequence = value
        elif wire == 5:
            pos += 4
        else:
            raise ValueError(f"unsupported protobuf wire type {wire}")
    samples = chunks[0] if len(chunks) == 1 else (np.concatenate(chunks) if chunks else np.zeros(0))
    return rate, unit, samples, sequence


def decode_ros2_multiarray(buf: bytes, dtype: str) -> np.ndarray:
    """Samples of a CDR-encoded std_msgs Float64MultiArray / Float32MultiArray, via np.frombuffer."""
    if len(buf) < 12:
        raise ValueError("CDR message too short")
    if buf[1] == 1 and buf[4:8] == b"\0\0\0\0":  # little endian, no layout dimensions: the common case
        (count,) = struct.unpack_from("<I", buf, 12)
        size = 8 if dtype.endswith("8") else 4
        start = 4 + (12 if size == 4 else 16)
        if start + count * size <= len(buf):
            data = np.frombuffer(buf, dtype=dtype, count=count, offset=start)
            return data if size == 8 else data.astype(float)
    little = buf[1] in (1, 3)
    order = "<" if little else ">"
    body = memoryview(buf)[4:]
    pos = 0

    def u32() -> int:
        nonlocal pos
        pos = (pos + 3) & ~3
        (value,) = struct.unpack_from(order + "I", body, pos)
        pos += 4
        return value

    for _ in range(u32()):  # layout.dim: label, size, stride
        length = u32()
        pos += length
        u32()
        u32()
    u32()  # layout.data_offset
    count = u32()
    size = 8 if dtype.endswith("8") else 4
    pos = (pos + size - 1) & ~(size - 1)
    if pos + count * size > len(body):
        raise ValueError("CDR data shorter than its declared length")
    return np.frombuffer(body, dtype=order + dtype[1:], count=count, offset=pos).astype(float)


# --- reading ---

@dataclass
class _ChannelInfo:
    """A waveform channel of the file and its blocks so far, in file order.

    Each block's samples are copied at once into one growing array (``samples``), so the message bytes are
    freed as the file is read: memory stays about the size of the samples, and the per-channel array
    needs no final concatenation when the blocks come in time order (as recorders write them).
    """

    topic: str
    machine: str
    station: int | None
    kind: str
    unit: str | None
    probe_angle_rad: float | None
    rate_hz: float | None
    decode: Any
    times_ns: list[int] = field(default_factory=list)
    sizes: list[int] = field(default_factory=list)
    rates_hz: list[float | None] = field(default_factory=list)
    samples: np.ndarray = field(default_factory=lambda: np.empty(0))
    filled: int = 0
    expected_blocks: int = 0
    """The channel's message count in the file's statistics (0 if unknown): sizes ``samples`` at its
    first block."""
    hint_cap: int = 0
    """Most samples that hint may reserve (from the file's size)."""
    header: bytes = b""
    """The rate and unit fields of this channel's last canonical protobuf block, already validated: later
    blocks that start with the same bytes need only their samples decoded."""
    header_rate_hz: float | None = None


@dataclass(frozen=True)
class McapContents:
    """What an MCAP file held: one record per machine and contiguous time window, and the warnings."""

    records: tuple[Record, ...]
    warnings: tuple[str, ...]
    truncated: bool
    metadata: Mapping[str, Mapping[str, str]]


def _parse_topic(topic: str) -> tuple[str, int | None, str]:
    parts = [p for p in topic.split("/") if p]
    if len(parts) == 2 and parts[1] == "keyphasor":
        return parts[0], None, "keyphasor"
    if len(parts) == 3 and parts[1].startswith("st") and parts[1][2:].isdigit() and parts[2] in KIND_OF_SIGNAL:
        return parts[0], int(parts[1][2:]), KIND_OF_SIGNAL[parts[2]]
    raise ValueError(f"topic {topic!r} does not follow /<machine>/st<station>/<x|y|theta> or /<machine>/keyphasor")


def _channel_info(channel: McapChannel, schema: Schema | None) -> _ChannelInfo | None:
    meta = channel.metadata or {}
    if schema is not None and schema.name == DERIVED_SCHEMA:
        return None
    machine, station, kind = _parse_topic(channel.topic)
    kind = meta.get("kind", kind)
    if "station" in meta and meta["station"] != "":
        station = int(meta["station"])
    angle = meta.get("probe_angle_deg")
    rate = meta.get("sample_rate_hz")
    if angle and not math.isfinite(float(angle)):
        raise ValueError(f"channel {channel.topic!r}: probe_angle_deg={angle!r} is not finite")
    if rate and not 0 < float(rate) < 1e9:
        raise ValueError(f"channel {channel.topic!r}: sample_rate_hz={rate!r} is not a positive rate")
    encoding = channel.message_encoding
    if encoding == "protobuf" and schema is not None and schema.name == WAVEFORM_SCHEMA:
        decode = "protobuf"
    elif encoding == "json" and schema is not None and schema.name == WAVEFORM_SCHEMA:
        decode = "json"
    elif encoding == "cdr" and schema is not None and schema.name in ROS2_SCHEMAS:
        decode = ROS2_SCHEMAS[schema.name]
    else:
        name = schema.name if schema is not None else "no schema"
        raise ValueError(f"channel {channel.topic!r}: unsupported schema {name!r} with encoding {encoding!r}")
    return _ChannelInfo(topic=channel.topic, machine=meta.get("machine", machine), station=station, kind=kind,
                        unit=meta.get("unit"), probe_angle_rad=math.radians(float(angle)) if angle else None,
                        rate_hz=float(rate) if rate else None, decode=decode)


def _decode(info: _ChannelInfo, data: bytes) -> tuple[np.ndarray, float | None, str | None]:
    if info.decode == "protobuf":
        rate, unit, samples, _ = decode_waveform_protobuf(data)
        return samples, rate or None, unit or None
    if info.decode == "json":
        doc = json.loads(data)
        return np.asarray(doc["samples"], dtype=float), doc.get("sample_rate_hz"), doc.get("unit")
    return decode_ros2_multiarray(data, info.decode), None, None


def read_mcap(src: str | Path | BinaryIO | bytes, *, max_chunk_bytes: int = MAX_CHUNK_BYTES,
              max_gap_samples: float = 0.5, data_section_crc: bool = False) -> McapContents:
    """Read every record of an MCAP file (or stream, or bytes); see the module docstring for the rules.

    Every chunk's CRC is validated (as the mcap library's indexed reader does); ``data_section_crc``
    also validates the CRC of the whole data section, which costs a second pass over the bytes and is
    the only check an unchunked file has.
    """
    stream: BinaryIO
    if isinstance(src, bytes):
        stream = io.BytesIO(src)
    elif isinstance(src, str | Path):
        try:
            stream = open(src, "rb")  # noqa: SIM115 - closed below
        except OSError as exc:
            raise RecordFormatError(f"cannot read {str(src)!r}: {exc.strerror}") from None
    else:
        stream = src
    schemas: dict[int, Schema] = {}
    channels: dict[int, _ChannelInfo | None] = {}
    metadata: dict[str, dict[str, str]] = {}
    machines: dict[str, dict[str, str]] = {}
    warnings: list[str] = []
    truncated = False
    started = False
    expected_blocks, hint_cap = _message_counts(stream, max_chunk_bytes)
    try:
        reader = StreamReader(stream, emit_chunks=True, validate_crcs=data_section_crc,
                              record_size_limit=max_chunk_bytes)
        for record in reader.records:
            started = True
            if isinstance(record, Chunk):
                inner: Iterable[Any] = breakup_chunk(_decompressed(record, max_chunk_bytes), validate_crc=True)
            else:
                inner = (record,)
            for item in inner:
                _take(item, schemas, channels, metadata, machines, expected_blocks, hint_cap)
    except RecordFormatError:
        raise
    except Exception as exc:  # noqa: BLE001 - every failure of the reader or a decoder becomes one clear message
        name = type(exc).__name__
        if name == "EndOfFile" and started:
            truncated = True
            warnings.append(f"the recording is truncated ({name}): its complete blocks are kept")
        elif name == "InvalidMagic" or not started:
            raise RecordFormatError(f"not an MCAP file, or its header is corrupt ({name}: {exc})") from None
        elif name == "CRCValidationError":
            raise RecordFormatError(f"corrupt MCAP file: a CRC does not match ({exc})") from None
        elif name == "RecordLengthLimitExceeded":
            raise RecordFormatError(f"MCAP record larger than the limit of {max_chunk_bytes} bytes: refused") \
                from None
        else:
            raise RecordFormatError(f"corrupt MCAP file: {name}: {exc}") from None
    finally:
        if isinstance(src, str | Path):
            stream.close()
    try:
        records = _assemble(channels, machines, warnings, truncated, max_gap_samples)
    except RecordFormatError:
        raise
    except (TypeError, ValueError, OverflowError, ZeroDivisionError) as exc:
        raise RecordFormatError(f"MCAP blocks are inconsistent: {type(exc).__name__}: {exc}") from None
    if not records:
        if truncated:
            raise RecordFormatError("the MCAP recording is truncated before its first complete block")
        raise RecordFormatError("the MCAP file holds no waveform blocks in the couplingdx conventions")
    return McapContents(records=tuple(records), warnings=tuple(warnings), truncated=truncated, metadata=metadata)


def _decompressed(chunk: Chunk, limit: int) -> Chunk:
    """The chunk with its records decompressed, refusing to produce more than ``limit`` bytes.

    The declared uncompressed size is checked against the limit first, and the decompressors are capped at
    one byte more than it declares, so a chunk that lies about its size cannot expand past the limit either.
    (Capping at the declared size rather than at the limit also spares lz4 a limit-sized output buffer.)
    """
    if chunk.uncompressed_size > limit:
        raise RecordFormatError(f"MCAP chunk declares {chunk.uncompressed_size} uncompressed bytes, more than the "
                                f"limit of {limit}: refused")
    if chunk.compression == "":
        data = chunk.data
    elif chunk.compression == "lz4":
        import lz4.frame

        data = lz4.frame.LZ4FrameDecompressor().decompress(chunk.data, max_length=chunk.uncompressed_size + 1)
    elif chunk.compression == "zstd":
        import zstandard

        with zstandard.ZstdDecompressor().stream_reader(io.BytesIO(chunk.data)) as reader:
            data = reader.read(chunk.uncompressed_size + 1)
    else:
        raise RecordFormatError(f"MCAP chunk compression {chunk.compression!r} is not supported (lz4, zstd, none)")
    if len(data) > chunk.uncompressed_size:
        raise RecordFormatError(f"MCAP chunk expands past the {chunk.uncompressed_size} bytes it declares: corrupt, "
                                "refused")
    if len(data) != chunk.uncompressed_size:
        raise RecordFormatError(f"MCAP chunk decompresses to {len(data)} bytes, not the {chunk.uncompressed_size} "
                                "it declares: corrupt")
    return replace(chunk, compression="", data=data)


def _message_counts(stream: BinaryIO, max_record_bytes: int) -> tuple[Mapping[int, int], int]:
    """Messages per channel id from the file's summary statistics, when the stream is seekable and the file
    has them (a truncated recording has not): only a hint for sizing arrays, so any failure means none.

    A summary may lie, so the second value caps any channel's hint at twice the file's size in samples
    (real vibration data compress far less than 2:1; a file of zeros simply grows its arrays). What a
    hint reserves beyond the samples stays virtual (never written) and is released when the array is
    trimmed. A forged summary offset can at worst make this a second pass over the file."""
    try:
        if not stream.seekable():
            return {}, 0
        start = stream.tell()
        try:
            size = stream.seek(0, io.SEEK_END) - start
            stream.seek(start)
            summary = SeekingReader(stream, validate_crcs=False, record_size_limit=max_record_bytes).get_summary()
        finally:
            stream.seek(start)
        counts = summary.statistics.channel_message_counts if summary and summary.statistics else {}
        return {int(k): int(v) for k, v in counts.items() if 0 < v}, 2 * max(size, 0) // 8
    except Exception:  # noqa: BLE001 - a missing or corrupt summary is no error: the records are read in order
        return {}, 0


def _take(item: Any, schemas: dict[int, Schema], channels: dict[int, _ChannelInfo | None],
          metadata: dict[str, dict[str, str]], machines: dict[str, dict[str, str]],
          expected_blocks: Mapping[int, int], hint_cap: int) -> None:
    if type(item) is Message:
        _take_message(item, channels)
    elif isinstance(item, Schema):
        schemas[item.id] = item
    elif isinstance(item, McapChannel):
        if item.id not in channels:
            info = _channel_info(item, schemas.get(item.schema_id))
            if info is not None:
                info.expected_blocks = expected_blocks.get(item.id, 0)
                info.hint_cap = hint_cap
            channels[item.id] = info
    elif isinstance(item, Metadata):
        metadata[item.name] = dict(item.metadata)
        if item.name == "machine" and "machine_id" in item.metadata:
            machines[item.metadata["machine_id"]] = dict(item.metadata)


def _take_message(item: Message, channels: dict[int, _ChannelInfo | None]) -> None:
    info = channels.get(item.channel_id)
    if info is None:
        if item.channel_id not in channels:
            raise ValueError(f"message on unknown channel {item.channel_id}")
        return
    data = item.data
    header = info.header
    if header and data.startswith(header):
        try:
            packed = _packed_doubles(data, len(header))
        except ValueError:  # malformed: the full decoder below says so, naming the channel and message
            packed = None
        if packed is not None:
            _append(info, item.log_time, packed[0], info.header_rate_hz)
            return
    try:
        samples, rate, unit = _decode(info, data)
        if rate is not None and not (isinstance(rate, int | float) and 0 < rate < 1e9 and math.isfinite(rate)):
            raise ValueError(f"sample rate {rate!r} is not a positive number")
        if unit is not None and not isinstance(unit, str):
            raise ValueError(f"unit {unit!r} is not text")
    except (ValueError, TypeError, KeyError, struct.error, UnicodeDecodeError) as exc:
        raise RecordFormatError(f"channel {info.topic!r}: message {item.sequence} cannot be decoded: {exc}") \
            from None
    if unit and info.unit is None:
        info.unit = unit
    rate = rate or info.rate_hz
    if info.decode == "protobuf":  # only a wholly canonical block: its one rate field is the rate just checked
        end = _canonical_header(data)
        if end is not None and _packed_doubles(data, end) is not None:
            info.header, info.header_rate_hz = data[:end], rate
    _append(info, item.log_time, samples, rate)


def _append(info: _ChannelInfo, log_time_ns: int, block: np.ndarray, rate_hz: float | None) -> None:
    end = info.filled + block.size
    if end > info.samples.size:
        if info.filled == 0:  # np.empty, not resize: numpy advises huge pages only for fresh allocations
            hint = min(info.expected_blocks * block.size, info.hint_cap, MAX_PREALLOCATED_SAMPLES)
            try:
                info.samples = np.empty(max(end, hint, 4096))
            except MemoryError:  # a strict overcommit policy refuses the reservation: grow instead
                info.samples = np.empty(max(end, 4096))
        else:
            info.samples.resize(max(end, 2 * info.samples.size), refcheck=False)
    info.samples[info.filled : end] = block
    info.filled = end
    info.times_ns.append(log_time_ns)
    info.sizes.append(block.size)
    info.rates_hz.append(rate_hz)


def _runs(info: _ChannelInfo, max_gap_samples: float, warnings: list[str]) -> list[tuple[int, float, np.ndarray]]:
    """Contiguous runs of a channel's blocks: (start_ns, rate_hz, samples)."""
    info.samples.resize(info.filled, refcheck=False)
    times = np.asarray(info.times_ns, dtype=np.int64)
    sizes = np.asarray(info.sizes, dtype=np.int64)
    rates = np.array([np.nan if r is None else r for r in info.rates_hz], dtype=float)
    offsets = np.concatenate(([0], np.cumsum(sizes)))
    order = np.argsort(times, kind="stable")
    in_order = bool(np.all(order[1:] > order[:-1]))
    samples = info.samples
    if not in_order:
        samples = np.concatenate([samples[offsets[i] : offsets[i + 1]] for i in order])
        times, sizes, rates = times[order], sizes[order], rates[order]
        offsets = np.concatenate(([0], np.cumsum(sizes)))
    samples.setflags(write=False)
    unknown = np.isnan(rates)
    if unknown.any():
        inferred = _infer_rate(times, sizes)
        if inferred is None:
            raise RecordFormatError(f"channel {info.topic!r}: no sample rate in its metadata or messages, and too "
                                    "few blocks to infer it from their spacing")
        rates[unknown] = inferred
        warnings.append(f"channel {info.topic!r}: sample rate {inferred:.6g} Hz inferred from the blocks' spacing")
    runs = []
    for lo, hi in _run_bounds(times, sizes, rates, max_gap_samples):
        if lo:
            reason = "sample rate changes" if rates[lo] != rates[lo - 1] else "gap"
            warnings.append(f"channel {info.topic!r}: {reason} at t = {times[lo] / 1e9:.6f} s: record split")
        runs.append((int(times[lo]), float(rates[lo]), samples[offsets[lo] : offsets[hi]]))
    return runs


def _run_bounds(times_ns: np.ndarray, sizes: np.ndarray, rates_hz: np.ndarray,
                max_gap_samples: float) -> list[tuple[int, int]]:
    """Index ranges [lo, hi) of blocks that continue each other: the run's rate, and each block starting
    within ``max_gap_samples`` of the time its run's samples so far reach (counted from the run's start, so
    a slow drift of the clock splits too). Vectorised over spans that grow geometrically."""
    n = times_ns.size
    bounds = []
    lo = 0
    while lo < n:
        rate = rates_hz[lo]
        tolerance_ns = max_gap_samples / rate * 1e9
        hi, span = n, 64
        while True:
            top = min(n, lo + span)
            count = np.concatenate(([0], np.cumsum(sizes[lo : top - 1])))
            expected = times_ns[lo] + np.round(count / rate * 1e9).astype(np.int64)
            ok = (rates_hz[lo:top] == rate) & (np.abs(times_ns[lo:top] - expected) <= tolerance_ns)
            bad = np.flatnonzero(~ok)
            if bad.size:
                hi = lo + int(bad[0])
                break
            if top == n:
                break
            span *= 4
        bounds.append((lo, hi))
        lo = hi
    return bounds


def _infer_rate(times_ns: np.ndarray, sizes: np.ndarray) -> float | None:
    """The median of block size over block spacing, for recordings that state no rate."""
    steps_s = np.diff(times_ns) / 1e9
    valid = steps_s > 0
    if not valid.any():
        return None
    return float(np.median(sizes[:-1][valid] / steps_s[valid]))


def _assemble(channels: dict[int, _ChannelInfo | None], machines: dict[str, dict[str, str]], warnings: list[str],
              truncated: bool, max_gap_samples: float) -> list[Record]:
    by_machine: dict[str, list[_ChannelInfo]] = defaultdict(list)
    for info in channels.values():
        if info is not None and info.times_ns:
            by_machine[info.machine].append(info)
    records = []
    for machine, infos in sorted(by_machine.items()):
        runs = {info.topic: _runs(info, max_gap_samples, warnings) for info in infos}
        rates = {rate for r in runs.values() for _, rate, _ in r}
        if len(rates) > 1:
            raise RecordFormatError(f"machine {machine!r}: its channels have different sample rates {sorted(rates)}")
        rate = rates.pop()
        windows = _common_windows([[(s, s + round(x.size / rate * 1e9)) for s, _, x in r] for r in runs.values()])
        speed = machines.get(machine, {}).get("speed_hz")
        for start, end in windows:
            n = int(round((end - start) * rate / 1e9))
            if n < 2:
                continue
            chans = []
            for info in infos:
                for run_start, _, samples in runs[info.topic]:
                    offset = int(round((start - run_start) * rate / 1e9))
                    if 0 <= offset and offset + n <= samples.size:
                        chans.append(_channel(info, samples[offset : offset + n], warnings))
                        break
            provenance = (f"mcap: {machine} t0={start / 1e9:.6f} s" + (" (truncated recording)" if truncated else ""),)
            records.append(Record(machine_id=machine, sample_rate_hz=rate, channels=tuple(chans),
                                  speed_hz=float(speed) if speed else None, provenance=provenance))
    return records


def _common_windows(per_channel: list[list[tuple[int, int]]]) -> list[tuple[int, int]]:
    """Intervals covered by every channel (the records of a machine): sorted two-pointer intersections."""
    windows = sorted(per_channel[0])
    for intervals in per_channel[1:]:
        other = sorted(intervals)
        merged, i, j = [], 0, 0
        while i < len(windows) and j < len(other):
            lo, hi = max(windows[i][0], other[j][0]), min(windows[i][1], other[j][1])
            if hi > lo:
                merged.append((lo, hi))
            if windows[i][1] < other[j][1]:
                i += 1
            else:
                j += 1
        windows = merged
    return windows


def _channel(info: _ChannelInfo, samples: np.ndarray, warnings: list[str]) -> Channel:
    family = "lateral" if info.kind.startswith("lateral") else info.kind
    unit = info.unit
    if unit is None:
        unit = SI_UNIT.get(family, "m")
        warnings.append(f"channel {info.topic!r}: no unit given, {unit} assumed")
    if family not in UNITS or unit not in UNITS[family]:
        raise RecordFormatError(f"channel {info.topic!r}: unit {unit!r} is not a {family} unit")
    name = info.topic.strip("/").split("/", 1)[-1].replace("/", "_")
    factor = UNITS[family][unit]
    return Channel(name=name, kind=info.kind, samples=samples if factor == 1.0 else samples * factor,
                   station=info.station,
                   probe_angle_rad=info.probe_angle_rad)  # type: ignore[arg-type]


# --- writing ---

def _topic(machine: str, channel: Channel) -> str:
    if channel.kind == "keyphasor":
        return f"/{machine}/keyphasor"
    return f"/{machine}/st{channel.station}/{SIGNAL_OF_KIND[channel.kind]}"


def write_mcap(
    records: Sequence[Record],
    out: str | Path | BinaryIO,
    *,
    encoding: str = "protobuf",
    compression: str = "lz4",
    block_samples: int = 1000,
    start_ns: int = 0,
    derived: bool = True,
    diagnoses: Mapping[str, Mapping[str, Any]] | None = None,
) -> None:
    """Write records in the couplingdx conventions; ``diagnoses`` (machine -> summary) go into metadata."""
    machines = [r.machine_id for r in records]
    if len(set(machines)) != len(machines):
        raise RecordFormatError(f"records of one machine would overlap in time ({machines}): write them with "
                                "separate start times, one call each")
    if encoding not in ("protobuf", "json"):
        raise RecordFormatError(f"{encoding=} must be 'protobuf' or 'json'")
    kinds = {"lz4": CompressionType.LZ4, "none": CompressionType.NONE, "zstd": CompressionType.ZSTD}
    if compression not in kinds:
        raise RecordFormatError(f"{compression=} must be one of {sorted(kinds)}")
    handle = open(out, "wb") if isinstance(out, str | Path) else out  # noqa: SIM115 - closed below
    try:
        writer = Writer(handle, compression=kinds[compression], chunk_size=CHUNK_BYTES)
        writer.start(profile="", library="couplingdx")
        if encoding == "protobuf":
            schema = writer.register_schema(WAVEFORM_SCHEMA, "protobuf", waveform_descriptor_set())
        else:
            schema = writer.register_schema(WAVEFORM_SCHEMA, "jsonschema", json.dumps(WAVEFORM_JSON_SCHEMA).encode())
        trend_schema = writer.register_schema(DERIVED_SCHEMA, "jsonschema", json.dumps(DERIVED_JSON_SCHEMA).encode())
        for record in records:
            _write_record(writer, record, schema, trend_schema, encoding, block_samples, start_ns, derived)
            meta = {"machine_id": record.machine_id}
            if record.speed_hz is not None:
                meta["speed_hz"] = repr(record.speed_hz)
            writer.add_metadata("machine", meta)
        for machine, summary in (diagnoses or {}).items():
            writer.add_metadata("diagnosis", {"machine_id": machine, **{k: str(v) for k, v in summary.items()}})
        writer.finish()
    finally:
        if isinstance(out, str | Path):
            handle.close()


def _write_record(writer: Writer, record: Record, schema: int, trend_schema: int, encoding: str, block: int,
                  start_ns: int, derived: bool) -> None:
    fs = record.sample_rate_hz
    ids = []
    for channel in record.channels:
        topic = _topic(record.machine_id, channel)
        meta = {"machine": record.machine_id, "station": "" if channel.station is None else str(channel.station),
                "kind": channel.kind, "unit": channel.unit, "sample_rate_hz": repr(fs)}
        if channel.probe_angle_rad is not None:
            meta["probe_angle_deg"] = repr(math.degrees(channel.probe_angle_rad))
        cid = writer.register_channel(topic, encoding, schema, meta)
        tid = writer.register_channel(topic + "/orders", "json", trend_schema, {"machine": record.machine_id}) \
            if derived and record.speed_hz and channel.kind != "keyphasor" else None
        ids.append((channel, cid, tid))
    for seq, first in enumerate(range(0, record.n_samples, block)):  # blocks in time order, as a recorder writes
        t = start_ns + round(first / fs * 1e9)
        for channel, cid, tid in ids:
            part = channel.samples[first : first + block]
            if encoding == "protobuf":
                data = encode_waveform_protobuf(fs, channel.unit, part, seq)
            else:
                data = json.dumps({"sample_rate_hz": fs, "unit": channel.unit, "samples": part.tolist(),
                                   "sequence": seq}).encode()
            writer.add_message(cid, log_time=t, data=data, publish_time=t, sequence=seq)
            if tid is not None:
                writer.add_message(tid, log_time=t, data=json.dumps(_trend(part, fs, record.speed_hz, first)).encode(),
                                   publish_time=t, sequence=seq)


def _trend(x: np.ndarray, fs: float, speed_hz: float | None, first: int) -> dict[str, float]:
    """1X..4X amplitude (single-sided peak) and pk-pk of one block, for Foxglove's plot panel."""
    t = (first + np.arange(x.size)) / fs
    out = {}
    for k in range(1, 5):
        basis = np.exp(-2j * math.pi * k * (speed_hz or 0.0) * t)
        out[f"amplitude_{k}x"] = float(2 * abs(np.mean((x - x.mean()) * basis)))
    out["pk_pk"] = float(np.ptp(x))
    return out
