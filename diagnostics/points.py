"""Measurement points: the sensors a machine is configured with once, so that a record need only name them.

A condition-monitoring system configures each sensor per machine (location, direction, unit or
sensitivity, reference gap) and the data names the point. A `MeasurementPoint` is that configuration;
`PointSet` maps what a record calls its signals (a CSV column, a JSON/NPZ channel's ``point`` or
``name``, an MCAP topic) to points, by the point's name, one of its tags (``K101-DE-X``) or, for MCAP,
a topic name or pattern (``fnmatch``: ``/daq/*/ch1``).

Units: a point states the unit its samples arrive in (``um``, ``mil``, ``mrad``, ...) or its sensor's
sensitivity in volts per SI unit (V/m for a proximity probe, V/rad for a torsional sensor); the samples
are then volts and SI = volts / sensitivity. Proximity probes usually give a *negative gap voltage*
(about -7.87 V/mm, i.e. 200 mV/mil): the voltage grows more negative as the gap opens. With the positive
sensitivity ``sensitivity_v_per_mm = 7.87`` the conversion reads the shaft's displacement *towards* the
probe (along its direction, the record's convention) less the installation gap; the point's reference
gap (its reading at slow roll or cold, in the same unit as its samples) removes that gap, which makes
the static part of the record, and so the shaft centreline, absolute.

Resolution rules (`PointSet.resolve`): a signal that names a point gets the point's kind, station,
direction and unit; where the signal carries metadata of its own that disagrees, the point wins and a
warning says what disagreed. A signal that names no point is not used, and one warning lists every such
signal. Without points (an empty `PointSet`) records must describe themselves, as before.
"""

from __future__ import annotations

import fnmatch
import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from diagnostics.errors import RecordFormatError
from diagnostics.records import CHANNEL_KINDS, SI_UNIT, UNITS, check_name

__all__ = ["POINT_FIELDS", "MeasurementPoint", "PointSet", "Resolved"]

POINT_FIELDS = ("name", "tags", "kind", "station", "probe_angle_deg", "unit", "sensitivity_v_per_m",
                "sensitivity_v_per_mm", "sensitivity_mv_per_um", "sensitivity_mv_per_mil", "sensitivity_v_per_rad",
                "reference_gap_v", "reference_gap_um", "reference_gap_rad", "topics")
"""Fields of a point (JSON or TOML), in the units their names carry. ``reference_gap_v`` is the slow-roll
reading of a point with a sensitivity; ``reference_gap_um`` that of a point in a length unit (its reading in
micrometres, the record's sign convention)."""
_SENSITIVITY_SCALE = {"sensitivity_v_per_m": 1.0, "sensitivity_v_per_mm": 1e3, "sensitivity_mv_per_um": 1e3,
                      "sensitivity_mv_per_mil": 1e-3 / 25.4e-6, "sensitivity_v_per_rad": 1.0}
ANGLE_TOLERANCE_RAD = math.radians(1.0)
"""A record's probe angle within this of its point's agrees with it."""


def _family(kind: str) -> str:
    return "lateral" if kind.startswith("lateral") else kind


