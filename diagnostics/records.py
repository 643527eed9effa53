"""Record and Channel: a measured (or synthesised) vibration record, the shared data model.

Array convention: each channel holds one 1-D float64 array of samples, read-only, in SI units (m for
lateral displacement, rad for torsional angle, V for a keyphasor); every channel of a record shares the
record's sample rate and length. Units are converted to SI once, at the edge (`from_json_dict`).

JSON shape (``couplingdx.record/1``)::

    {"schema": "couplingdx.record/1", "machine_id": "k101", "sample_rate_hz": 8000.0, "speed_hz": 50.0 | null,
     "channels": [{"name": "st4_x", "station": 4, "kind": "lateral_x", "unit": "m", "probe_angle_deg": 0.0,
                   "samples": [...]}, ...],
     "provenance": ["..."]}

NPZ: the same document without samples as a 0-d string array ``record_json`` plus one float64 array
``samples_<k>`` per channel (no pickle).
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np

from diagnostics.errors import RecordFormatError

__all__ = ["CHANNEL_KINDS", "RECORD_SCHEMA", "UNITS", "Channel", "Record", "read_record", "write_record"]

RECORD_SCHEMA = "couplingdx.record/1"
ChannelKind = Literal["lateral_x", "lateral_y", "torsional", "keyphasor"]
CHANNEL_KINDS: tuple[str, ...] = ("lateral_x", "lateral_y", "torsional", "keyphasor")
UNITS: Mapping[str, Mapping[str, float]] = {
    "lateral": {"m": 1.0, "um": 1e-6, "mm": 1e-3, "mil": 25.4e-6},
    "torsional": {"rad": 1.0, "mrad": 1e-3, "deg": math.pi / 180.0},
    "keyphasor": {"V": 1.0, "1": 1.0},
}
SI_UNIT = {"lateral": "m", "torsional": "rad", "keyphasor": "V"}


def _family(kind: str) -> str:
    return "lateral" if kind.startswith("lateral") else kind


@dataclass(frozen=True)
class Channel:
    """One sensor signal: ``samples`` (n,) in SI units, read-only.

    The samples are copied on entry unless they already are a read-only float64 array (which is then
    shared: nobody can change it), so readers can hand over freshly built arrays without a copy.
    """

    name: str
    kind: ChannelKind
    samples: np.ndarray
    station: int | None = None
    probe_angle_rad: float | None = None
    """Direction of a lateral probe from the vertical x axis towards y."""

    def __post_init__(self) -> None:
        if self.kind not in CHANNEL_KINDS:
            raise RecordFormatError(f"channel {self.name!r}: kind={self.kind!r} must be one of {CHANNEL_KINDS}")
        given = self.samples
        shared = isinstance(given, np.ndarray) and given.dtype == np.float64 and not given.flags.writeable
        try:
            arr = given if shared else np.array(given, dtype=float)
        except (TypeError, ValueError):
            raise RecordFormatError(f"channel {self.name!r}: samples must be numbers") from None
        if arr.ndim != 1:
            raise RecordFormatError(f"channel {self.name!r}: samples must be 1-D, got shape {arr.shape}")
        if arr.size == 0:
            raise RecordFormatError(f"channel {self.name!r} has no samples")
        if not np.isfinite(arr).all():
            bad = int(np.count_nonzero(~np.isfinite(arr)))
            raise RecordFormatError(f"channel {self.name!r}: {bad} samples are NaN or infinite")
        arr.setflags(write=False)
        object.__setattr__(self, "samples", arr)

    @property
    def unit(self) -> str:
        return SI_UNIT[_family(self.kind)]


@dataclass(frozen=True)
class Record:
    """A vibration record: channels sampled together at ``sample_rate_hz``; ``speed_hz`` if known."""

    machine_id: str
    sample_rate_hz: float
    channels: tuple[Channel, ...]
    speed_hz: float | None = None
    provenance: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        if not (math.isfinite(self.sample_rate_hz) and self.sample_rate_hz > 0):
            raise RecordFormatError(f"sample_rate_hz={self.sample_rate_hz} must be a finite number > 0")
        if self.speed_hz is not None and not (math.isfinite(self.speed_hz) and self.speed_hz > 0):
            raise RecordFormatError(f"speed_hz={self.speed_hz} must be a finite number > 0 or null")
        if not self.channels:
            raise RecordFormatError("the record has no channels")
        lengths = {c.name: c.samples.size for c in self.channels}
        if len(set(lengths.values())) > 1:
            raise RecordFormatError(f"channels have different lengths: {lengths}")
        names = [c.name for c in self.channels]
        if len(set(names)) != len(names):
            raise RecordFormatError(f"channel names repeat: {names}")

    @property
    def n_samples(self) -> int:
        return self.channels[0].samples.size if self.channels else 0

    @property
    def duration_s(self) -> float:
        return self.n_samples / self.sample_rate_hz

    def channel(self, name: str) -> Channel:
        for c in self.channels:
            if c.name == name:
                return c
        raise KeyError(f"record has no channel {name!r}")

    def to_json_dict(self, *, samples: bool = True) -> dict[str, Any]:
        """The ``couplingdx.record/1`` document (SI units)."""
        channels = []
        for c in self.channels:
            doc: dict[str, Any] = {"name": c.name, "station": c.station, "kind": c.kind, "unit": c.unit}
            if c.probe_angle_rad is not None:
                doc["probe_angle_deg"] = math.degrees(c.probe_angle_rad)
            if samples:
                doc["samples"] = c.samples.tolist()
            channels.append(doc)
        return {"schema": RECORD_SCHEMA, "machine_id": self.machine_id, "sample_rate_hz": self.sample_rate_hz,
                "speed_hz": self.speed_hz, "channels": channels, "provenance": list(self.provenance)}

    @classmethod
    def from_json_dict(cls, doc: Mapping[str, Any], *, samples: list[np.ndarray] | None = None) -> Record:
        """Parse a record document, converting units to SI; ``samples`` overrides the documents' samples."""
        if not isinstance(doc, Mapping):
            raise RecordFormatError("a record must be a JSON object")
        try:
            raw_channels = doc["channels"]
            channels = []
            for k, c in enumerate(raw_channels):
                kind = c.get("kind")
                if kind not in CHANNEL_KINDS:
                    raise RecordFormatError(f"channels[{k}].kind={kind!r} must be one of {CHANNEL_KINDS}")
                family = _family(kind)
                unit = c.get("unit", SI_UNIT[family])
                if unit not in UNITS[family]:
                    raise RecordFormatError(
                        f"channels[{k}].unit={unit!r} is not a {family} unit ({', '.join(UNITS[family])})")
                try:
                    data = samples[k] if samples is not None else np.asarray(c["samples"], dtype=float)
                except (TypeError, ValueError):
                    raise RecordFormatError(f"channels[{k}].samples must be a list of numbers") from None
                angle = c.get("probe_angle_deg")
                if angle is not None and not math.isfinite(float(angle)):
                    raise RecordFormatError(f"channels[{k}].probe_angle_deg={angle!r} must be finite")
                station = c.get("station")
                channels.append(Channel(
                    name=str(c.get("name", f"ch{k}")), kind=kind, samples=np.asarray(data, float) * UNITS[family][unit],
                    station=None if station is None else int(station),
                    probe_angle_rad=None if angle is None else math.radians(float(angle)),
                ))
            speed = doc.get("speed_hz")
            return cls(machine_id=str(doc.get("machine_id", "")), sample_rate_hz=float(doc["sample_rate_hz"]),
                       channels=tuple(channels), speed_hz=None if speed is None else float(speed),
                       provenance=tuple(str(p) for p in doc.get("provenance", ())))
        except RecordFormatError:
            raise
        except (KeyError, TypeError, ValueError, AttributeError, OverflowError) as exc:
            raise RecordFormatError(f"malformed record: {type(exc).__name__}: {exc}") from None


