"""Read MCAP recordings into records: every message decoded by its own schema, every anomaly a warning.

Records are read in file order (a truncated recording still yields its complete blocks) with every
chunk's CRC validated. A chunk whose CRC fails or that does not decompress is dropped with a warning
(its blocks leave a gap); a chunk declaring more than ``max_chunk_bytes`` uncompressed is refused before
it is decompressed; more than ``max_samples`` samples in all are refused before they are allocated.
Each channel's messages are decoded by the layout its schema gives (`diagnostics.mcap.protobuf`,
``ros2``, ``jsonblocks``): a block's first-sample time is its time field when it has one, else its
``log_time``; its rate is its own, else the channel metadata's, else inferred from the blocks' times.
Every exception the reader can raise becomes one `RecordFormatError`.
"""

from __future__ import annotations

import io
import math
import struct
from collections import Counter
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np
from mcap.reader import SeekingReader
from mcap.records import Channel as McapChannel
from mcap.records import Chunk, Message, Metadata, Schema
from mcap.stream_reader import StreamReader, breakup_chunk

from diagnostics.errors import RecordFormatError
from diagnostics.mcap.assemble import ChannelBlocks, assemble
from diagnostics.mcap.conventions import DERIVED_SCHEMA, MAX_CHUNK_BYTES, MAX_PREALLOCATED_SAMPLES, parse_topic
from diagnostics.mcap.jsonblocks import JsonDecoder, JsonLayout, json_layout
from diagnostics.mcap.protobuf import ProtobufDecoder, SchemaError, protobuf_layout
from diagnostics.mcap.ros2 import Ros2Decoder, ros2_layout
from diagnostics.points import PointSet, unknown_warning
from diagnostics.records import (
    CHANNEL_KINDS,
    DEFAULT_MAX_CHANNELS,
    DEFAULT_MAX_SAMPLES,
    MAX_SAMPLE_RATE_HZ,
    MIN_SAMPLE_RATE_HZ,
    Record,
)

__all__ = ["McapContents", "decoder_for", "read_mcap"]


@dataclass(frozen=True)
class McapContents:
    """What an MCAP file held: one record per machine and contiguous time window, and all the warnings."""

    records: tuple[Record, ...]
    warnings: tuple[str, ...]
    truncated: bool
    metadata: Mapping[str, Mapping[str, str]]


class _Damaged(Exception):
    """A chunk that cannot be used (CRC mismatch, undecompressable, malformed inside): dropped, not fatal."""


def decoder_for(topic: str, encoding: str, schema: Schema | None) -> Any:
    """The decoder of a channel's messages: ``decoder(data) -> (samples, rate_hz, unit, time_ns, sequence)``."""
    try:
        if schema is None:
            if encoding == "json":
                return JsonDecoder(JsonLayout(schema=""))
        elif encoding == "protobuf" and schema.encoding == "protobuf":
            return ProtobufDecoder(protobuf_layout(schema.name, bytes(schema.data)))
        elif encoding == "json" and schema.encoding in ("jsonschema", ""):
            return JsonDecoder(json_layout(schema.name, bytes(schema.data)))
        elif encoding == "cdr" and schema.encoding == "ros2msg":
            return Ros2Decoder(ros2_layout(schema.name, bytes(schema.data).decode()))
    except (SchemaError, UnicodeDecodeError) as exc:
        raise RecordFormatError(f"channel {topic!r}: {exc}") from None
    name = f"{schema.name!r} ({schema.encoding or 'no encoding'})" if schema is not None else "no schema"
    raise RecordFormatError(f"channel {topic!r}: unsupported schema {name} with message encoding {encoding!r} "
                            "(protobuf, ros2msg/cdr and JSON are read)")