@dataclass(frozen=True)
class MeasurementPoint:
    """One configured sensor of a machine (SI): what its signal is, where, and how to read its samples."""

    name: str
    kind: str
    station: int | None = None
    probe_angle_rad: float | None = None
    """Direction of a lateral probe from the vertical x axis towards y (the probe sits at this angle)."""
    unit: str | None = None
    """Unit the samples arrive in (`records.UNITS`); None with a sensitivity (the samples are volts)."""
    sensitivity: float | None = None
    """Volts per SI unit (V/m, V/rad); the samples are volts and SI = volts / sensitivity."""
    reference_gap_m: float | None = None
    """The point's SI reading at slow roll or cold (m): the static reference of the centreline."""
    tags: tuple[str, ...] = ()
    """Other names the point is known by (the plant's tag, a DAQ channel)."""
    topics: tuple[str, ...] = ()
    """MCAP topics (names or ``fnmatch`` patterns) that carry this point."""

    def __post_init__(self) -> None:
        check_name("point name", self.name)
        for tag in self.tags:
            check_name(f"point {self.name!r} tag", tag)
        if not self.name:
            raise RecordFormatError("a measurement point needs a name")
        if self.kind not in CHANNEL_KINDS:
            raise RecordFormatError(f"point {self.name!r}: kind={self.kind!r} must be one of {CHANNEL_KINDS}")
        family = _family(self.kind)
        if self.sensitivity is not None:
            if self.unit not in (None, "V"):
                raise RecordFormatError(f"point {self.name!r}: give a unit or a sensitivity, not both")
            if not (math.isfinite(self.sensitivity) and self.sensitivity != 0.0):
                raise RecordFormatError(f"point {self.name!r}: sensitivity={self.sensitivity} must be finite, not 0")
            if family == "keyphasor":
                raise RecordFormatError(f"point {self.name!r}: a keyphasor is read in volts, it has no sensitivity")
        elif self.unit is not None and self.unit not in UNITS[family]:
            raise RecordFormatError(f"point {self.name!r}: unit={self.unit!r} is not a {family} unit "
                                    f"({', '.join(UNITS[family])}); a sensor read in volts needs a sensitivity")
        if self.probe_angle_rad is not None and not math.isfinite(self.probe_angle_rad):
            raise RecordFormatError(f"point {self.name!r}: probe_angle_rad={self.probe_angle_rad} must be finite")
        if self.kind.startswith("lateral") and self.probe_angle_rad is None:
            object.__setattr__(self, "probe_angle_rad", 0.0 if self.kind == "lateral_x" else math.pi / 2)
        if self.reference_gap_m is not None and not math.isfinite(self.reference_gap_m):
            raise RecordFormatError(f"point {self.name!r}: reference gap {self.reference_gap_m} must be finite")
        if self.reference_gap_m is not None and family != "lateral":
            raise RecordFormatError(f"point {self.name!r}: only a lateral probe has a reference gap")

    @property
    def factor(self) -> float:
        """SI per unit of the arriving samples (1 / sensitivity for volts)."""
        if self.sensitivity is not None:
            return 1.0 / self.sensitivity
        return UNITS[_family(self.kind)][self.unit or SI_UNIT[_family(self.kind)]]

    @property
    def labels(self) -> tuple[str, ...]:
        return (self.name, *self.tags)

    @classmethod
    def from_mapping(cls, doc: Mapping[str, Any], *, source: str) -> MeasurementPoint:
        """A point in the units people write (`POINT_FIELDS`); one error naming the field."""
        if not isinstance(doc, Mapping):
            raise RecordFormatError(f"{source} must be a table of fields ({', '.join(POINT_FIELDS)})")
        unknown = sorted(set(doc) - set(POINT_FIELDS))
        if unknown:
            raise RecordFormatError(f"{source}: unknown field(s) {unknown}; known are {', '.join(POINT_FIELDS)}")
        if "name" not in doc or "kind" not in doc:
            raise RecordFormatError(f"{source}: a point needs a name and a kind ({', '.join(CHANNEL_KINDS)})")
        sensitivities = [k for k in _SENSITIVITY_SCALE if k in doc]
        if len(sensitivities) > 1:
            raise RecordFormatError(f"{source}: give one sensitivity, not {sensitivities}")
        name = str(doc["name"])
        where = f"{source} ({name!r})"
        try:
            kwargs: dict[str, Any] = {"name": name, "kind": str(doc["kind"])}
            for key in ("tags", "topics"):
                value = doc.get(key, [])
                if isinstance(value, str) or not isinstance(value, Sequence):
                    raise TypeError(f"{key} must be a list of text")
                kwargs[key] = tuple(str(v) for v in value)
            if doc.get("station") is not None:
                kwargs["station"] = int(doc["station"])
            if doc.get("probe_angle_deg") is not None:
                kwargs["probe_angle_rad"] = math.radians(float(doc["probe_angle_deg"]))
            if doc.get("unit") is not None:
                kwargs["unit"] = str(doc["unit"])
            if sensitivities:
                kwargs["sensitivity"] = float(doc[sensitivities[0]]) * _SENSITIVITY_SCALE[sensitivities[0]]
            if "reference_gap_v" in doc:
                if not sensitivities:
                    raise ValueError("reference_gap_v needs the point's sensitivity")
                kwargs["reference_gap_m"] = float(doc["reference_gap_v"]) / kwargs["sensitivity"]
            if "reference_gap_um" in doc:
                if "reference_gap_m" in kwargs:
                    raise ValueError("give reference_gap_v or reference_gap_um, not both")
                kwargs["reference_gap_m"] = float(doc["reference_gap_um"]) * 1e-6
            if "reference_gap_rad" in doc:
                raise ValueError("only a lateral probe has a reference gap")
        except (TypeError, ValueError) as exc:
            raise RecordFormatError(f"{where}: {exc}") from None
        return cls(**kwargs)

    def to_mapping(self) -> dict[str, Any]:
        """The point in the units of `from_mapping`."""
        doc: dict[str, Any] = {"name": self.name, "kind": self.kind}
        if self.tags:
            doc["tags"] = list(self.tags)
        if self.topics:
            doc["topics"] = list(self.topics)
        if self.station is not None:
            doc["station"] = self.station
        if self.probe_angle_rad is not None:
            doc["probe_angle_deg"] = math.degrees(self.probe_angle_rad)
        if self.sensitivity is not None:
            key = "sensitivity_v_per_rad" if self.kind == "torsional" else "sensitivity_v_per_m"
            doc[key] = self.sensitivity
        elif self.unit is not None:
            doc["unit"] = self.unit
        if self.reference_gap_m is not None:
            doc["reference_gap_um"] = self.reference_gap_m * 1e6
        return doc


