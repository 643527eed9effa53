"""SignatureLibrary: reference signatures over a grid of operating points, and its file format.

File format ``couplingdx.library`` version 2: a ZIP archive (the NPZ layout: NumPy can open it) with
``metadata.json`` first, then one ``.npy`` member per array. It loads without executing code (no
pickle: arrays are read with ``allow_pickle=False``), the metadata can be read alone without touching
the arrays, and every read checks the format name, the version, the members and the array shapes, so a
foreign, truncated or corrupt file fails with one clear `LibraryFormatError`.

Arrays (n = number of grid points, c = channels, k = orders):
``speed_hz, offset_m, angle_rad, unbalance_kg_m`` (n,) float64; ``condition`` (n,) uint8 index into
`CONDITIONS`; ``stable`` and ``done`` (n,) bool; ``spectral_radius`` (n,) float64; ``amplitude`` and
``phase_rad`` (n, c, k) float32 (seven significant digits: far below any measurement's resolution).
The basis table (`diagnostics.bases`) on its own speed axis (m speeds, strictly increasing, sampled
finely only near resonances; b bases named in the metadata, the misalignment kinds at every orientation
and the unbalance of every disc): ``basis_speed_hz`` (m,), ``basis_done`` (m,) bool, ``basis_real`` and
``basis_imag`` (m, b, c, k) float32. The metadata states the table's interpolation error
(``basis_tolerance``) and whether the adaptive sampling has met it (``basis_refined``).

Version history: 1 (2026-12-12) had three unoriented misalignment bases on a uniform 10 rpm table;
version 2 (2026-12-16) has the oriented bases on the adaptive table. A file of another version is
refused with a `LibraryFormatError` naming both versions (`simulator.defaults.default_library` then
rebuilds it); it is never read as if it were current.
"""

from __future__ import annotations

import io
import json
import os
import tempfile
import zipfile
import zlib
from collections import Counter
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from diagnostics.bases import LibraryBases
from diagnostics.errors import LibraryFormatError
from diagnostics.signatures import BODIES, SIGNALS, ChannelKey, Excitation, Signature, SolverSummary

__all__ = [
    "CONDITIONS",
    "LIBRARY_FORMAT",
    "MISALIGNED_CONDITIONS",
    "LIBRARY_VERSION",
    "LibraryMetadata",
    "SignatureLibrary",
    "condition_of",
    "read_metadata",
]

LIBRARY_FORMAT = "couplingdx.library"
LIBRARY_VERSION = 2
CONDITIONS = ("healthy", "unbalance", "parallel_misalignment", "angular_misalignment", "combined_misalignment")
MISALIGNED_CONDITIONS = CONDITIONS[2:]
"""The conditions with a misalignment (the one definition the fit, the pipeline and the bench use)."""
_POINT_ARRAYS = {
    "speed_hz": np.float64, "offset_m": np.float64, "angle_rad": np.float64, "unbalance_kg_m": np.float64,
    "condition": np.uint8, "stable": np.bool_, "done": np.bool_, "spectral_radius": np.float64,
}
_HARMONIC_ARRAYS = {"amplitude": np.float32, "phase_rad": np.float32}
_BASIS_ARRAYS = {"basis_speed_hz": np.float64, "basis_done": np.bool_, "basis_real": np.float32,
                 "basis_imag": np.float32}
_ALL_ARRAYS = (*_POINT_ARRAYS, *_HARMONIC_ARRAYS, *_BASIS_ARRAYS)


def condition_of(offset_m: float, angle_rad: float, unbalance_kg_m: float) -> str:
    """The condition label of an operating point: misalignment wins over unbalance."""
    if offset_m > 0 and angle_rad > 0:
        return "combined_misalignment"
    if offset_m > 0:
        return "parallel_misalignment"
    if angle_rad > 0:
        return "angular_misalignment"
    return "unbalance" if unbalance_kg_m > 0 else "healthy"


