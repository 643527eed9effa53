"""couplingdx: simulate signatures, build signature libraries, synthesise sensor records.

Usage::

    couplingdx simulate [--rig paper|PATH.toml] [--speed-rpm R] [--offset-mm A] [--angle-mrad PHI]
                        [--unbalance-kgm M] [--coupling-model li-yu-2001|consistent] [--rotating]
                        [--format table|json] [-o FILE]
    couplingdx library build [--rig ...] [--speed-rpm 2400:3600:7] [--offset-mm 0:0.5:11]
                        [--angle-mrad 0:8.8:9] [--unbalance-kgm ...] [--workers N] [--dask ADDRESS]
                        [--resume] -o LIB
    couplingdx library show LIB | couplingdx library default [--rig ...]
    couplingdx diagnose RECORD [--library LIB | --rig ... [--exact]] [--format table|json] [-o FILE]
    couplingdx serve [--host H] [--port P] [--data-dir DIR] [--dev]
    couplingdx keys create --name N | keys list | keys revoke NAME_OR_ID   [--data-dir DIR]
    couplingdx records synth [operating point] [--layout full|lateral] [...] -o REC.json|REC.npz
    couplingdx records evalset [-n 300] [--seed 0] -o DIR

Exit codes: 0 success (an unstable orbit is reported on stderr and in the output), 2 bad input,
3 solver failure, or for ``serve`` a service that cannot start (its data directory is in use, its port
is taken), 130 interrupted (a library build keeps its finished points for --resume).
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence
from pathlib import Path

from service.cli.common import EXIT_BAD_INPUT, EXIT_INTERRUPTED, EXIT_OK, EXIT_SOLVER
from service.cli.formatting import format_diagnosis, format_table
from simulator.constants import COUPLING_MODELS

__all__ = ["EXIT_BAD_INPUT", "EXIT_INTERRUPTED", "EXIT_OK", "EXIT_SOLVER", "format_diagnosis", "format_table", "main"]

_HANDLERS = {
    ("simulate", None): ("simulate", "run"),
    ("library", "build"): ("library", "build"),
    ("library", "show"): ("library", "show"),
    ("library", "default"): ("library", "default"),
    ("diagnose", None): ("diagnose", "run"),
    ("serve", None): ("serve", "run"),
    ("keys", "create"): ("keys", "create"),
    ("keys", "list"): ("keys", "listing"),
    ("keys", "revoke"): ("keys", "revoke"),
    ("records", "synth"): ("records", "synth"),
    ("records", "evalset"): ("records", "evalset"),
}
"""(command, subcommand) -> (module of service.cli, handler): a handler's module is imported only when it runs."""


class _Parser(argparse.ArgumentParser):
    """argparse that reports bad arguments in one line with exit code 2."""

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(EXIT_BAD_INPUT, f"couplingdx: error: {message}\n")


