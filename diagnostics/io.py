"""Record file formats behind one registry: ``read(src, format=None)`` sniffs the format.

Each format is a `FormatHandler` (is_format, read). Readers take a path or a binary stream, so stored
uploads are read directly. Formats: ``json`` (the couplingdx.record/1 document), ``npz`` (the same
document plus one array per channel), ``mcap`` (`diagnostics.mcap`; possibly several records) and ``csv``:

    # machine_id: k101            (optional comment lines before the header: machine_id, speed_hz)
    # speed_hz: 50.0
    time_s,st4_x:lateral_x:4:um:45,st4_y:lateral_y:4:um:135,st4_theta:torsional:4:mrad,kp:keyphasor::V
    0.000000,12.1,-3.4,0.021,0
    ...

The header's first column is the time in seconds (uniformly sampled); every other column is
``name:kind:station:unit[:probe_angle_deg]`` (station may be empty, e.g. for a keyphasor).

Measurement points (`diagnostics.points`, ``points=``): given a machine's points, a signal may name just
its point: a CSV column by the point's name or tag (``time_s,K101-DE-X,K101-DE-Y``), a JSON/NPZ channel by
``point`` (or ``name``), an MCAP topic by the point's topics or patterns (or its last segment). The point
gives kind, station, direction and unit or sensitivity; where the signal's own metadata disagrees, a
warning says so. Signals naming no point are listed in one warning and not used.

Memory is bounded for every format, and checked before anything large is allocated: ``max_samples``
(all channels of all records of the file) and ``max_channels`` limit what a read may produce, and the
file's size may not exceed what that many samples could need in any format (`ReadLimits.max_bytes`).
NPZ: the ZIP directory's entry count and size, then each member's uncompressed size (from the
directory) and its ``.npy`` header (dtype, shape) are checked before a byte is decompressed, and a
member is never decompressed past the size it declares. JSON: the separators are counted (an upper
bound of the values) before parsing, the samples after it. CSV: the header's width times the line count
is checked before the values are parsed (straight into one float array). MCAP: its chunk limits and
the running sample count.
"""

from __future__ import annotations

import csv
import io
import json
import math
import struct
import warnings
import zipfile
import zlib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np

from diagnostics.errors import RecordFormatError
from diagnostics.points import PointSet, unknown_warning
from diagnostics.records import DEFAULT_MAX_CHANNELS, DEFAULT_MAX_SAMPLES, Record

__all__ = ["FORMATS", "FormatHandler", "ReadLimits", "read", "read_all"]

Source = str | Path | BinaryIO | bytes
BYTES_PER_SAMPLE = 32
"""No format needs more than this per sample (a JSON number in full precision and its separator is <= 25)."""
SLACK_BYTES = 16 << 20
"""Allowance for everything else in a file: headers, provenance, MCAP indexes."""
MAX_DOCUMENT_BYTES = 16 << 20
"""Largest ``record_json`` member of an NPZ record (it holds no samples)."""


@dataclass(frozen=True)
class ReadLimits:
    """What one read may produce; everything beyond is refused before it is allocated."""

    max_samples: int = DEFAULT_MAX_SAMPLES
    """Most samples in all, over every channel of every record of the file."""
    max_channels: int = DEFAULT_MAX_CHANNELS
    """Most channels in one record."""

    def __post_init__(self) -> None:
        if self.max_samples < 1 or self.max_channels < 1:
            raise ValueError(f"{self.max_samples=} and {self.max_channels=} must be >= 1")

    @property
    def max_bytes(self) -> int:
        """Largest file any format could need for ``max_samples`` samples."""
        return BYTES_PER_SAMPLE * self.max_samples + SLACK_BYTES

    def check_samples(self, total: int, what: str) -> None:
        if total > self.max_samples:
            raise RecordFormatError(f"{what} holds {total} samples, over the limit of {self.max_samples} "
                                    "(max_samples): refused before reading them")

    def check_channels(self, count: int, what: str) -> None:
        if count > self.max_channels:
            raise RecordFormatError(f"{what} has {count} channels, over the limit of {self.max_channels} "
                                    "(max_channels): refused")