@dataclass(frozen=True)
class LibraryMetadata:
    """What a library was built from and how; readable without loading the arrays."""

    rig_name: str
    rig_hash: str
    rig_toml: str
    coupling_model: str
    code_version: str
    created_utc: str
    grid: Mapping[str, tuple[float, ...]]
    """Axes of the grid: speed_hz, offset_m, angle_rad, unbalance_kg_m (SI)."""
    orders: tuple[int, ...]
    channels: tuple[ChannelKey, ...]
    n_points: int
    n_done: int
    unbalance_placement: str = "every disc, in phase with the reference mark"
    format_version: int = LIBRARY_VERSION
    counts: Mapping[str, int] = field(default_factory=dict)
    n_unstable: int = 0
    basis_names: tuple[str, ...] = ()
    n_basis_speeds: int = 0
    n_basis_done: int = 0
    basis_tolerance: float = 0.0
    """Largest interpolation error of the basis table the sampling guarantees (relative, see simulator.sweep)."""
    basis_refined: bool = False
    """The adaptive sampling of the basis table has met ``basis_tolerance`` (no speed left to add)."""

    @property
    def complete(self) -> bool:
        return self.n_done == self.n_points and self.n_basis_done == self.n_basis_speeds and self.basis_refined

    def to_dict(self) -> dict[str, Any]:
        return {
            "format": LIBRARY_FORMAT,
            "version": self.format_version,
            "rig": {"name": self.rig_name, "hash": self.rig_hash, "toml": self.rig_toml},
            "coupling_model": self.coupling_model,
            "code_version": self.code_version,
            "created_utc": self.created_utc,
            "grid": {k: list(v) for k, v in self.grid.items()},
            "unbalance_placement": self.unbalance_placement,
            "orders": list(self.orders),
            "channels": [[c.station, c.body, c.signal] for c in self.channels],
            "n_points": self.n_points,
            "n_done": self.n_done,
            "n_unstable": self.n_unstable,
            "counts": dict(self.counts),
            "basis_names": list(self.basis_names),
            "n_basis_speeds": self.n_basis_speeds,
            "n_basis_done": self.n_basis_done,
            "basis_tolerance": self.basis_tolerance,
            "basis_refined": self.basis_refined,
        }

    @classmethod
    def from_dict(cls, doc: Mapping[str, Any]) -> LibraryMetadata:
        if not isinstance(doc, Mapping) or doc.get("format") != LIBRARY_FORMAT:
            raise LibraryFormatError("not a couplingdx signature library (metadata names another format)")
        version = doc.get("version")
        if version != LIBRARY_VERSION:
            raise LibraryFormatError(
                f"library format version {version!r} is not supported: this couplingdx reads version {LIBRARY_VERSION} "
                "(rebuild the library)"
            )
        try:
            channels = []
            for station, body, signal in doc["channels"]:
                if body not in BODIES or signal not in SIGNALS:
                    raise ValueError(f"bad channel {station}/{body}/{signal}")
                channels.append(ChannelKey(int(station), body, signal))
            return cls(
                rig_name=str(doc["rig"]["name"]), rig_hash=str(doc["rig"]["hash"]), rig_toml=str(doc["rig"]["toml"]),
                coupling_model=str(doc["coupling_model"]), code_version=str(doc["code_version"]),
                created_utc=str(doc["created_utc"]),
                grid={str(k): tuple(float(x) for x in v) for k, v in doc["grid"].items()},
                orders=tuple(int(k) for k in doc["orders"]), channels=tuple(channels),
                n_points=int(doc["n_points"]), n_done=int(doc["n_done"]),
                unbalance_placement=str(doc.get("unbalance_placement", "")), format_version=int(version),
                counts={str(k): int(v) for k, v in doc.get("counts", {}).items()},
                n_unstable=int(doc.get("n_unstable", 0)),
                basis_names=tuple(str(b) for b in doc.get("basis_names", ())),
                n_basis_speeds=int(doc.get("n_basis_speeds", 0)),
                n_basis_done=int(doc.get("n_basis_done", 0)),
                basis_tolerance=float(doc.get("basis_tolerance", 0.0)),
                basis_refined=bool(doc.get("basis_refined", False)),
            )
        except (KeyError, TypeError, ValueError, AttributeError) as exc:
            raise LibraryFormatError(f"library metadata is malformed: {type(exc).__name__}: {exc}") from None


