"""API models (pydantic): what the REST API accepts and returns, separate from the domain types."""

from __future__ import annotations

from typing import Any, Generic, TypeVar

from pydantic import BaseModel, ConfigDict, Field

__all__ = [
    "BatchFilePublic",
    "BatchPublic",
    "DiagnosisAccepted",
    "DiagnosisPublic",
    "DiagnosisSummary",
    "ERRORS",
    "ErrorPublic",
    "JobPublic",
    "LibraryPublic",
    "MACHINE_ID_PATTERN",
    "MachineCreate",
    "MachinePatch",
    "MachinePublic",
    "MachineUpdate",
    "Page",
    "RECORD_BODIES",
    "ReadyPublic",
    "TOML_QUERY",
]

T = TypeVar("T")


class ErrorPublic(BaseModel):
    """Every error answer: a reason a person can act on."""

    detail: str


ERRORS: dict[int | str, dict[str, Any]] = {
    code: {"model": ErrorPublic, "description": text} for code, text in (
        (401, "an API key is required"), (403, "unknown API key"), (404, "no such resource"),
        (409, "the resource exists already, or its state does not allow this"),
        (413, "body over the size limit"), (422, "malformed input, with the reason"),
        (503, "a signature library is being built; retry after the Retry-After seconds"))
}


class Page(BaseModel, Generic[T]):
    data: list[T]
    count: int


MACHINE_ID_PATTERN = r"^[A-Za-z0-9_][A-Za-z0-9_.-]{0,63}$"
"""Machine ids: 1-64 letters, digits, ``_ . -``, not starting with ``.`` or ``-`` (so never ``.`` or ``..``)."""
_ID = Field(pattern=MACHINE_ID_PATTERN, description="1-64 of A-Z a-z 0-9 _ . - ; not starting with . or -",
            examples=["k101"])
_NAME = Field(None, max_length=200, description="a readable name (default: the id)")
_RIG = Field(None, description="a bundled rig by name: `paper`", examples=["paper"])
_RIG_TOML = Field(None, max_length=1_000_000, description="a rig file's TOML text (see the README's rig files)")
_RIG_CONFIG = Field(None, description="a rig as JSON, the same fields as the TOML")
_METADATA = Field(None, description="machine metadata: speed_range_rpm, keyphasor_angle_deg, rotation, "
                  "reference_gaps_um, bearing_clearances_um, points (its measurement points: name, tags, kind, "
                  "station, probe_angle_deg, unit or sensitivity_v_per_mm, reference_gap_v/um, topics); in a TOML "
                  "body, the table [machine]", examples=[{"rotation": "x_to_y", "points": [
                      {"name": "de_x", "tags": ["K101-DE-X"], "kind": "lateral_x", "station": 4,
                       "probe_angle_deg": 45, "sensitivity_v_per_mm": 7.87, "reference_gap_v": -9.8}]}])


class _MachineBody(BaseModel):
    """The fields a machine is created or replaced with, beside its id."""

    model_config = ConfigDict(extra="forbid")
    name: str | None = _NAME
    rig: str | None = _RIG
    rig_toml: str | None = _RIG_TOML
    rig_config: dict[str, Any] | None = _RIG_CONFIG
    metadata: dict[str, Any] | None = _METADATA


class MachineCreate(_MachineBody):
    """A machine and its rig: exactly one of ``rig`` (a bundled rig), ``rig_toml`` (TOML) or ``rig_config``
    (JSON). Sent as ``application/toml``, the body is the rig and ``?id=&name=`` the rest."""

    id: str = _ID


class MachineUpdate(_MachineBody):
    """A machine's new name and rig (PUT replaces both); ``id``, if given, must be the path's."""

    id: str | None = Field(None, pattern=MACHINE_ID_PATTERN, description="optional; must match the path")


class MachinePatch(BaseModel):
    """A partial update: the fields given change (a new rig rebuilds the library), the others stay."""

    model_config = ConfigDict(extra="forbid")
    name: str | None = Field(None, max_length=200)
    rig: str | None = _RIG
    rig_toml: str | None = _RIG_TOML
    rig_config: dict[str, Any] | None = _RIG_CONFIG
    metadata: dict[str, Any] | None = _METADATA


TOML_QUERY = "only with a TOML body (`application/toml`): "


class LibraryPublic(BaseModel):
    rig_hash: str
    status: str = Field(description="ready | building | failed | unusable (being replaced) | missing")
    job_id: str | None = None
    progress: float | None = Field(None, description="fraction of the build done, 0-1")
    remaining_s: float | None = Field(None, description="estimated seconds left of a running build")
    error: str | None = None


class MachinePublic(BaseModel):
    id: str
    name: str
    rig_name: str
    rig_hash: str
    rig_toml: str
    created: float
    updated: float
    library: LibraryPublic | None = None
    metadata: dict[str, Any] = Field(default_factory=dict, description="the machine's metadata and measurement "
                                     "points, in the units their names carry (empty: none registered)")


