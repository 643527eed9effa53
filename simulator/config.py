"""Rig configuration and operating conditions: validated, frozen, loadable from and savable to TOML.

A rig is a train of shaft sections along one line (stations numbered as the user likes), with
lumped discs, journal bearings (8 coefficients), gear couplings and a torsional drive support.
A gear coupling spans two consecutive stations: the section between them is its sleeve, the two
stations are its meshes (hub ``e`` meshing with sleeve half ``i``). All values are SI.

Every value the paper does not give (MODEL.md section 1, marked ASSUMED there) is a named field
with the MODEL.md default: shaft density, hub and sleeve inertias, the torsional drive support,
the stiffness-proportional torsional damping ``torsional_damping_beta_s`` and the sign of the
offset at a coupling's second mesh.
"""

from __future__ import annotations

import hashlib
import json
import math
import re
import tomllib
from collections.abc import Mapping
from pathlib import Path
from typing import Annotated, Any, Literal

import tomli_w
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from simulator.errors import ModelError

__all__ = [
    "Bearing",
    "Disc",
    "GearCoupling",
    "Inertia",
    "Misalignment",
    "OperatingPoint",
    "RigConfig",
    "Section",
    "TorsionalSupport",
    "Unbalance",
    "format_validation_error",
    "parse_toml",
]

PositiveFloat = Annotated[float, Field(gt=0, allow_inf_nan=False)]
NonNegativeFloat = Annotated[float, Field(ge=0, allow_inf_nan=False)]
FiniteFloat = Annotated[float, Field(allow_inf_nan=False)]
Matrix2 = tuple[tuple[FiniteFloat, FiniteFloat], tuple[FiniteFloat, FiniteFloat]]