@dataclass(frozen=True)
class SignatureLibrary:
    """Signatures over a grid: per-point labels (n,) and harmonics (n, channels, orders); arrays read-only."""

    metadata: LibraryMetadata
    speed_hz: np.ndarray
    offset_m: np.ndarray
    angle_rad: np.ndarray
    unbalance_kg_m: np.ndarray
    condition: np.ndarray
    stable: np.ndarray
    spectral_radius: np.ndarray
    done: np.ndarray
    amplitude: np.ndarray
    phase_rad: np.ndarray
    basis_speed_hz: np.ndarray
    basis_done: np.ndarray
    basis_real: np.ndarray
    basis_imag: np.ndarray

    def __post_init__(self) -> None:
        m = self.metadata
        n = m.n_points
        shape = (n, len(m.channels), len(m.orders))
        for name, dtype in _POINT_ARRAYS.items():
            self._freeze(name, dtype, (n,))
        for name, dtype in _HARMONIC_ARRAYS.items():
            self._freeze(name, dtype, shape)
        nb = m.n_basis_speeds
        self._freeze("basis_speed_hz", np.float64, (nb,))
        self._freeze("basis_done", np.bool_, (nb,))
        for name in ("basis_real", "basis_imag"):
            self._freeze(name, np.float32, (nb, len(m.basis_names), len(m.channels), len(m.orders)))

    def _freeze(self, name: str, dtype: type, shape: tuple[int, ...]) -> None:
        arr = np.asarray(getattr(self, name), dtype=dtype)
        if arr.shape != shape:
            raise LibraryFormatError(f"library array {name!r} has shape {arr.shape}, expected {shape}")
        if arr.flags.writeable:
            arr = arr.copy()
            arr.setflags(write=False)
        object.__setattr__(self, name, arr)

    def __len__(self) -> int:
        return self.metadata.n_points

    @property
    def conditions(self) -> tuple[str, ...]:
        """Condition label of every point."""
        return tuple(CONDITIONS[c] for c in self.condition)

    @property
    def complete(self) -> bool:
        """Every grid point and every basis speed computed, and the basis table's sampling refined."""
        return bool(self.done.all() and self.basis_done.all() and self.metadata.basis_refined)

    def bases(self) -> LibraryBases:
        """The basis table as an interpolator (`diagnostics.bases.LibraryBases`)."""
        if not self.basis_done.all() or len(self.basis_speed_hz) < 2 or not self.metadata.basis_refined:
            raise LibraryFormatError("this library has no complete basis table (rebuild it with this couplingdx)")
        values = self.basis_real.astype(float) + 1j * self.basis_imag.astype(float)
        return LibraryBases(self.basis_speed_hz, self.metadata.basis_names, self.metadata.channels,
                            self.metadata.orders, values)

    def signature(self, index: int) -> Signature:
        """The signature of grid point ``index`` (IndexError past the end, ValueError if not computed)."""
        if not self.done[index]:
            raise ValueError(f"library point {index} has not been computed (an interrupted build)")
        m = self.metadata
        return Signature(
            rig=m.rig_name, rig_hash=m.rig_hash, coupling_model=m.coupling_model,
            speed_hz=float(self.speed_hz[index]),
            excitation=Excitation(offset_m=float(self.offset_m[index]), angle_rad=float(self.angle_rad[index]),
                                  unbalance_kg_m=(float(self.unbalance_kg_m[index]),) if self.unbalance_kg_m[index]
                                  else ()),
            orders=m.orders, channels=m.channels,
            amplitude=self.amplitude[index].astype(float), phase_rad=self.phase_rad[index].astype(float),
            solver=SolverSummary(method="library", stable=bool(self.stable[index]),
                                 floquet_spectral_radius=float(self.spectral_radius[index]), wall_s=0.0),
        )

    def summary(self) -> dict[str, Any]:
        """Counts per condition and of unstable points, among the computed ones."""
        done = self.done
        return {
            "points": int(len(self)),
            "computed": int(done.sum()),
            "basis_speeds": int(len(self.basis_speed_hz)),
            "basis_computed": int(self.basis_done.sum()),
            "counts": dict(Counter(np.array(self.conditions)[done].tolist())),
            "unstable": int((~self.stable & done).sum()),
        }

    def with_metadata_counts(self) -> SignatureLibrary:
        """Return a copy whose metadata carries the current counts (written into the file)."""
        s = self.summary()
        meta = replace(self.metadata, n_done=s["computed"], counts=s["counts"], n_unstable=s["unstable"],
                       n_basis_done=s["basis_computed"])
        return replace(self, metadata=meta)

    def save(self, path: str | Path) -> None:
        """Write the library atomically (a temporary file in the same folder, then a rename)."""
        lib = self.with_metadata_counts()
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
        try:
            with os.fdopen(fd, "wb") as handle, zipfile.ZipFile(handle, "w", zipfile.ZIP_STORED) as archive:
                archive.writestr("metadata.json", json.dumps(lib.metadata.to_dict(), sort_keys=True))
                for name in _ALL_ARRAYS:
                    buffer = io.BytesIO()
                    np.lib.format.write_array(buffer, getattr(lib, name), allow_pickle=False)
                    archive.writestr(f"{name}.npy", buffer.getvalue())
                handle.flush()
                os.fsync(handle.fileno())
            os.replace(tmp, path)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise

    @classmethod
    def load(cls, path: str | Path) -> SignatureLibrary:
        """Read a library file; raise `LibraryFormatError` for anything that is not a valid current-version file."""
        with _open(path) as archive:
            metadata = _metadata(archive, path)
            arrays = {}
            for name in _ALL_ARRAYS:
                try:
                    with archive.open(f"{name}.npy") as member:
                        arrays[name] = np.lib.format.read_array(member, allow_pickle=False)
                except KeyError:
                    raise LibraryFormatError(f"{_name(path)} is not a complete library: array {name!r} is missing") \
                        from None
                except (ValueError, OSError, EOFError, zipfile.BadZipFile, MemoryError, NotImplementedError,
                        RuntimeError, zlib.error) as exc:
                    raise LibraryFormatError(f"{_name(path)}: array {name!r} is corrupt ({exc})") from None
        try:
            library = cls(metadata=metadata, **arrays)
        except (ValueError, TypeError) as exc:
            raise LibraryFormatError(f"{_name(path)}: arrays do not fit the metadata ({exc})") from None
        if library.condition.size and int(library.condition.max()) >= len(CONDITIONS):
            raise LibraryFormatError(f"{_name(path)}: a condition code is out of range")
        if np.any(np.diff(library.basis_speed_hz) <= 0):
            raise LibraryFormatError(f"{_name(path)}: the basis table's speeds are not increasing")
        return library


