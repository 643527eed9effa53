"""MachineContext: what is known about a machine besides its rig model (machine metadata, SI).

The diagnostics need a few facts that no record carries and that a vibration engineer configures once
per machine: the speed range it runs in (the spectral speed search stays inside it), where the
keyphasor probe sits and which way the shaft turns (they fix the phase of every order and the sense of
the y axis), and a reference (slow-roll or cold) static reading per proximity probe (without it the
static gap says little about the centreline, see `DiagnosticsConfig.gap_uncertainty_m`); its measurement
points (`diagnostics.points`: what each sensor is, where, in which unit or sensitivity, with its reference
gap), so records need only name them; and the diametral clearance of the bearing at a probe station, which
bounds the centreline plot.

Conventions: angles are measured from the vertical x axis towards the horizontal y axis. The model's
shaft turns from x towards y (`rotation="x_to_y"`); a machine turning the other way is mirrored at the
edge (every lateral probe angle and the keyphasor angle change sign), so the diagnostics never see it.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Literal

from diagnostics.errors import RecordFormatError
from diagnostics.points import PointSet

__all__ = ["MACHINE_FIELDS", "ROTATIONS", "MachineContext", "Rotation"]

Rotation = Literal["x_to_y", "y_to_x"]
ROTATIONS: tuple[str, ...] = ("x_to_y", "y_to_x")


@dataclass(frozen=True)
class MachineContext:
    """Machine metadata the diagnosis uses (all optional; defaults say what is assumed)."""

    speed_range_hz: tuple[float, float] | None = None
    """The machine's operating speed range; None: the library's speed axis with a margin."""
    keyphasor_angle_rad: float = 0.0
    """Angle of the keyphasor probe: the shaft's reference mark passes it at this shaft angle."""
    rotation: Rotation = "x_to_y"
    reference_gaps_m: Mapping[str, float] = field(default_factory=dict)
    """Static reading (m) of each lateral channel, by channel name, at slow roll or cold: order 0 is fitted
    against it. A channel without one keeps its order 0 with `gap_uncertainty_m`."""
    reference_gap_uncertainty_m: float = 2e-6
    """Uncertainty of a reference gap (m): thermal growth between the reference and the record."""
    gap_uncertainty_m: float | None = None
    """Uncertainty of an unreferenced static reading (m); None: the configuration's default."""
    coupling_stations: tuple[int, ...] = ()
    """Mesh stations of the machine's couplings (from the rig; the model-free rules look near them)."""
    points: PointSet = field(default_factory=PointSet)
    """The machine's measurement points; their reference gaps join `reference_gaps_m` (which wins)."""
    clearances_m: Mapping[int, float] = field(default_factory=dict)
    """Diametral bearing clearance (m) at a probe station: the circle of the centreline plot."""

    def __post_init__(self) -> None:
        if self.points:
            object.__setattr__(self, "reference_gaps_m", {**self.points.reference_gaps_m(), **self.reference_gaps_m})
        for station, clearance in self.clearances_m.items():
            if not (math.isfinite(clearance) and clearance > 0):
                raise RecordFormatError(f"clearances_m[{station}]={clearance} must be a finite number > 0")
        if self.speed_range_hz is not None:
            low, high = self.speed_range_hz
            if not (math.isfinite(low) and math.isfinite(high) and 0 < low < high):
                raise RecordFormatError(
                    f"speed_range_hz={self.speed_range_hz} must be two finite speeds 0 < low < high")
        if not math.isfinite(self.keyphasor_angle_rad):
            raise RecordFormatError(f"keyphasor_angle_rad={self.keyphasor_angle_rad} must be finite")
        if self.rotation not in ROTATIONS:
            raise RecordFormatError(f"rotation={self.rotation!r} must be one of {ROTATIONS}")
        for name, gap in self.reference_gaps_m.items():
            if not math.isfinite(gap):
                raise RecordFormatError(f"reference_gaps_m[{name!r}]={gap} must be finite")
        for name in ("reference_gap_uncertainty_m", "gap_uncertainty_m"):
            value = getattr(self, name)
            if value is not None and not (math.isfinite(value) and value > 0):
                raise RecordFormatError(f"{name}={value} must be a finite number > 0")

    @property
    def mirrored(self) -> bool:
        """The shaft turns against the model's sense: lateral angles are mirrored at the edge."""
        return self.rotation == "y_to_x"

    @classmethod
    def from_mapping(cls, doc: Mapping[str, Any], *, source: str = "machine metadata") -> MachineContext:
        """Parse machine metadata in the units people write (`MACHINE_FIELDS`); one error naming the field."""
        if not isinstance(doc, Mapping):
            raise RecordFormatError(f"{source} must be a table of fields ({', '.join(MACHINE_FIELDS)})")
        unknown = sorted(set(doc) - set(MACHINE_FIELDS))
        if unknown:
            raise RecordFormatError(f"{source}: unknown field(s) {unknown}; known are {', '.join(MACHINE_FIELDS)}")
        try:
            kwargs: dict[str, Any] = {}
            if "speed_range_rpm" in doc:
                low, high = (float(v) for v in doc["speed_range_rpm"])
                kwargs["speed_range_hz"] = (low / 60.0, high / 60.0)
            if "keyphasor_angle_deg" in doc:
                kwargs["keyphasor_angle_rad"] = math.radians(float(doc["keyphasor_angle_deg"]))
            if "rotation" in doc:
                kwargs["rotation"] = str(doc["rotation"])
            if "reference_gaps_um" in doc:
                gaps = doc["reference_gaps_um"]
                if not isinstance(gaps, Mapping):
                    raise TypeError("reference_gaps_um must map channel names to micrometres")
                kwargs["reference_gaps_m"] = {str(k): float(v) * 1e-6 for k, v in gaps.items()}
            for name in ("reference_gap_uncertainty_um", "gap_uncertainty_um"):
                if name in doc:
                    kwargs[name.replace("_um", "_m")] = float(doc[name]) * 1e-6
            if "coupling_stations" in doc:
                kwargs["coupling_stations"] = tuple(int(s) for s in doc["coupling_stations"])
            if "bearing_clearances_um" in doc:
                clearances = doc["bearing_clearances_um"]
                if not isinstance(clearances, Mapping):
                    raise TypeError("bearing_clearances_um must map stations to micrometres (diametral)")
                kwargs["clearances_m"] = {int(k): float(v) * 1e-6 for k, v in clearances.items()}
            if "points" in doc:
                kwargs["points"] = PointSet.from_list(doc["points"], source=f"{source}: points")
        except (TypeError, ValueError, ArithmeticError) as exc:  # int(inf) is an OverflowError
            raise RecordFormatError(f"{source}: {exc}") from None
        return cls(**kwargs)

    def to_mapping(self) -> dict[str, Any]:
        """The metadata in the units of `from_mapping` (JSON- and TOML-ready)."""
        doc: dict[str, Any] = {"keyphasor_angle_deg": math.degrees(self.keyphasor_angle_rad), "rotation": self.rotation,
                               "reference_gaps_um": {k: v * 1e6 for k, v in self.reference_gaps_m.items()},
                               "reference_gap_uncertainty_um": self.reference_gap_uncertainty_m * 1e6,
                               "coupling_stations": list(self.coupling_stations)}
        if self.speed_range_hz is not None:
            doc["speed_range_rpm"] = [self.speed_range_hz[0] * 60.0, self.speed_range_hz[1] * 60.0]
        if self.gap_uncertainty_m is not None:
            doc["gap_uncertainty_um"] = self.gap_uncertainty_m * 1e6
        if self.points:
            doc["points"] = [p.to_mapping() for p in self.points.points]
        if self.clearances_m:
            doc["bearing_clearances_um"] = {str(k): v * 1e6 for k, v in self.clearances_m.items()}
        return doc


MACHINE_FIELDS = ("speed_range_rpm", "keyphasor_angle_deg", "rotation", "reference_gaps_um",
                  "reference_gap_uncertainty_um", "gap_uncertainty_um", "coupling_stations", "points",
                  "bearing_clearances_um")
"""Fields of machine metadata (JSON or TOML), in the units their names carry."""