class _Reading:
    """The state of one read: schemas, channels and their blocks, metadata, warnings, the sample count."""

    def __init__(self, max_samples: int, max_channels: int, expected_blocks: Mapping[int, int],
                 hint_cap: int, points: PointSet | None = None) -> None:
        self.points = points or PointSet()
        self.unknown_topics: list[str] = []
        self.schemas: dict[int, Schema] = {}
        self.channels: dict[int, ChannelBlocks | None] = {}
        self.metadata: dict[str, dict[str, str]] = {}
        self.machines: dict[str, dict[str, str]] = {}
        self.warnings: list[str] = []
        self.per_machine: Counter[str] = Counter()
        self.max_samples, self.max_channels = max_samples, max_channels
        self.expected_blocks, self.hint_cap = expected_blocks, min(hint_cap, max_samples)
        self.total = 0

    def take(self, item: Any) -> None:
        if type(item) is Message:
            self.take_message(item)
        elif isinstance(item, Schema):
            self.schemas[item.id] = item
        elif isinstance(item, McapChannel):
            if item.id not in self.channels:
                info = self.channel(item, self.schemas.get(item.schema_id))
                if info is not None:
                    info.expected_blocks = self.expected_blocks.get(item.id, 0)
                    info.hint_cap = self.hint_cap
                self.channels[item.id] = info
        elif isinstance(item, Metadata):
            self.metadata[item.name] = dict(item.metadata)
            if item.name == "machine" and "machine_id" in item.metadata:
                self.machines[item.metadata["machine_id"]] = dict(item.metadata)

    def channel(self, channel: McapChannel, schema: Schema | None) -> ChannelBlocks | None:
        meta = channel.metadata or {}
        if schema is not None and schema.name == DERIVED_SCHEMA:
            return None
        if self.points:
            return self.point_channel(channel, schema, meta)
        try:
            machine, station, kind = parse_topic(channel.topic)
        except ValueError:
            if not (meta.get("machine") and meta.get("kind")):
                self.warnings.append(f"channel {channel.topic!r} ({schema.name if schema else 'no schema'}) follows "
                                     "no waveform convention (topic, or machine and kind metadata): skipped")
                return None
            machine, station, kind = meta["machine"], None, meta["kind"]
        kind = meta.get("kind", kind)
        if kind not in CHANNEL_KINDS:
            raise RecordFormatError(f"channel {channel.topic!r}: kind={kind!r} must be one of {CHANNEL_KINDS}")
        if meta.get("station"):
            station = int(meta["station"])
        angle, rate = meta.get("probe_angle_deg"), meta.get("sample_rate_hz")
        if angle and not math.isfinite(float(angle)):
            raise ValueError(f"channel {channel.topic!r}: probe_angle_deg={angle!r} is not finite")
        if rate:
            _check_rate(float(rate), f"channel {channel.topic!r}: metadata sample_rate_hz")
        machine = self._counted(meta.get("machine", machine))
        return ChannelBlocks(topic=channel.topic, machine=machine, station=station, kind=kind,
                             unit=meta.get("unit"), probe_angle_rad=math.radians(float(angle)) if angle else None,
                             rate_hz=float(rate) if rate else None,
                             decode=decoder_for(channel.topic, channel.message_encoding, schema))

    def _counted(self, machine: str) -> str:
        """Count one more channel of ``machine``; refuse the file past `max_channels` of one machine."""
        self.per_machine[machine] += 1
        if self.per_machine[machine] > self.max_channels:
            raise RecordFormatError(f"machine {machine!r} has more channels than the limit of {self.max_channels} "
                                    "(max_channels): refused")
        return machine

    def point_channel(self, channel: McapChannel, schema: Schema | None, meta: Mapping[str, str]
                      ) -> ChannelBlocks | None:
        """The channel as the machine's measurement point it carries (by topic), or None (listed as unknown)."""
        point = self.points.for_topic(channel.topic)
        if point is None:
            self.unknown_topics.append(channel.topic)
            return None
        try:
            machine, station, kind = parse_topic(channel.topic)
            own: dict[str, Any] = {"kind": kind, "station": station}
        except ValueError:
            machine, own = "", {}
        own.update({k: meta[k] for k in ("kind", "station", "unit", "probe_angle_deg") if meta.get(k)})
        resolved, notes = self.points.resolve(channel.topic, own, point=point)
        assert resolved is not None
        self.warnings.extend(notes)
        rate = meta.get("sample_rate_hz")
        if rate:
            _check_rate(float(rate), f"channel {channel.topic!r}: metadata sample_rate_hz")
        machine = self._counted(meta.get("machine", machine))
        return ChannelBlocks(topic=channel.topic, machine=machine, station=point.station, kind=point.kind,
                             unit=None, probe_angle_rad=point.probe_angle_rad,
                             rate_hz=float(rate) if rate else None,
                             decode=decoder_for(channel.topic, channel.message_encoding, schema),
                             point_name=point.name, point_factor=point.factor,
                             point_unit="V" if point.sensitivity is not None else (point.unit or resolved.doc["unit"]))

    def take_message(self, item: Message) -> None:
        info = self.channels.get(item.channel_id)
        if info is None:
            if item.channel_id not in self.channels:
                raise ValueError(f"message on unknown channel {item.channel_id}")
            return
        try:
            samples, rate, unit, time_ns, sequence = info.decode(item.data)
            if rate is not None and rate != info.checked_rate_hz:
                _check_rate(rate, "sample rate")
                info.checked_rate_hz = rate
            if unit is not None and not isinstance(unit, str):
                raise ValueError(f"unit {unit!r} is not text")
        except (ValueError, TypeError, KeyError, IndexError, struct.error) as exc:
            raise RecordFormatError(f"channel {info.topic!r}: message {item.sequence} cannot be decoded: {exc}") \
                from None
        if unit and info.unit is None:
            info.unit = unit
            if info.point_unit is not None and unit != info.point_unit:
                self.warnings.append(f"signal {info.topic!r} (point {info.point_name!r}): its blocks say unit {unit}, "
                                     f"the point {info.point_unit}: read as {info.point_unit}")
        if time_ns is None:
            time_ns = item.log_time
            info.log_timed = True
        size = samples.size
        self.total += size
        if self.total > self.max_samples:
            raise RecordFormatError(f"the recording holds more samples than the limit of {self.max_samples} "
                                    "(max_samples): refused before reading them")
        end = info.filled + size
        if end > info.samples.size:
            _grow(info, end, size)
        info.samples[info.filled : end] = samples
        info.filled = end
        info.times_ns.append(time_ns)
        info.sizes.append(size)
        info.rates_hz.append(rate or info.rate_hz)
        info.sequences.append(sequence)