def read_metadata(path: str | Path) -> LibraryMetadata:
    """Read only the metadata of a library file (no array is loaded)."""
    with _open(path) as archive:
        return _metadata(archive, path)


def _name(path: str | Path) -> str:
    return repr(str(path))


def _open(path: str | Path) -> zipfile.ZipFile:
    try:
        return zipfile.ZipFile(path, "r")
    except FileNotFoundError:
        raise LibraryFormatError(f"library {_name(path)} does not exist") from None
    except IsADirectoryError:
        raise LibraryFormatError(f"library {_name(path)} is a directory") from None
    except (zipfile.BadZipFile, OSError, EOFError, NotImplementedError, RuntimeError) as exc:
        raise LibraryFormatError(
            f"{_name(path)} is not a couplingdx signature library, or it is truncated ({exc})"
        ) from None


def _metadata(archive: zipfile.ZipFile, path: str | Path) -> LibraryMetadata:
    try:
        if archive.getinfo("metadata.json").file_size > 64 * 2**20:
            raise LibraryFormatError(f"{_name(path)}: metadata.json is implausibly large")
        raw = archive.read("metadata.json")
    except KeyError:
        raise LibraryFormatError(f"{_name(path)} is not a couplingdx signature library (no metadata.json)") from None
    except (zipfile.BadZipFile, OSError, EOFError, NotImplementedError, RuntimeError, zlib.error) as exc:
        raise LibraryFormatError(f"{_name(path)}: metadata is corrupt ({exc})") from None
    try:
        doc = json.loads(raw)
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise LibraryFormatError(f"{_name(path)}: metadata is not JSON ({exc})") from None
    return LibraryMetadata.from_dict(doc)