def _parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="couplingdx", description="Gear-coupling misalignment diagnostics.")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    sim = sub.add_parser("simulate", help="steady-state harmonic signature of a rig at one operating point")
    _add_operating_point(sim)
    sim.add_argument("--orientation-deg", type=float, default=0.0,
                     help="direction of the misalignment from vertical towards horizontal, degrees (default 0)")
    sim.add_argument("--coupling", type=int, default=0, help="index of the misaligned coupling (default 0)")
    sim.add_argument("--rotating", action="store_true", help="add rotating-frame xi, eta channels")
    sim.add_argument("--format", choices=("table", "json"), default="table")
    sim.add_argument("-o", "--output", type=Path,
                     help="write to FILE instead of standard output; FILE.mcap: the time history in MCAP")
    sim.add_argument("--duration-s", type=float, default=2.0, help="time history length for -o FILE.mcap")
    sim.add_argument("--sample-rate-hz", type=float, default=10000.0, help="time history rate for -o FILE.mcap")

    lib = sub.add_parser("library", help="signature libraries: build, show, default").add_subparsers(
        dest="library_command", required=True, parser_class=_Parser)
    build = lib.add_parser("build", help="solve a grid of operating points into a library file")
    build.add_argument("--rig", default="paper", help="bundled rig name or a TOML file (default: paper)")
    build.add_argument("--speed-rpm", default="2400:3600:7", help="START:STOP:COUNT or a value (default 2400:3600:7)")
    build.add_argument("--offset-mm", default="0:0.5:11", help="parallel misalignment axis, mm (default 0:0.5:11)")
    build.add_argument("--angle-mrad", default="0:8.8:9", help="angular misalignment axis, mrad (default 0:8.8:9)")
    build.add_argument("--unbalance-kgm", default="0", help="unbalance axis, kg m at every disc (default 0)")
    build.add_argument("--coupling-model", choices=COUPLING_MODELS, default="li-yu-2001")
    build.add_argument("--basis-step-rpm", type=float, default=None,
                       help="widest speed spacing of the adaptive basis table the diagnostics interpolate, rpm "
                            "(default 50; refined near resonances)")
    build.add_argument("--workers", type=int, default=None, help="local worker processes (default: all cores)")
    build.add_argument("--dask", metavar="ADDRESS", help="run on an existing Dask cluster (tcp://HOST:PORT)")
    build.add_argument("--resume", action="store_true", help="keep the points of an interrupted build (LIB.partial)")
    build.add_argument("-o", "--output", type=Path, required=True, help="library file to write")
    show = lib.add_parser("show", help="print a library's metadata and summary")
    show.add_argument("library", type=Path)
    show.add_argument("--format", choices=("text", "json"), default="text")
    default = lib.add_parser("default", help="build (once) and print the path of a rig's cached default library")
    default.add_argument("--rig", default="paper")
    default.add_argument("--workers", type=int, default=None)

    diag = sub.add_parser("diagnose", help="diagnose a vibration record (JSON, CSV or NPZ)")
    diag.add_argument("record", type=Path)
    diag.add_argument("--library", type=Path, help="signature library (default: the rig's cached default library)")
    diag.add_argument("--rig", default="paper", help="the machine's rig when no --library is given (default: paper)")
    diag.add_argument("--exact", action="store_true",
                      help="compute the bases with the simulator at the record's speed instead of the library table")
    diag.add_argument("--model-free", action="store_true",
                      help="no rig model: classify by the evidence rules alone (a stated, lower confidence)")
    diag.add_argument("--machine", type=Path, metavar="FILE",
                      help="machine metadata, JSON or TOML: speed_range_rpm, keyphasor_angle_deg, rotation, "
                           "reference_gaps_um, reference_gap_uncertainty_um, gap_uncertainty_um, coupling_stations, "
                           "bearing_clearances_um, points (the record may then name only its points)")
    diag.add_argument("--speed-range-rpm", metavar="LOW:HIGH", help="the machine's speed range (bounds the search)")
    diag.add_argument("--keyphasor-angle-deg", type=float, help="angle of the keyphasor probe from vertical")
    diag.add_argument("--rotation", choices=("x_to_y", "y_to_x"), help="sense of rotation (default x_to_y)")
    diag.add_argument("--reference", type=Path, metavar="RECORD",
                      help="a slow-roll or cold record: its static readings are the probes' reference gaps")
    diag.add_argument("--format", choices=("table", "json"), default="table")
    diag.add_argument("-o", "--output", type=Path, help="write to FILE instead of standard output")
    diag.add_argument("--annotate", type=Path, metavar="OUT.mcap",
                      help="also write the record(s) with the diagnosis as MCAP metadata")

    serve = sub.add_parser("serve", help="run the REST service (uvicorn)")
    serve.add_argument("--host", default=None, help="bind address (default 127.0.0.1, or COUPLINGDX_HOST)")
    serve.add_argument("--port", type=int, default=None, help="port (default 8000, or COUPLINGDX_PORT)")
    serve.add_argument("--data-dir", type=Path, default=None, help="data directory (default ./couplingdx-data)")
    serve.add_argument("--dev", action="store_true", help="development mode: loopback requests need no API key")
    serve.add_argument("--http", choices=("auto", "httptools", "h11"), default="auto",
                       help="uvicorn's HTTP parser (default auto: httptools if installed, else h11)")
    keys = sub.add_parser("keys", help="API keys").add_subparsers(dest="keys_command", required=True,
                                                                  parser_class=_Parser)
    data_dir_help = "data directory, as for serve (default COUPLINGDX_DATA_DIR, else ./couplingdx-data)"
    create = keys.add_parser("create", help="create an API key (printed once; only its hash is stored)")
    create.add_argument("--name", required=True, help="who uses the key (unique among active keys)")
    create.add_argument("--data-dir", type=Path, default=None, help=data_dir_help)
    listing = keys.add_parser("list", help="list the API keys (names, ids, dates; never the keys)")
    listing.add_argument("--data-dir", type=Path, default=None, help=data_dir_help)
    revoke = keys.add_parser("revoke", help="revoke an API key by name or id (at the service's next request)")
    revoke.add_argument("key", metavar="NAME_OR_ID")
    revoke.add_argument("--data-dir", type=Path, default=None, help=data_dir_help)

    rec = sub.add_parser("records", help="synthetic sensor records").add_subparsers(
        dest="records_command", required=True, parser_class=_Parser)
    synth = rec.add_parser("synth", help="one synthetic record of a simulated operating point")
    _add_operating_point(synth)
    synth.add_argument("--layout", choices=("full", "lateral"), default="full",
                       help="full: XY probes everywhere + torsional; lateral: XY probes at the bearings")
    synth.add_argument("--probes", help="stations with XY probe pairs, comma-separated (overrides --layout)")
    synth.add_argument("--probe-angle-deg", type=float, default=0.0, help="angle of the X probes from vertical")
    synth.add_argument("--torsional", help="stations with torsional sensors, comma-separated")
    synth.add_argument("--no-keyphasor", action="store_true")
    synth.add_argument("--sample-rate-hz", type=float, default=8000.0)
    synth.add_argument("--duration-s", type=float, default=2.0)
    synth.add_argument("--noise-lateral-um", type=float, default=0.2, help="RMS probe noise, um (default 0.2)")
    synth.add_argument("--noise-torsional-urad", type=float, default=1.0, help="RMS torsional noise, urad")
    synth.add_argument("--drift", type=float, default=0.0, help="relative speed change over the record")
    synth.add_argument("--start-phase-deg", type=float, default=None, help="shaft angle at t=0 (default random)")
    synth.add_argument("--known-speed", action="store_true", help="write the speed into the record")
    synth.add_argument("--seed", type=int, default=None)
    synth.add_argument("--machine-id", default="synthetic")
    synth.add_argument("-o", "--output", type=Path, required=True, help="record file (.json or .npz)")
    evalset = rec.add_parser("evalset", help="a seeded set of synthetic records with their truth")
    evalset.add_argument("--rig", default="paper")
    evalset.add_argument("-n", "--n-records", type=int, default=300)
    evalset.add_argument("--seed", type=int, default=0)
    evalset.add_argument("--speed-rpm", default="2400:3600", help="MIN:MAX (default 2400:3600)")
    evalset.add_argument("--realism", choices=("model", "field"), default="model",
                         help="model: the library's own rig and sensors; field: records the diagnostics did not make "
                              "(perturbed rigs, the reference solver, field sensors, flexible couplings)")
    evalset.add_argument("--workers", type=int, default=1, help="processes generating the records")
    evalset.add_argument("-o", "--output", type=Path, required=True, help="directory to write")
    return parser