class DiagnosisSummary(BaseModel):
    """One point of a machine's trend: the verdict, the sizes with their 95 % bounds, the ISO zone."""

    id: str
    machine_id: str
    batch_id: str | None = None
    created: float = Field(description="when the record was diagnosed, unix s")
    condition: str
    confidence: float
    offset_m: float
    angle_rad: float
    offset_low_m: float | None = None
    offset_high_m: float | None = None
    angle_low_rad: float | None = None
    angle_high_rad: float | None = None
    zone: str | None = Field(None, description="worst ISO 7919-3 / 20816 zone (A-D), null without lateral probes")


class DiagnosisPublic(BaseModel):
    id: str
    machine_id: str
    created: float
    diagnosis: dict[str, Any]
    report_url: str


class DiagnosisAccepted(BaseModel):
    job_id: str
    batch_id: str
    status_url: str


class JobPublic(BaseModel):
    """A library build or batch file: status, attempts and the reason of the last failed one."""

    id: str
    kind: str = Field(description="library | batch_file")
    lane: str = Field(description="library | batch: library builds never wait behind batch files")
    priority: int
    status: str = Field(description="queued | running | done | failed")
    progress: float
    attempts: int
    max_attempts: int
    error: str | None = Field(None, description="why the last attempt failed (kept after a retry succeeds)")
    waiting_for: str | None = Field(None, description="the rig hash of the library build this job waits for")
    not_before: float = Field(description="a queued job is not started before this time (back-off), unix s")
    result: dict[str, Any] | None = None
    created: float
    started: float | None = None
    finished: float | None = None
    updated: float


class BatchFilePublic(BaseModel):
    position: int
    filename: str
    sha256: str
    size: int
    status: str
    n_records: int | None = None
    error: str | None = None
    job_id: str | None = None
    warnings: list[str] = []
    """What the reader noticed in the file (truncation, gaps, units assumed, ...), once each."""


class ReadyPublic(BaseModel):
    """Readiness: 200 only when the database answers, the job runner lives and the default machine's
    library is usable; the library's build progress while it is not."""

    ready: bool
    database: bool
    jobs: bool
    default_machine: str | None
    library: LibraryPublic | None = None


RECORD_JSON_SCHEMA: dict[str, Any] = {
    "type": "object", "title": "couplingdx.record/1",
    "required": ["sample_rate_hz", "channels"],
    "properties": {
        "schema": {"type": "string", "enum": ["couplingdx.record/1"]},
        "machine_id": {"type": "string"},
        "sample_rate_hz": {"type": "number", "exclusiveMinimum": 0},
        "speed_hz": {"type": ["number", "null"], "exclusiveMinimum": 0},
        "channels": {"type": "array", "minItems": 1, "items": {
            "type": "object", "required": ["samples"],
            "description": "kind is required unless the channel names one of the machine's measurement points",
            "properties": {
                "point": {"type": "string", "description": "a measurement point of the machine (name or tag): "
                          "kind, station, direction and unit or sensitivity come from it"},
                "name": {"type": "string"}, "station": {"type": ["integer", "null"]},
                "kind": {"type": "string", "enum": ["lateral_x", "lateral_y", "torsional", "keyphasor"]},
                "unit": {"type": "string", "enum": ["m", "um", "mm", "mil", "rad", "mrad", "deg", "V"]},
                "probe_angle_deg": {"type": ["number", "null"]},
                "samples": {"type": "array", "items": {"type": "number"}}}}},
        "provenance": {"type": "array", "items": {"type": "string"}},
        "warnings": {"type": "array", "items": {"type": "string"}},
        "start_ns": {"type": ["integer", "null"], "description": "the first sample's time, ns since the epoch"},
    },
}
RECORD_BODIES: dict[str, Any] = {"content": {
    "application/json": {"schema": RECORD_JSON_SCHEMA},
    "text/csv": {"schema": {"type": "string", "description": "time_s,name:kind:station:unit[:probe_angle_deg],... "
                            "or, for a machine with measurement points, time_s,<point name or tag>,..."}},
    "application/x-npz": {"schema": {"type": "string", "format": "binary", "description": "an NPZ record"}},
    "application/x-mcap": {"schema": {"type": "string", "format": "binary", "description": "an MCAP recording"}},
    "application/octet-stream": {"schema": {"type": "string", "format": "binary",
                                            "description": "any of the above: the format is sniffed"}},
}, "required": True}
"""The record bodies the diagnosis route accepts; whatever the content type, the format is sniffed."""


class BatchPublic(BaseModel):
    id: str
    machine_id: str | None = None
    created: float
    status: str
    files_total: int
    files_done: int
    files_failed: int
    records: int
    files: list[BatchFilePublic]
    results: list[DiagnosisSummary]