def _check_rate(rate: Any, what: str) -> None:
    if not (isinstance(rate, int | float) and math.isfinite(rate) and MIN_SAMPLE_RATE_HZ <= rate <= MAX_SAMPLE_RATE_HZ):
        raise ValueError(f"{what} {rate!r} Hz is not within {MIN_SAMPLE_RATE_HZ:g} Hz-{MAX_SAMPLE_RATE_HZ / 1e6:g} MHz")


def _grow(info: ChannelBlocks, end: int, block: int) -> None:
    """Make room for samples up to ``end``: at the first block, as many as the file's statistics promise."""
    if info.filled == 0:  # np.empty, not resize: numpy advises huge pages only for fresh allocations
        hint = min(info.expected_blocks * block, info.hint_cap, MAX_PREALLOCATED_SAMPLES)
        try:
            info.samples = np.empty(max(end, hint, 4096))
        except MemoryError:  # a strict overcommit policy refuses the reservation: grow instead
            info.samples = np.empty(max(end, 4096))
    else:
        info.samples.resize(max(end, 2 * info.samples.size), refcheck=False)


def _open(src: str | Path | BinaryIO | bytes) -> BinaryIO:
    if isinstance(src, bytes):
        return io.BytesIO(src)
    if isinstance(src, str | Path):
        try:
            return open(src, "rb")  # noqa: SIM115 - closed by the caller
        except OSError as exc:
            raise RecordFormatError(f"cannot read {str(src)!r}: {exc.strerror}") from None
    return src


