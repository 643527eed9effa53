"""The diagnosis workers: what runs in the service's worker processes (or on Dask), apart from the engine.

A worker reads a record (or a stored upload), diagnoses it against a library it caches per process, and
hands back the document with the record's plot data under `PLOTS_KEY`. Everything here is a plain function
of picklable arguments, so the local process pool and a Dask cluster run the same code.

Records and machines (`machine_problem`): a record naming another *registered* machine than the one it is
posted to is refused; one naming an unregistered machine is diagnosed as the machine it was posted to, with
a warning.
"""

from __future__ import annotations

import logging
import multiprocessing
import os
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from diagnostics.bases import LibraryBases
from diagnostics.errors import DiagnosticsError, RecordFormatError
from diagnostics.io import read_all
from diagnostics.library import SignatureLibrary
from diagnostics.machine import MachineContext
from diagnostics.pipeline import diagnose
from diagnostics.points import PointSet
from diagnostics.records import Record
from service.parsed import load_records, save_records
from simulator.config import RigConfig
from simulator.workers import exit_with_parent

__all__ = ["PLOTS_KEY", "BatchTask", "RecordOutcome", "check_limits", "diagnose_file_in_worker", "diagnose_in_worker",
           "diagnose_record_in_worker", "machine_context", "machine_problem", "not_registered", "process_pool",
           "split_plots"]

BatchTask = tuple[str, str, dict[str, Any], dict[str, Any]] | str | None
"""Per machine, for a batch worker: (library path, rig TOML, library info, machine metadata), None while the
library is being built, or why the machine's records cannot be diagnosed."""
PLOTS_KEY = "_plots"
"""Key under which a worker hands back a diagnosis' plot data beside its document; the engine takes it out and
stores it apart (`Repository.put_plots`), so the document stays as it was."""

log = logging.getLogger("couplingdx.service")


def machine_problem(target: str, named: str, registered: frozenset[str] | set[str]) -> tuple[str | None, str | None]:
    """(error, warning) for a record naming machine ``named`` diagnosed as machine ``target`` (module docstring)."""
    if not named or named == target:
        return None, None
    if named in registered:
        return (f"the record names machine {named!r}, which is registered: send it to /v1/machines/{named}/diagnoses "
                f"(it is not stored as machine {target!r})"), None
    return None, (f"the record names machine {named!r}, which is not registered; it was diagnosed and stored as "
                  f"machine {target!r}")


def not_registered(machine_id: str) -> str:
    """Why a record of an unregistered machine was not diagnosed, and how to register it."""
    return (f"it names machine {machine_id!r}, which is not registered: register it with POST /v1/machines "
            f'{{"id": "{machine_id}", "rig": "paper"}} (or its own rig_toml), then retry the file with '
            "POST /v1/jobs/{job_id}/retry")


@dataclass(frozen=True)
class RecordOutcome:
    """What became of one record of a batch file: its diagnosis document, or why it has none."""

    index: int
    machine_id: str
    doc: dict[str, Any] | None = None
    error: str | None = None
    library_pending: bool = False
    """The record's machine has no library yet: the file is run again once it is built."""
    machines: tuple[str, ...] = ()
    """With ``library_pending``: the machine of every record in the file (so the next attempt need not parse it)."""
    warnings: tuple[str, ...] = ()
    """What the reader noticed about the record (also in its diagnosis)."""


def process_pool(workers: int | None = None) -> ProcessPoolExecutor:
    """Diagnosis workers, one per core by default (spawned: the service process runs threads)."""
    return ProcessPoolExecutor(max_workers=workers or max(1, len(os.sched_getaffinity(0))),
                               mp_context=multiprocessing.get_context("spawn"), initializer=_worker_init,
                               initargs=(os.getpid(),))


_WORKER_BASES: dict[str, LibraryBases] = {}


def _worker_init(parent_pid: int) -> None:
    from threadpoolctl import threadpool_limits

    from service.logs import configure_worker_logging

    configure_worker_logging()
    threadpool_limits(limits=1, user_api="blas")
    exit_with_parent(parent_pid)


def _worker_bases(library_path: str) -> LibraryBases:
    bases = _WORKER_BASES.get(library_path)
    if bases is None:
        bases = _WORKER_BASES[library_path] = SignatureLibrary.load(library_path).bases()
    return bases


def split_plots(doc: dict[str, Any]) -> tuple[dict[str, Any], dict[str, Any] | None]:
    """(the diagnosis document, its plot data or None) of what a worker returned (`PLOTS_KEY`)."""
    if PLOTS_KEY not in doc:
        return doc, None
    doc = dict(doc)
    return doc, doc.pop(PLOTS_KEY)


def machine_context(metadata: dict[str, Any] | None, coupling_stations: tuple[int, ...]) -> MachineContext:
    """The machine's metadata as the diagnosis reads it; the rig's coupling stations unless it names its own."""
    machine = MachineContext.from_mapping(metadata, source="machine metadata") if metadata else MachineContext()
    if not machine.coupling_stations:
        machine = replace(machine, coupling_stations=coupling_stations)
    return machine