@dataclass(frozen=True)
class FormatHandler:
    """How to recognise and read one record format (``read`` returns every record the file holds)."""

    name: str
    is_format: Callable[[bytes], bool]
    read: Callable[[bytes, ReadLimits, PointSet], list[Record]]


NO_POINTS = PointSet()


def _map_channels(docs: list[dict[str, Any]], samples: list[np.ndarray], points: PointSet, what: str
                  ) -> tuple[list[dict[str, Any]], list[np.ndarray], list[str]]:
    """The channels of a record mapped to the machine's points (module docstring); unchanged without points."""
    if not points:
        return docs, samples, []
    out_docs, out_samples, notes, unknown = [], [], [], []
    for doc, data in zip(docs, samples, strict=True):
        label = str(doc.get("point") or doc.get("name") or "")
        own = {k: doc.get(k) for k in ("kind", "station", "unit", "probe_angle_deg")}
        resolved, disagreements = points.resolve(label, own)
        if resolved is None:
            unknown.append(label)
            continue
        notes.extend(disagreements)
        out_docs.append(resolved.doc)
        out_samples.append(data if resolved.factor == 1.0 else np.asarray(data, dtype=float) * resolved.factor)
    if unknown:
        notes.append(unknown_warning(unknown, what))
    if not out_docs:
        raise RecordFormatError(f"no signal of the record names a measurement point of the machine "
                                f"({', '.join(repr(u) for u in unknown)}; the points are "
                                f"{', '.join(p.name for p in points.points)})")
    names = [d["name"] for d in out_docs]
    if len(set(names)) != len(names):
        raise RecordFormatError(f"two signals of the record name the same point: {names}")
    return out_docs, out_samples, notes


def _record(doc: dict[str, Any], samples: list[np.ndarray] | None, points: PointSet, what: str) -> Record:
    """`Record.from_json_dict`, after mapping the channels to points when there are points."""
    if not points:
        return Record.from_json_dict(doc, samples=samples)
    channels = doc.get("channels")
    if not isinstance(channels, list) or not all(isinstance(c, dict) for c in channels):
        raise RecordFormatError("channels must be a list of objects")
    if samples is None:
        try:
            samples = [np.array(c["samples"], dtype=float) for c in channels]
        except (KeyError, TypeError, ValueError, OverflowError):
            raise RecordFormatError("every channel needs samples, a list of numbers") from None
    docs, samples, notes = _map_channels(channels, samples, points, what)
    return Record.from_json_dict({**doc, "channels": docs}, samples=samples, warnings=notes)


def _is_json(head: bytes) -> bool:
    return head.lstrip()[:1] == b"{"


def _is_npz(head: bytes) -> bool:
    return head[:4] == b"PK\x03\x04"


def _is_csv(head: bytes) -> bool:
    text = head.decode("utf-8", errors="replace")
    lines = [line for line in text.splitlines() if line and not line.startswith("#")]
    return bool(lines) and lines[0].split(",")[0].strip().lower() in ("time_s", "t_s", "time")


def _is_mcap(head: bytes) -> bool:
    return head[:8] == b"\x89MCAP0\r\n"


# --- JSON ---

def _read_json(data: bytes, limits: ReadLimits, points: PointSet = NO_POINTS) -> list[Record]:
    separators = data.count(b",")
    if separators > limits.max_samples + 64 * limits.max_channels + 100_000:
        raise RecordFormatError(f"the JSON record has {separators} separators, more than max_samples="
                                f"{limits.max_samples} samples can need: refused before parsing")
    try:
        doc = json.loads(data)
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise RecordFormatError(f"record is not valid JSON: {exc}") from None
    except RecursionError:
        raise RecordFormatError("record JSON is nested too deeply") from None
    channels = doc.get("channels") if isinstance(doc, dict) else None
    if isinstance(channels, list):
        limits.check_channels(len(channels), "the JSON record")
        limits.check_samples(sum(len(c["samples"]) for c in channels
                                 if isinstance(c, dict) and isinstance(c.get("samples"), list)), "the JSON record")
    return [_record(doc, None, points, "channels")]