def _add_operating_point(p: argparse.ArgumentParser) -> None:
    p.add_argument("--rig", default="paper", help="bundled rig name or a TOML file (default: paper)")
    p.add_argument("--speed-rpm", type=float, default=None,
                   help="shaft speed, rpm (default: the paper's 314.16 rad/s)")
    p.add_argument("--offset-mm", type=float, default=0.2, help="parallel misalignment, mm (default 0.2)")
    p.add_argument("--angle-mrad", type=float, default=4.4, help="angular misalignment, mrad (default 4.4)")
    p.add_argument("--unbalance-kgm", type=float, default=0.0,
                   help="residual unbalance m*e at every disc, kg m, in phase (default 0)")
    p.add_argument("--coupling-model", choices=COUPLING_MODELS, default="li-yu-2001")


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; return the exit code."""
    try:
        args = _parser().parse_args(argv)
    except SystemExit as exc:  # --help, or a bad argument already reported in one line
        return int(exc.code or 0)
    from diagnostics.errors import DiagnosticsError
    from service.exceptions import ServiceError
    from simulator.errors import ConvergenceError, ModelError

    sub = (getattr(args, "library_command", None) or getattr(args, "records_command", None)
           or getattr(args, "keys_command", None))
    module, name = _HANDLERS[(args.command, sub)]
    handler = getattr(importlib.import_module(f"service.cli.{module}"), name)
    try:
        return handler(args)
    except (ModelError, DiagnosticsError, ServiceError) as exc:
        print(f"couplingdx: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except ConvergenceError as exc:
        print(f"couplingdx: solver failed: {exc}", file=sys.stderr)
        return EXIT_SOLVER
