"""``couplingdx diagnose``: diagnose a vibration record against a library's basis table or the simulator."""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

from service.cli.common import EXIT_OK, write_mcap_file, write_text

__all__ = ["run"]


def run(args: argparse.Namespace) -> int:
    """Diagnose every record in the file and print (or write) the reports."""
    from diagnostics.io import read_all as read_all_records
    from diagnostics.library import SignatureLibrary
    from diagnostics.pipeline import BasesProvider, diagnose
    from simulator.config import RigConfig
    from simulator.errors import ModelError
    from simulator.examples import load_rig

    records = read_all_records(args.record, points=machine_context(args, ()).points)
    if args.library is not None and args.exact:
        raise ModelError("--exact and --library exclude each other: --exact uses the --rig and the simulator")
    if args.model_free and (args.library is not None or args.exact):
        raise ModelError("--model-free uses no rig model: it excludes --library and --exact")
    if args.model_free:
        machine = machine_context(args, ())
        diagnoses = [diagnose(record, None, machine=machine, library={"source": "none (model-free)"})
                     for record in records]
        return _emit(args, records, diagnoses)
    if args.library is not None:
        library = SignatureLibrary.load(args.library)
        path = args.library
    elif not args.exact:
        from simulator.defaults import default_library, default_library_path

        rig = load_rig(args.rig)
        path = default_library_path(rig)
        if not path.exists():
            print(f"couplingdx: building the default library of {rig.name!r} (once) into {path}", file=sys.stderr)
        library, path = default_library(rig)
    if args.exact:
        from simulator.bases import SimulatorBases

        rig = load_rig(args.rig)
        provider: BasesProvider = SimulatorBases(rig)
        info = {"rig": rig.name, "rig_hash": rig.config_hash(), "coupling_model": "li-yu-2001",
                "source": "simulator (exact bases at the record's speed)"}
    else:
        rig = RigConfig.from_toml_text(library.metadata.rig_toml, source=f"rig stored in {path}")
        provider = library.bases()
        meta = library.metadata
        info = {"rig": meta.rig_name, "rig_hash": meta.rig_hash, "coupling_model": meta.coupling_model,
                "code_version": meta.code_version, "created_utc": meta.created_utc, "path": str(path),
                "source": "library basis table"}
    machine = machine_context(args, tuple(s for c in rig.couplings for s in c.stations))
    diagnoses = [diagnose(record, provider, machine=machine, library=info) for record in records]
    return _emit(args, records, diagnoses)


def machine_context(args: argparse.Namespace, coupling_stations: tuple[int, ...]) -> Any:
    """The machine metadata of the command line: a --machine file (with its measurement points, which the
    record's signals may name), then the single flags over it."""
    from dataclasses import replace

    from diagnostics.errors import RecordFormatError
    from diagnostics.machine import MachineContext

    machine = MachineContext(coupling_stations=coupling_stations)
    if args.machine is not None:
        source = f"machine metadata {str(args.machine)!r}"
        machine = MachineContext.from_mapping(_read_table(args.machine), source=source)
        if not machine.coupling_stations:
            machine = replace(machine, coupling_stations=coupling_stations)
    changes: dict[str, Any] = {}
    if args.speed_range_rpm:
        try:
            low, high = (float(v) for v in args.speed_range_rpm.split(":"))
        except ValueError:
            raise RecordFormatError(f"--speed-range-rpm={args.speed_range_rpm!r} must be LOW:HIGH") from None
        changes["speed_range_hz"] = (low / 60.0, high / 60.0)
    if args.keyphasor_angle_deg is not None:
        changes["keyphasor_angle_rad"] = math.radians(args.keyphasor_angle_deg)
    if args.rotation:
        changes["rotation"] = args.rotation
    if args.reference is not None:
        changes["reference_gaps_m"] = _reference_gaps(args.reference, machine.points)
    return replace(machine, **changes) if changes else machine


def _read_table(path: Path) -> Any:
    import tomllib

    from diagnostics.errors import RecordFormatError

    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise RecordFormatError(f"cannot read machine metadata {str(path)!r}: {exc}") from None
    try:
        return json.loads(text) if text.lstrip().startswith("{") else tomllib.loads(text)
    except (json.JSONDecodeError, tomllib.TOMLDecodeError, RecursionError) as exc:
        raise RecordFormatError(f"machine metadata {str(path)!r} is neither JSON nor TOML: {exc}") from None


def _reference_gaps(path: Path, points: Any) -> dict[str, float]:
    """Each lateral channel's mean over a slow-roll (or cold) record: the probe's reference gap (m)."""
    from diagnostics.io import read

    record = read(path, points=points)
    return {c.name: float(c.samples.mean()) for c in record.channels if c.kind.startswith("lateral")}


def _emit(args: argparse.Namespace, records: list[Any], diagnoses: list[Any]) -> int:
    from service.cli.formatting import format_diagnosis

    if args.format == "json":
        docs = [d.to_dict() for d in diagnoses]
        text = json.dumps(docs[0] if len(docs) == 1 else docs) + "\n"
    else:
        text = "\n".join(format_diagnosis(d) for d in diagnoses)
    if args.annotate:
        summaries = {d.machine_id: {"condition": d.condition, "confidence": round(d.confidence, 4),
                                    "offset_m": d.offset_m.estimate, "angle_rad": d.angle_rad.estimate}
                     for d in diagnoses}
        write_mcap_file(records, args.annotate, summaries)
    if args.output:
        write_text(args.output, text)
    else:
        sys.stdout.write(text)
    return EXIT_OK