# --- NPZ ---

def _check_zip_directory(data: bytes, limits: ReadLimits) -> None:
    """Refuse a ZIP whose central directory is larger than a record's NPZ can need, before zipfile parses it
    (it builds an object per entry, whatever the end record claims)."""
    end = data.rfind(b"PK\x05\x06", max(0, len(data) - 65_557))
    if end < 0 or end + 22 > len(data):
        raise RecordFormatError("NPZ record is corrupt or truncated: no ZIP end-of-directory record")
    entries, size = struct.unpack_from("<HI", data, end + 10)
    locator = end - 20
    if (entries == 0xFFFF or size == 0xFFFFFFFF) and locator >= 0 and data[locator : locator + 4] == b"PK\x06\x07":
        (offset,) = struct.unpack_from("<Q", data, locator + 8)
        if offset + 56 > len(data) or data[offset : offset + 4] != b"PK\x06\x06":
            raise RecordFormatError("NPZ record is corrupt or truncated: bad ZIP64 end-of-directory record")
        entries, size = struct.unpack_from("<QQ", data, offset + 32)
    most = limits.max_channels + 16
    if entries > most or size > 1024 * most:
        raise RecordFormatError(f"the NPZ record's ZIP directory declares {entries} members in {size} bytes, more "
                                f"than a record of at most max_channels={limits.max_channels} channels has: refused")


def _npy_header(member: Any) -> tuple[np.dtype[Any], tuple[int, ...], int]:
    """dtype, shape and header length of the ``.npy`` stream ``member``, reading only its header."""
    version = np.lib.format.read_magic(member)
    if version == (1, 0):
        shape, _, dtype = np.lib.format.read_array_header_1_0(member)
    elif version in ((2, 0), (3, 0)):
        shape, _, dtype = np.lib.format.read_array_header_2_0(member)
    else:
        raise ValueError(f".npy format version {version} is not supported")
    return dtype, shape, member.tell()