class _Frozen(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")


class Section(_Frozen):
    """Euler-Bernoulli shaft section between two stations (solid, or hollow with ``inner_diameter_m``)."""

    start: int
    end: int
    length_m: PositiveFloat
    diameter_m: PositiveFloat
    inner_diameter_m: NonNegativeFloat = 0.0
    youngs_modulus_pa: PositiveFloat = 206e9
    shear_modulus_pa: PositiveFloat = 80e9
    density_kg_m3: NonNegativeFloat = 7850.0
    """ASSUMED steel density (the paper gives none)."""

    @model_validator(mode="after")
    def _check_geometry(self) -> Section:
        if self.start == self.end:
            raise ValueError(f"start={self.start} and end={self.end} must differ")
        if self.inner_diameter_m >= self.diameter_m:
            raise ValueError(f"inner_diameter_m={self.inner_diameter_m} must be < diameter_m={self.diameter_m}")
        return self

    @property
    def area_m2(self) -> float:
        return math.pi * (self.diameter_m**2 - self.inner_diameter_m**2) / 4.0

    @property
    def second_moment_m4(self) -> float:
        return math.pi * (self.diameter_m**4 - self.inner_diameter_m**4) / 64.0


class Inertia(_Frozen):
    """Rigid-body mass and inertias of a lumped body."""

    mass_kg: NonNegativeFloat
    polar_inertia_kg_m2: NonNegativeFloat
    diametral_inertia_kg_m2: NonNegativeFloat


class Disc(Inertia):
    """A lumped disc (impeller, rotor core) at a station."""

    station: int


class Bearing(_Frozen):
    """Linearised journal bearing: force on the journal is -(K x + D xdot), x vertical, y horizontal."""

    station: int
    stiffness_n_m: Matrix2
    """[[kxx, kxy], [kyx, kyy]], N/m."""
    damping_n_s_m: Matrix2
    """[[cxx, cxy], [cyx, cyy]], N s/m."""

    @model_validator(mode="after")
    def _check_coefficients(self) -> Bearing:
        (kxx, kxy), (kyx, kyy) = self.stiffness_n_m
        (cxx, _), (_, cyy) = self.damping_n_s_m
        if kxx <= 0 or kyy <= 0:
            raise ValueError(f"direct stiffness kxx={kxx:g}, kyy={kyy:g} must be > 0")
        det = kxx * kyy - kxy * kyx
        if abs(det) <= 1e-9 * (kxx**2 + kyy**2 + kxy**2 + kyx**2):
            raise ValueError(f"stiffness_n_m is singular (det={det:g})")
        if cxx < 0 or cyy < 0:
            raise ValueError(f"direct damping cxx={cxx:g}, cyy={cyy:g} must be >= 0")
        return self


class GearCoupling(_Frozen):
    """Double-engagement gear coupling spanning two consecutive stations (paper section 3, Fig. 3)."""

    stations: tuple[int, int]
    """The two mesh stations; the section between them is the sleeve."""
    base_radius_m: PositiveFloat
    pressure_angle_rad: Annotated[float, Field(gt=0, lt=math.pi / 2)] = math.radians(20.0)
    k_lateral_n_m: PositiveFloat
    k_angular_nm_rad: NonNegativeFloat
    k_torsional_nm_rad: PositiveFloat
    c_lateral_n_s_m: NonNegativeFloat
    c_angular_nm_s_rad: NonNegativeFloat
    hub: Inertia = Inertia(mass_kg=10.0, polar_inertia_kg_m2=0.05, diametral_inertia_kg_m2=0.03)
    """ASSUMED CL5-like hub (MODEL.md section 1, reading R0)."""
    sleeve_half: Inertia = Inertia(mass_kg=15.0, polar_inertia_kg_m2=0.20, diametral_inertia_kg_m2=0.10)
    """ASSUMED CL5-like sleeve half at each mesh."""
    second_mesh_offset_sign: Literal[1, -1] = 1
    """ASSUMED sign of the misalignment at the second mesh ("the same form", MODEL.md section 5)."""


class TorsionalSupport(_Frozen):
    """Torsional spring and damper to ground (the drive), which gives the torsion a steady state."""

    station: int
    stiffness_nm_rad: NonNegativeFloat = 1e4
    damping_nm_s_rad: NonNegativeFloat = 100.0


class RigConfig(_Frozen):
    """A multi-rotor train with gear couplings, as in the paper's Fig. 2(a).

    Examples
    --------
    >>> from simulator.examples import reference_rig
    >>> rig = reference_rig()
    >>> rig.stations
    (1, 2, 3, 4, 5, 6, 7, 8)
    >>> RigConfig.from_toml_text(rig.to_toml_text()) == rig
    True
    """

    name: str = Field(min_length=1)
    description: str = ""
    sections: tuple[Section, ...] = Field(min_length=1)
    discs: tuple[Disc, ...] = ()
    bearings: tuple[Bearing, ...] = Field(min_length=1)
    couplings: tuple[GearCoupling, ...] = ()
    drive: TorsionalSupport
    torsional_damping_beta_s: NonNegativeFloat = 5.9e-6
    """ASSUMED stiffness-proportional damping of every torsional spring, c = beta_t k (MODEL.md section 1)."""

    @model_validator(mode="after")
    def _check_topology(self) -> RigConfig:
        for k, (left, right) in enumerate(zip(self.sections, self.sections[1:], strict=False)):
            if left.end != right.start:
                raise ValueError(
                    f"sections[{k + 1}].start={right.start} must equal sections[{k}].end={left.end}: "
                    "sections run in order along the shaft line"
                )
        stations = self.stations
        if len(set(stations)) != len(stations):
            raise ValueError(f"stations {stations} repeat: the shaft line must not loop")
        known = set(stations)
        coupling_stations: set[int] = set()
        for k, coupling in enumerate(self.couplings):
            s1, s2 = coupling.stations
            for s in (s1, s2):
                if s not in known:
                    raise ValueError(f"couplings[{k}].stations: station {s} does not exist (stations are {stations})")
                if s in coupling_stations:
                    raise ValueError(f"couplings[{k}].stations: station {s} already belongs to another coupling")
            if abs(stations.index(s1) - stations.index(s2)) != 1:
                raise ValueError(f"couplings[{k}].stations={coupling.stations} must be two consecutive stations")
            coupling_stations.update((s1, s2))
        for field, items in (("discs", self.discs), ("bearings", self.bearings), ("drive", (self.drive,))):
            for k, item in enumerate(items):
                where = f"{field}[{k}].station" if field != "drive" else "drive.station"
                if item.station not in known:
                    raise ValueError(f"{where}: station {item.station} does not exist (stations are {stations})")
                if item.station in coupling_stations:
                    raise ValueError(f"{where}: station {item.station} is a coupling mesh station")
        for field, items in (("discs", self.discs), ("bearings", self.bearings)):
            seen = [item.station for item in items]
            if len(set(seen)) != len(seen):
                raise ValueError(f"{field}: more than one at a station ({seen})")
        return self

    @property
    def stations(self) -> tuple[int, ...]:
        """Station numbers in order along the shaft line."""
        return (self.sections[0].start, *(s.end for s in self.sections))

    def config_hash(self) -> str:
        """Return a short sha256 of the canonical JSON of the configuration."""
        text = json.dumps(self.model_dump(mode="json"), sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(text.encode()).hexdigest()[:16]

    @classmethod
    def from_mapping(cls, data: Mapping[str, Any], *, source: str = "rig configuration") -> RigConfig:
        """Validate a mapping; raise `ModelError` with one message naming the offending fields."""
        _check_depth(data, source)
        try:
            return cls.model_validate(dict(data))
        except ValidationError as exc:
            raise ModelError(f"invalid {source}: {format_validation_error(exc)}") from None
        except RecursionError:
            raise ModelError(f"invalid {source}: nested too deeply") from None

    @classmethod
    def from_toml_text(cls, text: str, *, source: str = "rig configuration") -> RigConfig:
        """Parse TOML text into a validated configuration (nesting beyond `MAX_NESTING` is refused first)."""
        return cls.from_mapping(parse_toml(text, source=source), source=source)

    @classmethod
    def from_toml(cls, path: str | Path) -> RigConfig:
        """Load a configuration from a TOML file."""
        path = Path(path)
        try:
            text = path.read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as exc:
            raise ModelError(f"cannot read rig configuration {str(path)!r}: {exc}") from None
        return cls.from_toml_text(text, source=f"rig configuration {str(path)!r}")

    def to_toml_text(self) -> str:
        """Serialise to TOML (every field written, so the file documents the defaults it used)."""
        return tomli_w.dumps(_lists(self.model_dump(mode="json")))

    def to_toml(self, path: str | Path) -> None:
        """Write the configuration to a TOML file."""
        Path(path).write_text(self.to_toml_text(), encoding="utf-8")


MAX_NESTING = 64
"""Deepest nesting of tables, arrays and dotted keys a rig may have (a real one has 4 levels): tomllib
recurses per level and its dotted keys cost the square of their length, so deeper input is refused
before it is parsed, as the JSON body parser refuses deep JSON."""
_TOML_TOKEN = re.compile(r'"""|\'\'\'|["\'#\[\]{}=,.\n]')
_TOML_STRING_END = {'"': re.compile(r'(?:[^"\\\n]|\\.)*"'), "'": re.compile(r"[^'\n]*'"),
                    '"""': re.compile(r'(?:[^\\]|\\.)*?"""', re.S), "'''": re.compile(r".*?'''", re.S)}


def parse_toml(text: str, *, source: str) -> dict[str, Any]:
    """TOML text as a table, refusing nesting beyond `MAX_NESTING` before it is parsed; `ModelError` says why."""
    _check_toml_nesting(text, source)
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ModelError(f"invalid {source}: not valid TOML ({exc})") from None
    except (RecursionError, MemoryError):
        raise ModelError(f"invalid {source}: nested too deeply") from None


def _check_toml_nesting(text: str, source: str) -> None:
    """Refuse TOML whose brackets or dotted keys nest deeper than `MAX_NESTING`, scanning its tokens only."""
    stack: list[str] = []
    key, dots, pos = True, 0, 0
    while (token := _TOML_TOKEN.search(text, pos)) is not None:
        char, pos = token.group(), token.end()
        if char in _TOML_STRING_END:
            end = _TOML_STRING_END[char].match(text, pos)
            if end is None:
                return  # an unterminated string: tomllib says so
            pos = end.end()
        elif char == "#":
            newline = text.find("\n", pos)
            pos = len(text) if newline < 0 else newline
        elif char in "[{":
            stack.append(char)
            if char == "{" or (key and len(stack) == 1):  # an inline table's keys, or a table header
                key, dots = True, 0
        elif char in "]}":
            if stack:
                stack.pop()
            key = key and not stack
        elif char == "=":
            key = False
        elif char == ",":
            if stack and stack[-1] == "{":
                key, dots = True, 0
        elif char == ".":
            dots += key
        elif not stack:  # a newline outside brackets starts the next key
            key, dots = True, 0
        if len(stack) > MAX_NESTING or dots > MAX_NESTING:
            raise ModelError(f"invalid {source}: nested more than {MAX_NESTING} deep (tables, arrays or dotted keys)")


def _check_depth(data: Any, source: str) -> None:
    """Refuse a mapping nested deeper than `MAX_NESTING`, without recursing."""
    todo = [(data, 1)]
    while todo:
        value, depth = todo.pop()
        if depth > MAX_NESTING:
            raise ModelError(f"invalid {source}: nested more than {MAX_NESTING} deep")
        children = value.values() if isinstance(value, Mapping) else value if isinstance(value, list | tuple) else ()
        todo.extend((child, depth + 1) for child in children if isinstance(child, Mapping | list | tuple))


def _lists(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _lists(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_lists(v) for v in value]
    return value


def format_validation_error(exc: ValidationError) -> str:
    """Join pydantic's errors into one line: ``field.path: message; ...``."""
    parts = []
    for err in exc.errors():
        loc = ".".join(str(p) for p in err["loc"])
        msg = err["msg"].removeprefix("Value error, ")
        if err["type"] == "extra_forbidden":
            msg = "unknown key"
        parts.append(f"{loc}: {msg}" if loc else msg)
    return "; ".join(parts)


class Misalignment(_Frozen):
    """Initial misalignment at one gear coupling (paper eqs. 29-34), in the fixed frame.

    ``orientation_rad`` is the direction of the offset from the vertical x axis towards y (0: vertical,
    as in the paper). The angle is a rotation whose slope lies in the same plane.
    """

    offset_m: NonNegativeFloat = 0.0
    angle_rad: NonNegativeFloat = 0.0
    orientation_rad: FiniteFloat = 0.0
    coupling: Annotated[int, Field(ge=0)] = 0


class Unbalance(_Frozen):
    """Residual unbalance m*e at a disc station; force m e Omega^2 rotating with the shaft."""

    station: int
    kg_m: NonNegativeFloat
    phase_rad: FiniteFloat = 0.0
    """Angle of the heavy spot from the shaft's reference mark (x axis at t = 0)."""


class OperatingPoint(_Frozen):
    """Speed and excitation of one steady-state solve."""

    speed_hz: PositiveFloat
    misalignment: Misalignment = Misalignment()
    unbalance: tuple[Unbalance, ...] = ()

    @property
    def speed_rad_s(self) -> float:
        return 2.0 * math.pi * self.speed_hz
