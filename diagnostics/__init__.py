"""Diagnostics of gear-coupling misalignment from vibration records.

| module        | holds                                                                  |
|---------------|------------------------------------------------------------------------|
| signatures    | `Signature`: harmonic amplitude/phase per channel (the reference type)  |
| library       | `SignatureLibrary` over a grid, its versioned file format               |
| records       | `Record`, `Channel`: vibration records in SI, JSON/NPZ files            |
| errors        | `DiagnosticsError` and its subclasses                                   |
| io            | record readers behind a sniffing registry: JSON, NPZ, CSV, MCAP         |
| mcap          | MCAP: schema-driven decoding, robust reading, writing (a package)      |
| config        | `DiagnosticsConfig`: thresholds and tolerances, each with its reason   |
| machine       | `MachineContext`: speed range, keyphasor angle, rotation, reference gaps |
| points        | measurement points of a machine: names, tags, sensitivities, reference gaps |
| speed         | shaft speed and angle: keyphasor, stated speed, multi-order spectral search |
| shaft, keyphasor, tacholess | the shaft angle type; from a keyphasor; from the spectrum alone |
| orders        | order analysis with per-order noise floors, mains pickup as a nuisance |
| bases         | the linear basis model and its interpolation from a library            |
| directions    | the misalignment's bases in any direction, from three stored ones      |
| observations  | the observation vector and its errors (noise, floors, gaps)            |
| fit           | condition fits with inferred model error, evidences, detection limits  |
| occam         | Occam factors: the exact integral of a likelihood over a uniform prior box |
| evidence      | rule-based evidence and ISO zones                                      |
| rules         | the model-free tier, and what a fit leaves unexplained                  |
| pipeline      | `diagnose(record, bases) -> Diagnosis`: the two tiers and the verdict   |
| plots         | the engineer's plot data: orbits, centreline, waveform, history points  |
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from diagnostics.errors import DiagnosticsError, LibraryFormatError, RecordFormatError
    from diagnostics.library import CONDITIONS, LibraryMetadata, SignatureLibrary, read_metadata
    from diagnostics.records import Channel, Record, read_record, write_record
    from diagnostics.signatures import ChannelKey, Excitation, Signature, SignatureFormatError, SolverSummary

__all__ = [
    "CONDITIONS",
    "Channel",
    "ChannelKey",
    "DiagnosticsError",
    "Excitation",
    "LibraryFormatError",
    "LibraryMetadata",
    "Record",
    "RecordFormatError",
    "Signature",
    "SignatureFormatError",
    "SignatureLibrary",
    "SolverSummary",
    "read_metadata",
    "read_record",
    "write_record",
]

_HOME = {
    "CONDITIONS": "library",
    "Channel": "records",
    "ChannelKey": "signatures",
    "DiagnosticsError": "errors",
    "Excitation": "signatures",
    "LibraryFormatError": "errors",
    "LibraryMetadata": "library",
    "Record": "records",
    "RecordFormatError": "errors",
    "Signature": "signatures",
    "SignatureFormatError": "signatures",
    "SignatureLibrary": "library",
    "SolverSummary": "signatures",
    "read_metadata": "library",
    "read_record": "records",
    "write_record": "records",
}
"""Public name -> the module that defines it, imported on first use (PEP 562): importing one module of the
package (``diagnostics.errors``) must not pull in the library and its basis interpolation (scipy.interpolate)."""


def __getattr__(name: str) -> Any:
    """Import a public name from its module on first access (PEP 562)."""
    try:
        module = _HOME[name]
    except KeyError:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}") from None
    value = getattr(importlib.import_module(f"{__name__}.{module}"), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    """The module's names, the public ones included before their first access."""
    return sorted(set(globals()) | set(__all__))