def _npz_member(zf: zipfile.ZipFile, info: zipfile.ZipInfo, *, kinds: str, max_items: int,
                max_bytes: int) -> np.ndarray:
    """One 0-d or 1-D array member, refused before decompression if its header or directory entry says it is
    larger than ``max_items`` items or ``max_bytes``, or of a dtype kind not in ``kinds``; never decompressed
    past its size."""
    with zf.open(info) as member:
        dtype, shape, header = _npy_header(member)
        if dtype.kind not in kinds or dtype.hasobject or len(shape) > 1:
            raise RecordFormatError(f"NPZ member {info.filename!r} holds {dtype.str} of shape {shape}: a 1-D "
                                    "array of numbers is needed")
        count = math.prod(shape)
        size = count * dtype.itemsize
        if count > max_items or size > max_bytes:
            allowed = min(max_items, max_bytes // max(dtype.itemsize, 1))
            raise RecordFormatError(f"NPZ member {info.filename!r} declares {count} items of {dtype.itemsize} bytes, "
                                    f"more than the {allowed} allowed: refused before decompressing it")
        if info.file_size != header + size:
            raise RecordFormatError(f"NPZ member {info.filename!r}: the ZIP directory says {info.file_size} bytes, "
                                    f"its .npy header {header + size}: corrupt")
        raw = member.read(size)
    if len(raw) != size:
        raise RecordFormatError(f"NPZ member {info.filename!r} is truncated")
    return np.frombuffer(raw, dtype=dtype).reshape(shape)


def _read_npz(data: bytes, limits: ReadLimits, points: PointSet = NO_POINTS) -> list[Record]:
    _check_zip_directory(data, limits)
    try:
        with zipfile.ZipFile(io.BytesIO(data)) as zf:
            members = {info.filename: info for info in zf.infolist()}
            info = members.get("record_json.npy")
            if info is None:
                raise RecordFormatError("NPZ file has no 'record_json' member: not a couplingdx record")
            text = _npz_member(zf, info, kinds="U", max_items=1, max_bytes=MAX_DOCUMENT_BYTES)
            doc = json.loads(str(text))
            if not isinstance(doc, dict) or not isinstance(doc.get("channels", []), list):
                raise RecordFormatError("NPZ 'record_json' is not a record document")
            n = len(doc.get("channels", []))
            limits.check_channels(n, "the NPZ record")
            names = [f"samples_{k}.npy" for k in range(n)]
            missing = [name for name in names if name not in members]
            if missing:
                raise RecordFormatError(f"NPZ record lacks the member {missing[0][:-4]!r} of channel "
                                        f"{names.index(missing[0])}")
            left = limits.max_samples
            samples = []
            for name in names:
                arr = _npz_member(zf, members[name], kinds="fiu", max_items=left, max_bytes=8 * left)
                left -= arr.size
                samples.append(arr)
    except RecordFormatError:
        raise
    except RecursionError:
        raise RecordFormatError("NPZ 'record_json' is nested too deeply") from None
    except (zipfile.BadZipFile, ValueError, KeyError, OSError, EOFError, TypeError, NotImplementedError,
            RuntimeError, zlib.error, struct.error) as exc:
        raise RecordFormatError(f"NPZ record is corrupt or truncated: {exc}") from None
    return [_record(doc, samples, points, "channels")]


# --- CSV ---

def _read_csv(data: bytes, limits: ReadLimits, points: PointSet = NO_POINTS) -> list[Record]:
    meta: dict[str, str] = {}
    pos, header = 0, None
    while pos < len(data):  # comment lines, then the header: the rest is numbers only
        end = data.find(b"\n", pos)
        end = len(data) if end < 0 else end + 1
        try:
            line = data[pos:end].decode("utf-8").strip()
        except UnicodeDecodeError as exc:
            raise RecordFormatError(f"CSV record is not UTF-8 text: {exc}") from None
        pos = end
        if line.startswith("#"):
            key, _, value = line[1:].partition(":")
            meta[key.strip()] = value.strip()
        elif line:
            header = next(csv.reader([line]))
            break
    if header is None or len(header) < 2:
        raise RecordFormatError("CSV record has no header of time_s and at least one channel")
    width = len(header)
    limits.check_channels(width - 1, "the CSV record")
    lines = data.count(b"\n", pos) + (not data.endswith(b"\n"))
    limits.check_samples(lines * (width - 1), "the CSV record (by its lines)")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # "input contained no data": answered below
            table = np.loadtxt(io.BytesIO(data[pos:]), delimiter=",", comments="#", ndmin=2, encoding="utf-8")
    except UnicodeDecodeError as exc:
        raise RecordFormatError(f"CSV record is not UTF-8 text: {exc}") from None
    except ValueError as exc:
        text = str(exc).split(";")[0]
        if "could not convert" in text:
            raise RecordFormatError(f"CSV record has a value that is not a number ({text})") from None
        raise RecordFormatError(f"CSV record: {text} (the header has {width} columns)") from None
    if table.shape[0] < 2:
        raise RecordFormatError("CSV record has no data rows (a header and at least two rows are needed)")
    if table.shape[1] != width:
        raise RecordFormatError(f"CSV rows have {table.shape[1]} columns, the header has {width}")
    t = table[:, 0]
    dt = np.diff(t)
    if not np.all(np.isfinite(t)) or np.any(dt <= 0) or np.max(np.abs(dt - dt.mean())) > 1e-3 * dt.mean():
        raise RecordFormatError("CSV column time_s must increase uniformly (a constant sample interval)")
    channels = []
    for k, column in enumerate(header[1:], start=1):
        parts = column.split(":")
        if points and len(parts) == 1:
            channels.append({"name": column.strip()})
            continue
        if len(parts) not in (4, 5):
            raise RecordFormatError(
                f"CSV column {k + 1} header {column!r} must be name:kind:station:unit[:probe_angle_deg]"
                + ("" if points else ", or name a measurement point of the machine (register its points)"))
        name, kind, station, unit = parts[:4]
        try:
            doc = {"name": name, "kind": kind, "unit": unit, "station": int(station) if station else None}
            if len(parts) == 5 and parts[4]:
                doc["probe_angle_deg"] = float(parts[4])
        except ValueError:
            raise RecordFormatError(f"CSV column {k + 1} header {column!r}: station and angle must be numbers") \
                from None
        channels.append(doc)
    speed = meta.get("speed_hz")
    try:
        speed_hz = float(speed) if speed not in (None, "", "null") else None
    except ValueError:
        raise RecordFormatError(f"CSV comment speed_hz={speed!r} is not a number") from None
    doc = {"machine_id": meta.get("machine_id", ""), "sample_rate_hz": 1.0 / float(dt.mean()),
           "speed_hz": speed_hz, "channels": channels}
    return [_record(doc, [table[:, k] for k in range(1, width)], points, "CSV column(s)")]


# --- MCAP ---

def _read_mcap(data: bytes, limits: ReadLimits, points: PointSet = NO_POINTS) -> list[Record]:
    from diagnostics.mcap import read_mcap

    return list(read_mcap(data, max_samples=limits.max_samples, max_channels=limits.max_channels,
                          points=points).records)


FORMATS: dict[str, FormatHandler] = {
    "mcap": FormatHandler("mcap", _is_mcap, _read_mcap),
    "json": FormatHandler("json", _is_json, _read_json),
    "npz": FormatHandler("npz", _is_npz, _read_npz),
    "csv": FormatHandler("csv", _is_csv, _read_csv),
}


def _bytes(src: Source, limit: int) -> bytes:
    """The file's bytes, refusing one larger than ``limit`` before reading it."""
    if isinstance(src, bytes):
        data = src
    elif isinstance(src, str | Path):
        try:
            with open(src, "rb") as handle:
                size = handle.seek(0, io.SEEK_END)
                if size > limit:
                    data = b""
                else:
                    handle.seek(0)
                    data = handle.read()
        except OSError as exc:
            raise RecordFormatError(f"cannot read record {str(src)!r}: {exc.strerror}") from None
        if size > limit:
            raise RecordFormatError(f"the record file is {size} bytes, more than {limit} bytes (what max_samples "
                                    "samples can need): refused")
        return data
    else:
        data = src.read(limit + 1)
    if len(data) > limit:
        raise RecordFormatError(f"the record file is over {limit} bytes (what max_samples samples can need): "
                                "refused")
    return data


def read(src: Source, format: str | None = None, *, max_samples: int = DEFAULT_MAX_SAMPLES,
         max_channels: int = DEFAULT_MAX_CHANNELS, points: PointSet = NO_POINTS) -> Record:
    """Read the one record of a file (path, bytes or binary stream); sniff the format unless ``format`` names it."""
    records = read_all(src, format, max_samples=max_samples, max_channels=max_channels, points=points)
    if len(records) != 1:
        raise RecordFormatError(f"the file holds {len(records)} records (machines or time windows): read them all")
    return records[0]


def read_all(src: Source, format: str | None = None, *, max_samples: int = DEFAULT_MAX_SAMPLES,
             max_channels: int = DEFAULT_MAX_CHANNELS, points: PointSet = NO_POINTS) -> list[Record]:
    """Read every record of a file; MCAP files hold one per machine and contiguous time window.

    ``max_samples`` bounds the samples of the whole file (every channel of every record) and
    ``max_channels`` the channels of one record; both are checked before the samples are allocated.
    ``points`` are the machine's measurement points, which the record's signals may name (module docstring).
    """
    limits = ReadLimits(max_samples=max_samples, max_channels=max_channels)
    if format is not None and format not in FORMATS:
        raise RecordFormatError(f"unknown record format {format!r}: supported are {', '.join(FORMATS)}")
    data = _bytes(src, limits.max_bytes)
    if not data or data.isspace():
        raise RecordFormatError("the record file is empty")
    if format is not None:
        return FORMATS[format].read(data, limits, points)
    for handler in FORMATS.values():
        if handler.is_format(data[:4096]):
            return handler.read(data, limits, points)
    raise RecordFormatError(f"unrecognised record format: supported are {', '.join(FORMATS)} (see the README)")