def write_record(record: Record, path: str | Path) -> None:
    """Write a record as JSON (``.json``) or NPZ (``.npz``)."""
    path = Path(path)
    if path.suffix == ".json":
        path.write_text(json.dumps(record.to_json_dict()), encoding="utf-8")
    elif path.suffix == ".npz":
        arrays = {f"samples_{k}": c.samples for k, c in enumerate(record.channels)}
        np.savez(path, record_json=np.array(json.dumps(record.to_json_dict(samples=False))), **arrays)
    else:
        raise RecordFormatError(f"unknown record format {path.suffix!r}: use .json or .npz")


def read_record(path: str | Path) -> Record:
    """Read a record written by `write_record` (JSON or NPZ)."""
    path = Path(path)
    try:
        if path.suffix == ".npz":
            with np.load(path, allow_pickle=False) as data:
                doc = json.loads(str(data["record_json"]))
                samples = [data[f"samples_{k}"] for k in range(len(doc["channels"]))]
            return Record.from_json_dict(doc, samples=samples)
        return Record.from_json_dict(json.loads(path.read_text(encoding="utf-8")))
    except RecordFormatError:
        raise
    except (OSError, ValueError, KeyError) as exc:
        raise RecordFormatError(f"cannot read record {str(path)!r}: {exc}") from None