def read_mcap(src: str | Path | BinaryIO | bytes, *, max_chunk_bytes: int = MAX_CHUNK_BYTES,
              max_gap_samples: float = 0.5, data_section_crc: bool = False, max_samples: int = DEFAULT_MAX_SAMPLES,
              max_channels: int = DEFAULT_MAX_CHANNELS, points: PointSet | None = None) -> McapContents:
    """Read every record of an MCAP file (or stream, or bytes); see the module docstring for the rules.

    ``points``: the machine's measurement points; topics are then mapped to them (`PointSet.for_topic`) and
    topics that carry none are listed in a warning and not read.

    Every chunk's CRC is validated (as the mcap library's indexed reader does); ``data_section_crc``
    also validates the CRC of the whole data section, which costs a second pass over the bytes and is
    the only check an unchunked file has. ``max_samples`` bounds the samples of all channels together,
    ``max_channels`` a machine's channels.
    """
    stream = _open(src)
    truncated = started = False
    chunks = dropped = 0
    reading = _Reading(max_samples, max_channels, *_message_counts(stream, max_chunk_bytes), points=points)
    try:
        reader = StreamReader(stream, emit_chunks=True, validate_crcs=data_section_crc,
                              record_size_limit=max_chunk_bytes)
        take_message = reading.take_message
        for record in reader.records:
            started = True
            if isinstance(record, Chunk):
                chunks += 1
                try:
                    inner: Iterable[Any] = _chunk_records(record, max_chunk_bytes)
                except _Damaged as exc:
                    dropped += 1
                    reading.warnings.append(
                        f"chunk {chunks} (blocks logged {record.message_start_time / 1e9:.6f}-"
                        f"{record.message_end_time / 1e9:.6f} s) is damaged ({exc}): dropped, its blocks leave a gap")
                    continue
            else:
                inner = (record,)
            for item in inner:
                if type(item) is Message:
                    take_message(item)
                else:
                    reading.take(item)
    except RecordFormatError:
        raise
    except Exception as exc:  # noqa: BLE001 - every failure of the reader or a decoder becomes one clear message
        name = type(exc).__name__
        if name == "EndOfFile" and started:
            truncated = True
            reading.warnings.insert(0, f"the recording is truncated ({name}): its complete blocks are kept")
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
    if reading.unknown_topics:
        reading.warnings.append(unknown_warning(reading.unknown_topics, "MCAP topic(s)"))
    try:
        records = assemble(reading.channels, reading.machines, reading.warnings, truncated, max_gap_samples)
    except RecordFormatError:
        raise
    except (TypeError, ValueError, OverflowError, ZeroDivisionError) as exc:
        raise RecordFormatError(f"MCAP blocks are inconsistent: {type(exc).__name__}: {exc}") from None
    if not records:
        if chunks and dropped == chunks:
            raise RecordFormatError(f"corrupt MCAP file: all of its {chunks} chunks are damaged (the last: "
                                    f"{reading.warnings[-1]})")
        if truncated:
            raise RecordFormatError("the MCAP recording is truncated before its first complete block")
        raise RecordFormatError("the MCAP file holds no waveform blocks in the couplingdx conventions")
    return McapContents(records=tuple(records), warnings=tuple(reading.warnings), truncated=truncated,
                        metadata=reading.metadata)


def _chunk_records(chunk: Chunk, limit: int) -> list[Any]:
    """The records of a chunk, its CRC validated; `_Damaged` if it cannot be used."""
    data = _decompressed(chunk, limit)
    try:
        return breakup_chunk(data, validate_crc=True)
    except Exception as exc:  # noqa: BLE001 - whatever is wrong inside, the chunk is unusable
        raise _Damaged(f"{type(exc).__name__}: {exc}") from None


def _decompressed(chunk: Chunk, limit: int) -> Chunk:
    """The chunk with its records decompressed, refusing to produce more than ``limit`` bytes.

    The declared uncompressed size is checked against the limit first, and the decompressors are capped at
    one byte more than it declares, so a chunk that lies about its size cannot expand past the limit either.
    (Capping at the declared size rather than at the limit also spares lz4 a limit-sized output buffer.)
    A chunk that decompresses to less than it declares, or not at all, is `_Damaged`.
    """
    if chunk.uncompressed_size > limit:
        raise RecordFormatError(f"MCAP chunk declares {chunk.uncompressed_size} uncompressed bytes, more than the "
                                f"limit of {limit}: refused")
    try:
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
            raise RecordFormatError(f"MCAP chunk compression {chunk.compression!r} is not supported (lz4, zstd, "
                                    "none)")
    except RecordFormatError:
        raise
    except Exception as exc:  # noqa: BLE001 - lz4 and zstandard raise their own types for corrupt frames
        raise _Damaged(f"it does not decompress: {type(exc).__name__}: {exc}") from None
    if len(data) > chunk.uncompressed_size:
        raise RecordFormatError(f"MCAP chunk expands past the {chunk.uncompressed_size} bytes it declares: corrupt, "
                                "refused")
    if len(data) != chunk.uncompressed_size:
        raise _Damaged(f"it decompresses to {len(data)} bytes, not the {chunk.uncompressed_size} it declares")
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
