"""Basis responses: the linear model of a signature that the diagnostics fit to a record.

At one speed, the complex harmonics (single-sided, A e^{i phi}) of every channel are, to within the
model's small nonlinearity (MODEL.md section 8, 'Linearity'), the sum

    offset_m * OFFSET@o + angle_rad * (ANGLE_WITH_OFFSET@o if offset_m > 0 else ANGLE_ONLY@o) + sum_d U_d * UNBALANCE_d

for a misalignment whose direction is the orientation o, where U_d is the complex unbalance (kg m,
heavy-spot angle as phase) at disc d. The misalignment bases are taken at three orientations,
`MISALIGNMENT_ORIENTATIONS_DEG` (0, 60, 120 degrees from the vertical x towards y), which is what a fit
of the misalignment's direction needs; each kind's three are `Bases.orientations`. The simulator
computes the bases exactly at any speed; a library stores them on a speed axis sampled finely only
near resonances, and `LibraryBases` interpolates them (cubic spline on that non-uniform axis, in the
complex plane) at a record's speed.

Names: `misalignment_basis` (``"offset@60"``) and `unbalance_basis` (``"unbalance_2"``); the fit reads the
response at any direction from the three orientations (`diagnostics.directions`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.interpolate import CubicSpline

from diagnostics.errors import DiagnosticsError
from diagnostics.signatures import ChannelKey

__all__ = [
    "BASIS_ANGLE_ONLY",
    "BASIS_ANGLE_WITH_OFFSET",
    "BASIS_OFFSET",
    "MISALIGNMENT_KINDS",
    "MISALIGNMENT_ORIENTATIONS_DEG",
    "Bases",
    "LibraryBases",
    "basis_names",
    "misalignment_basis",
    "unbalance_basis",
]

BASIS_OFFSET = "offset"
"""Parallel offset alone, per m (taken at 0.2 mm)."""
BASIS_ANGLE_ONLY = "angle_only"
"""Angle alone, per rad (taken at 4.4 mrad)."""
BASIS_ANGLE_WITH_OFFSET = "angle_with_offset"
"""What the angle adds to an offset, per rad: (combined - offset) / angle at 0.2 mm and 4.4 mrad."""
MISALIGNMENT_KINDS = (BASIS_OFFSET, BASIS_ANGLE_ONLY, BASIS_ANGLE_WITH_OFFSET)
MISALIGNMENT_ORIENTATIONS_DEG = (0.0, 60.0, 120.0)
"""Orientations of the misalignment bases: direction of offset and slope from vertical x towards y."""


def misalignment_basis(kind: str, orientation_deg: float) -> str:
    """Name of a misalignment basis, e.g. ``misalignment_basis("offset", 60.0) == "offset@60"``."""
    if kind not in MISALIGNMENT_KINDS:
        raise DiagnosticsError(f"{kind=} must be one of {MISALIGNMENT_KINDS}")
    if not math.isfinite(orientation_deg):
        raise DiagnosticsError(f"{orientation_deg=} must be finite")
    return f"{kind}@{float(orientation_deg):g}"


def unbalance_basis(station: int) -> str:
    """Name of the unit-unbalance basis of the disc at ``station``."""
    return f"unbalance_{station}"


def basis_names(disc_stations: Sequence[int]) -> tuple[str, ...]:
    """The canonical basis set, in storage order: every kind at every orientation, then unbalance per disc."""
    return (*(misalignment_basis(kind, deg) for kind in MISALIGNMENT_KINDS for deg in MISALIGNMENT_ORIENTATIONS_DEG),
            *(unbalance_basis(s) for s in disc_stations))


@dataclass(frozen=True)
class Bases:
    """Basis responses at one speed: ``values[b]`` has shape (n_channels, n_orders), complex, per unit,
    named as `basis_names` gives them."""

    speed_hz: float
    channels: tuple[ChannelKey, ...]
    orders: tuple[int, ...]
    names: tuple[str, ...]
    values: np.ndarray
    """Shape (n_bases, n_channels, n_orders), complex128."""

    def __post_init__(self) -> None:
        if self.values.shape != (len(self.names), len(self.channels), len(self.orders)):
            raise DiagnosticsError(f"bases have shape {self.values.shape}, expected "
                                   f"{(len(self.names), len(self.channels), len(self.orders))}")

    def get(self, name: str) -> np.ndarray:
        """One basis, shape (n_channels, n_orders); KeyError naming the known ones when absent."""
        try:
            return self.values[self.names.index(name)]
        except ValueError:
            raise KeyError(f"no basis {name!r}: the bases are {self.names}") from None

    def select(self, names: Sequence[str]) -> np.ndarray:
        """Several bases stacked in the order of ``names``; shape (len(names), n_channels, n_orders)."""
        return np.array([self.get(name) for name in names])

    def orientations(self, kind: str) -> np.ndarray:
        """A misalignment kind's bases at `MISALIGNMENT_ORIENTATIONS_DEG`; shape (3, n_channels, n_orders)."""
        return self.select([misalignment_basis(kind, deg) for deg in MISALIGNMENT_ORIENTATIONS_DEG])

    @property
    def unbalance_names(self) -> tuple[str, ...]:
        return tuple(n for n in self.names if n.startswith("unbalance_"))

    def channel_row(self, station: int, body: str, signal: str) -> int:
        return self.channels.index(ChannelKey(station, body, signal))  # type: ignore[arg-type]


SPEED_TOLERANCE = 1e-5
"""Relative margin beyond a basis table's end speeds that still counts as inside: a record at the table's end
speed has an estimate a few ppm off (order 8 over 2 s resolves about 1e-4), and the cubic spline moves by
far less than the table's interpolation error over 10 ppm of a basis step."""


class LibraryBases:
    """Bases interpolated on a library's basis table: a cubic spline over speed of the real and imaginary
    parts, on the table's own (non-uniform) speeds. The table is sampled so that this spline stays
    within the interpolation error stated by the library (`simulator.sweep.BASIS_TOLERANCE`)."""

    def __init__(self, speed_hz: np.ndarray, names: tuple[str, ...], channels: tuple[ChannelKey, ...],
                 orders: tuple[int, ...], values: np.ndarray) -> None:
        speed_hz = np.asarray(speed_hz, dtype=float)
        if len(speed_hz) < 2:
            raise DiagnosticsError("a basis table needs at least two speeds")
        if np.any(np.diff(speed_hz) <= 0):
            raise DiagnosticsError("the basis table's speeds must be strictly increasing")
        self.speed_hz = speed_hz
        self.names, self.channels, self.orders = names, channels, orders
        self._spline = CubicSpline(self.speed_hz, np.asarray(values), axis=0)

    @property
    def speed_range_hz(self) -> tuple[float, float]:
        return float(self.speed_hz[0]), float(self.speed_hz[-1])

    def at(self, speed_hz: float) -> Bases:
        """Bases at ``speed_hz``; raise `DiagnosticsError` outside the table's speed range widened by
        `SPEED_TOLERANCE` of its end speeds (the spline extrapolates that far harmlessly)."""
        low, high = self.speed_range_hz
        if not low * (1 - SPEED_TOLERANCE) <= speed_hz <= high * (1 + SPEED_TOLERANCE):
            raise DiagnosticsError(
                f"shaft speed {speed_hz * 60:.7g} rpm is outside the library's {low * 60:.0f}-{high * 60:.0f} rpm: "
                "build a library that covers it")
        return Bases(speed_hz=float(speed_hz), channels=self.channels, orders=self.orders, names=self.names,
                     values=np.asarray(self._spline(speed_hz), dtype=complex))