def _with_plots(doc: dict[str, Any], record: Record, diagnosis: Any, machine: MachineContext) -> dict[str, Any]:
    """The document with the record's plot data under `PLOTS_KEY`; a record whose plots cannot be drawn (no
    probe pair resolves, a degenerate angle) keeps its diagnosis, and the log says why."""
    from diagnostics.plots import history_point, plot_data

    try:
        plots = plot_data(record, diagnosis.speed, machine)
    except (ArithmeticError, ValueError, np.linalg.LinAlgError):
        log.warning("the plot data of a record could not be computed", exc_info=True)
        plots = {}
    return {**doc, PLOTS_KEY: {"plots": plots, "history": history_point(doc)}}


def diagnose_record_in_worker(library_path: str, rig_toml: str, info: dict[str, Any], record: Record,
                              metadata: dict[str, Any] | None = None) -> dict[str, Any]:
    """Diagnose one record in a worker process (the library's bases are cached per process), with the
    machine's ``metadata`` (speed range, keyphasor angle, rotation, reference gaps, points); the document
    carries the record's plot data under `PLOTS_KEY`.

    A record the diagnostics fail on with an arithmetic or value error (an absurd sample rate, say) is bad
    input, answered 422 with the error, never a 500; the traceback goes to the log for the diagnostics.
    """
    rig = RigConfig.from_toml_text(rig_toml)
    machine = machine_context(metadata, tuple(s for c in rig.couplings for s in c.stations))
    try:
        diagnosis = diagnose(record, _worker_bases(library_path), machine=machine, library=info)
        return _with_plots(diagnosis.to_dict(), record, diagnosis, machine)
    except DiagnosticsError:
        raise
    except (ArithmeticError, ValueError, IndexError) as exc:
        log.warning("the diagnostics failed on a record", exc_info=True,
                    extra={"sample_rate_hz": record.sample_rate_hz, "samples": record.n_samples})
        raise RecordFormatError(f"the record could not be diagnosed ({type(exc).__name__}: {exc})") from None


def diagnose_file_in_worker(path: str, parsed_path: str, machine_id: str | None, tasks: dict[str, BatchTask],
                            registered: frozenset[str], max_samples: int, max_channels: int) -> list[RecordOutcome]:
    """Read a stored upload (or the records parsed out of it by an earlier attempt) and diagnose each record
    for its machine (``machine_id``, if given, is the batch's); a file that cannot be read raises, a record
    that cannot be diagnosed is an outcome. While a library is pending the parsed records are kept."""
    records = load_records(Path(parsed_path))
    fresh = records is None
    if records is None:  # a batch for one machine reads its files through that machine's points
        task = tasks.get(machine_id) if machine_id else None
        points = machine_context(task[3], ()).points if isinstance(task, tuple) else PointSet()
        records = read_all(path, max_samples=max_samples, max_channels=max_channels, points=points)
    machines = [machine_id or record.machine_id for record in records]
    pending = next((m for m in machines if m in tasks and tasks[m] is None), None)
    if pending is not None:  # diagnose nothing until every library the file needs is built
        if fresh:
            save_records(records, Path(parsed_path))
        return [RecordOutcome(machines.index(pending), pending, library_pending=True,
                              machines=tuple(record.machine_id for record in records))]
    outcomes = []
    for index, (record, machine) in enumerate(zip(records, machines, strict=True)):
        error, warning = machine_problem(machine, record.machine_id, registered) if machine_id else (None, None)
        task = tasks.get(machine, not_registered(machine))
        if error or isinstance(task, str):
            outcomes.append(RecordOutcome(index, machine, error=f"record {index}: {error or task}",
                                          warnings=record.warnings))
            continue
        try:
            check_limits(record, max_samples, max_channels)
            doc = diagnose_record_in_worker(*task[:3], record, task[3])  # type: ignore[index]
            if warning:
                doc = {**doc, "machine_id": machine, "warnings": [*doc["warnings"], warning]}
            outcomes.append(RecordOutcome(index, machine, doc=doc, warnings=record.warnings))
        except (DiagnosticsError, ValueError) as exc:
            outcomes.append(RecordOutcome(index, machine, error=f"record {index}: {exc}", warnings=record.warnings))
    return outcomes


def check_limits(record: Record, max_samples: int, max_channels: int) -> None:
    """Refuse records the service will not diagnose (too many channels or samples)."""
    if len(record.channels) > max_channels:
        raise RecordFormatError(f"record has {len(record.channels)} channels, over the limit of {max_channels}")
    total = record.n_samples * len(record.channels)
    if total > max_samples:
        raise RecordFormatError(f"record of {total} samples is over the limit of {max_samples}")


def diagnose_in_worker(library_path: str, rig_toml: str, info: dict[str, Any], data: bytes,
                       max_samples: int, max_channels: int, metadata: dict[str, Any] | None = None
                       ) -> list[dict[str, Any]]:
    """Diagnose every record of ``data`` in a worker process, read through the machine's measurement points."""
    points = machine_context(metadata, ()).points
    docs = []
    for record in read_all(data, max_samples=max_samples, max_channels=max_channels, points=points):
        check_limits(record, max_samples, max_channels)
        docs.append(diagnose_record_in_worker(library_path, rig_toml, info, record, metadata))
    return docs