@dataclass(frozen=True)
class Resolved:
    """A record's signal mapped to a point: the channel document to build it from and the factor to SI."""

    doc: dict[str, Any]
    """name, kind, station, unit (SI), probe_angle_deg: what `Record.from_json_dict` reads."""
    factor: float
    """SI per unit of the signal's samples."""


@dataclass(frozen=True)
class PointSet:
    """A machine's measurement points, looked up by name, tag or MCAP topic."""

    points: tuple[MeasurementPoint, ...] = ()
    _index: dict[str, MeasurementPoint] = field(default_factory=dict, init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        index: dict[str, MeasurementPoint] = {}
        for point in self.points:
            for label in point.labels:
                other = index.get(label)
                if other is not None and other is not point:
                    raise RecordFormatError(f"points {other.name!r} and {point.name!r} are both known as {label!r}")
                index[label] = point
        object.__setattr__(self, "_index", index)

    def __bool__(self) -> bool:
        return bool(self.points)

    def find(self, label: str) -> MeasurementPoint | None:
        """The point called ``label`` (its name or a tag), or None."""
        return self._index.get(label.strip())

    def for_topic(self, topic: str) -> MeasurementPoint | None:
        """The point an MCAP topic carries: a topic the point lists (exactly, then as a pattern), else the
        topic's last segment as a name or tag."""
        for point in self.points:
            if topic in point.topics:
                return point
        for point in self.points:
            if any(fnmatch.fnmatchcase(topic, pattern) for pattern in point.topics):
                return point
        return self.find(topic.rstrip("/").rsplit("/", 1)[-1])

    def resolve(self, label: str, own: Mapping[str, Any] | None, *, point: MeasurementPoint | None = None
                ) -> tuple[Resolved | None, list[str]]:
        """Map the signal ``label`` (with its own metadata ``own``: kind, station, unit, probe_angle_deg, any
        of them) to its point; (None, []) if it names none. The warnings say where ``own`` disagrees."""
        point = point or self.find(label)
        if point is None:
            return None, []
        notes = []
        own = own or {}
        what = f"signal {label!r} (point {point.name!r})"
        kind = own.get("kind")
        if kind and kind != point.kind:
            notes.append(f"{what}: the record says kind {kind}, the point {point.kind}: the point's is used")
        station = own.get("station")
        if station not in (None, "") and point.station is not None and int(station) != point.station:
            notes.append(f"{what}: the record says station {station}, the point {point.station}: the point's is used")
        angle = own.get("probe_angle_deg")
        if angle not in (None, "") and point.probe_angle_rad is not None:
            gap = abs(math.remainder(math.radians(float(angle)) - point.probe_angle_rad, 2 * math.pi))
            if gap > ANGLE_TOLERANCE_RAD:
                notes.append(f"{what}: the record says probe angle {float(angle):g} deg, the point "
                             f"{math.degrees(point.probe_angle_rad):g} deg: the point's is used")
        unit = own.get("unit")
        expected = "V" if point.sensitivity is not None else (point.unit or SI_UNIT[_family(point.kind)])
        if unit and unit != expected:
            notes.append(f"{what}: the record says unit {unit}, the point {expected}: read as {expected}")
        doc: dict[str, Any] = {"name": point.name, "kind": point.kind, "station": point.station,
                               "unit": SI_UNIT[_family(point.kind)]}
        if point.probe_angle_rad is not None:
            doc["probe_angle_deg"] = math.degrees(point.probe_angle_rad)
        return Resolved(doc, point.factor), notes

    def reference_gaps_m(self) -> dict[str, float]:
        """The reference gap of every point that has one, by point name (m)."""
        return {p.name: p.reference_gap_m for p in self.points if p.reference_gap_m is not None}

    @classmethod
    def from_list(cls, docs: Iterable[Any], *, source: str = "points") -> PointSet:
        if isinstance(docs, str | bytes | Mapping) or not isinstance(docs, Iterable):
            raise RecordFormatError(f"{source} must be a list of points")
        points = tuple(MeasurementPoint.from_mapping(d, source=f"{source}[{k}]") for k, d in enumerate(docs))
        names = [p.name for p in points]
        if len(set(names)) != len(names):
            raise RecordFormatError(f"{source}: point names repeat: {names}")
        return cls(points)


def unknown_warning(labels: Sequence[str], what: str) -> str:
    """The one warning listing a record's signals that name no point."""
    return (f"{what} {', '.join(repr(x) for x in labels)} name(s) no measurement point of the machine "
            "(by name or tag): not used")
