"""What the service does, apart from HTTP: machines' libraries, diagnoses of uploaded records, batch jobs.

The job functions are idempotent: a batch file re-run after a crash stores each record's diagnosis once
(the repository keys them by batch, file checksum and record index), so killing the process at any
point loses no accepted upload and duplicates no result.

Records and machines: a record names a machine (``machine_id``) and is posted to one (the path, or a
batch's ``machine_id``). When they differ and the record's machine is **registered**, the record is
refused (422, or that record fails in a batch): it is another machine's data, and storing it would
corrupt this machine's trend. When the record names a machine that is not registered (an acquisition
system's own name, ``synthetic``), it is diagnosed as the machine it was posted to, with a warning.
"""

from __future__ import annotations

import asyncio
import json
import logging
import threading
import time
from concurrent.futures import Executor
from concurrent.futures.process import BrokenProcessPool
from typing import Any

from diagnostics.errors import DiagnosticsError, RecordFormatError
from diagnostics.library import read_metadata
from service.blobs import Blobs
from service.exceptions import Conflict, JobFailed, LibraryNotReady, RetryJob, UnknownMachine
from service.libraries import LibraryStore
from service.metrics import Metrics
from service.repository import Repository
from service.settings import Settings
from service.worker import (
    BatchTask,
    RecordOutcome,
    diagnose_file_in_worker,
    machine_problem,
    process_pool,
    split_plots,
)
from simulator.config import RigConfig
from simulator.examples import reference_rig

__all__ = ["BatchTask", "Engine", "LibraryNotReady", "RecordOutcome", "RetryJob", "UnknownMachine",
           "machine_problem"]

log = logging.getLogger("couplingdx.service")


class Engine:
    """Domain operations shared by the routes and the job runner."""

    def __init__(self, settings: Settings, repo: Repository, blobs: Blobs, metrics: Metrics) -> None:
        self.settings, self.repo, self.blobs, self.metrics = settings, repo, blobs, metrics
        self.libraries = LibraryStore(settings)
        self.stopping = threading.Event()
        """Set when the service stops: a running library build checkpoints and gives its job back."""
        self._info: dict[str, dict[str, Any]] = {}
        self._solo_jobs: set[str] = set()
        """Batch jobs whose pool broke under them: they run again alone (`_run_solo`)."""
        self._lock = threading.Lock()
        self._library_lock = threading.Lock()
        self._solo_lock = threading.Lock()
        self._reports: dict[str, asyncio.Lock] = {}
        # Diagnoses are CPU-bound and hold the GIL for much of their time: they run in worker processes,
        # as many as there are cores (or on a Dask cluster), and the requests beyond that wait their turn.
        self.dask_client: Any = None
        self.executor: Executor
        if settings.dask_address:
            from distributed import Client

            self.dask_client = Client(settings.dask_address, timeout="10s")
            self.executor = self.dask_client.get_executor(pure=False)
        else:
            self.executor = process_pool()

    async def run_in_pool(self, fn: Any, *args: Any) -> Any:
        """Run ``fn(*args)`` on the diagnosis executor from async code.

        When a worker dies every call in flight fails, so a broken pool is replaced and the call run again
        alone (`_run_solo`); only a death there is this call's doing: `RetryJob`, a 503.
        """
        import asyncio

        loop = asyncio.get_running_loop()
        executor = self.executor
        try:
            return await loop.run_in_executor(executor, fn, *args)
        except BrokenProcessPool:
            self.replace_broken_pool(executor)
        try:
            return await loop.run_in_executor(None, self._run_solo, fn, *args)
        except BrokenProcessPool:
            raise RetryJob("a diagnosis worker process died on this request (out of memory?)") from None

    def _run_solo(self, fn: Any, *args: Any) -> Any:
        """Run ``fn(*args)`` in a fresh one-worker pool, one such call at a time: a worker that dies here
        was killed by this call, not by another one sharing its pool."""
        with self._solo_lock:
            pool = process_pool(workers=1)
            try:
                return pool.submit(fn, *args).result()
            finally:
                pool.shutdown(wait=True, cancel_futures=True)

    def replace_broken_pool(self, broken: Executor) -> None:
        """A worker process died (killed, out of memory): start a new pool so later diagnoses still run."""
        with self._lock:
            if self.executor is broken and self.dask_client is None:
                log.warning("a diagnosis worker process died: starting a new pool")
                self.executor = process_pool()
                broken.shutdown(wait=False, cancel_futures=True)

    def close(self) -> None:
        if self.dask_client is not None:
            self.executor.shutdown(wait=False)
            self.dask_client.close()
        else:  # waiting lets the pool release its semaphores: none is reported leaked at exit
            self.executor.shutdown(wait=True, cancel_futures=True)

    # machines and libraries
    def ensure_default_machine(self) -> None:
        name = self.settings.default_machine
        if name and self.repo.machine(name) is None:
            self.register_machine(name, "paper rig (Li & Yu 2001)", reference_rig())

    def register_machine(self, machine_id: str, name: str, rig: RigConfig) -> dict[str, Any]:
        row, changed = self.repo.upsert_machine(machine_id, name, rig.to_toml_text(), rig.config_hash())
        if changed:
            self.request_library(rig)
        return row

    def create_machine(self, machine_id: str, name: str, rig: RigConfig) -> dict[str, Any]:
        row = self.repo.create_machine(machine_id, name, rig.to_toml_text(), rig.config_hash())
        self.request_library(rig)
        return row

    def ensure_libraries(self) -> None:
        """At start-up: every machine's library is usable, found in the shared cache, or being built."""
        for row in self.repo.machines():
            self.request_library(RigConfig.from_toml_text(row["rig_toml"], source=f"rig of machine {row['id']!r}"))

    def request_library(self, rig: RigConfig, *, full: bool = False) -> str | None:
        """Make ``rig``'s library usable or under way: keep a usable one, adopt a verified file of the shared
        cache, else queue a build (unless one is); return the build's job id, if any. ``full`` also loads
        the arrays of the file being checked (a worker could not read it)."""
        rig_hash = rig.config_hash()
        with self._library_lock:
            row = self.repo.library(rig_hash)
            if row and row["status"] == "building" and row["job_id"]:
                job = self.repo.job(row["job_id"])
                if job and job["status"] in ("queued", "running"):
                    return row["job_id"]
            if row and row["status"] == "ready" and self.libraries.problem(row["path"], rig_hash, full=full) is None:
                return None
            path = self.libraries.path(rig)
            if self.libraries.problem(path, rig_hash, full=True) is None:
                self.repo.set_library(rig_hash, status="ready", path=str(path))
                self.repo.wake_jobs(rig_hash)
                log.info("library found in the shared cache", extra={"rig_hash": rig_hash, "path": str(path)})
                return None
            if row and row["status"] == "ready":
                log.warning("library not usable: rebuilding it", extra={
                    "rig_hash": rig_hash, "reason": self.libraries.problem(row["path"], rig_hash, full=full)})
            job_id = self.repo.add_job("library", {"rig_hash": rig_hash, "rig_toml": rig.to_toml_text()},
                                       lane="library", max_attempts=self.settings.job_max_attempts)
            self.repo.set_library(rig_hash, status="building", job_id=job_id)
            return job_id

    def library_state(self, rig_hash: str) -> dict[str, Any]:
        """A library's status (``ready`` only when its file is usable), with its build job's progress."""
        row = self.repo.library(rig_hash)
        if row is None:
            return {"rig_hash": rig_hash, "status": "missing", "job_id": None, "progress": None, "error": None}
        status = row["status"]
        error = row["error"]
        if status == "ready" and (problem := self.libraries.problem(row["path"], rig_hash)) is not None:
            status, error = "unusable", problem
        job = self.repo.job(row["job_id"]) if row["job_id"] else None
        state: dict[str, Any] = {"rig_hash": rig_hash, "status": status, "job_id": row["job_id"], "error": error,
                                 "progress": job["progress"] if job else None}
        if status == "building" and job:
            state["job_status"] = job["status"]
            started, progress = job.get("started"), job["progress"]
            if job["status"] == "running" and started and progress and progress > 0:
                state["remaining_s"] = round((time.time() - started) * (1 - progress) / progress, 1)
        return state

    def machine_rig(self, machine_id: str) -> RigConfig:
        row = self.repo.machine(machine_id)
        if row is None:
            raise UnknownMachine(f"machine {machine_id!r} is not registered")
        return RigConfig.from_toml_text(row["rig_toml"], source=f"rig of machine {machine_id!r}")

    def machine_metadata(self, machine_id: str) -> dict[str, Any]:
        """The machine's stored metadata (`MachineContext.to_mapping` form; empty if none)."""
        row = self.repo.machine(machine_id)
        return json.loads((row or {}).get("metadata") or "null") or {}

    def diagnosis_task(self, machine_id: str) -> tuple[str, str, dict[str, Any], dict[str, Any]]:
        """What a worker needs to diagnose for ``machine_id``: library path, rig TOML, library info, metadata.

        Raises `LibraryNotReady` while the library is not usable, queueing a build if none is under way, and
        `Conflict` if its build failed (until the rig changes or the build is retried).
        """
        rig = self.machine_rig(machine_id)
        rig_hash = rig.config_hash()
        lib = self.repo.library(rig_hash)
        if lib is not None and lib["status"] == "failed":  # another build would fail the same way
            raise Conflict(f"the signature library of machine {machine_id!r} failed to build: {lib['error']}; "
                           f"change the rig (PUT /v1/machines/{machine_id}) or build it again "
                           f"(POST /v1/jobs/{lib['job_id']}/retry)")
        if lib is None or (lib["status"] == "ready" and self.libraries.problem(lib["path"], rig_hash) is not None):
            job_id = self.request_library(rig)
            lib = self.repo.library(rig_hash)
            if lib is None or lib["status"] != "ready":
                raise LibraryNotReady(machine_id, job_id, "queued", rig_hash=rig_hash)
        if lib["status"] != "ready":
            job = self.repo.job(lib["job_id"]) if lib["job_id"] else None
            raise LibraryNotReady(machine_id, lib["job_id"], lib["status"], rig_hash=rig_hash,
                                  progress=job["progress"] if job else None)
        return (str(lib["path"]), rig.to_toml_text(), self._library_info(rig_hash, lib["path"]),
                self.machine_metadata(machine_id))

    def library_unreadable(self, machine_id: str, path: str) -> LibraryNotReady:
        """A worker could not read a library that verified: forget the verdict, rebuild, and say so."""
        self.libraries.forget(path)
        with self._lock:
            self._info = {k: v for k, v in self._info.items() if v.get("path") != path}
        rig = self.machine_rig(machine_id)
        job_id = self.request_library(rig, full=True)
        return LibraryNotReady(machine_id, job_id, "being rebuilt (its file was unreadable)",
                               rig_hash=rig.config_hash())

    def _library_info(self, rig_hash: str, path: str) -> dict[str, Any]:
        with self._lock:
            info = self._info.get(rig_hash)
        if info is None or info.get("path") != path:
            meta = read_metadata(path)
            info = {"rig": meta.rig_name, "rig_hash": meta.rig_hash, "coupling_model": meta.coupling_model,
                    "code_version": meta.code_version, "created_utc": meta.created_utc, "points": meta.n_points,
                    "path": path}
            with self._lock:
                self._info[rig_hash] = info
        return info

    def batch_tasks(self, machine_id: str | None) -> dict[str, BatchTask]:
        """What a worker needs to diagnose a batch file's records, per registered machine (only ``machine_id``
        when the batch names one): its diagnosis task; None while its library is not usable yet (a build is
        queued if none is under way); or why it has none."""
        rows = [self.repo.machine(machine_id)] if machine_id else self.repo.machines()
        tasks: dict[str, BatchTask] = {}
        for row in rows:
            if row is None:
                continue
            lib = self.repo.library(row["rig_hash"])
            if lib is not None and lib["status"] == "failed":
                tasks[row["id"]] = f"the signature library of machine {row['id']!r} failed to build: {lib['error']}"
                continue
            if lib is None or lib["status"] != "ready" or self.libraries.problem(lib["path"], row["rig_hash"]):
                tasks[row["id"]] = None
                continue
            try:
                tasks[row["id"]] = (str(lib["path"]), row["rig_toml"],
                                    self._library_info(row["rig_hash"], lib["path"]),
                                    json.loads(row.get("metadata") or "null") or {})
            except DiagnosticsError:
                tasks[row["id"]] = None
        return tasks

    def waiting_for(self, machine_id: str) -> LibraryNotReady:
        """The `LibraryNotReady` a job waiting for ``machine_id``'s library raises (queueing a build if needed)."""
        try:
            self.diagnosis_task(machine_id)
        except LibraryNotReady as exc:
            return exc
        except Conflict:  # it failed meanwhile: the next attempt fails the records with the reason
            pass
        rig = self.machine_rig(machine_id)
        return LibraryNotReady(machine_id, None, "ready since this file was read", rig_hash=rig.config_hash())

    def library_settled(self, rig_hash: str) -> bool:
        """Whether a job waiting for this library need wait no longer (it is ready, or failed)."""
        row = self.repo.library(rig_hash)
        return row is not None and row["status"] in ("ready", "failed")

    def build_library_job(self, job: dict[str, Any]) -> dict[str, Any]:
        payload = job["payload"]
        rig = RigConfig.from_toml_text(payload["rig_toml"])
        rig_hash = payload["rig_hash"]
        last = [0.0]

        def progress(p: Any) -> None:
            now = time.monotonic()
            if now - last[0] >= 0.5 or p.done >= p.total:
                last[0] = now
                self.repo.set_progress(job["id"], p.fraction)

        result = self.libraries.build(rig, stop=self.stopping, progress=progress, waiting=lambda: None)
        self.repo.set_library(rig_hash, status="ready", path=result["path"], job_id=job["id"])
        self.repo.wake_jobs(rig_hash)
        return result

    def job_failed(self, job: dict[str, Any], reason: str) -> None:
        """A job has failed for good: what depended on it learns why."""
        p = job["payload"]
        if job["kind"] == "library":
            self.repo.set_library(p["rig_hash"], status="failed", job_id=job["id"], error=reason)
            self.repo.wake_jobs(p["rig_hash"])  # waiting files fail their records with this reason
        elif job["kind"] == "batch_file":
            self.repo.set_batch_file(p["batch_id"], p["position"], status="failed", error=reason)
            self.blobs.parsed_path(p["sha256"]).unlink(missing_ok=True)

    def job_retrying(self, job: dict[str, Any], reason: str) -> None:
        if job["kind"] == "batch_file":
            p = job["payload"]
            self.repo.set_batch_file(p["batch_id"], p["position"], status="queued", error=reason)

    # diagnoses
    def count(self, docs: list[dict[str, Any]]) -> None:
        for doc in docs:
            self.metrics.diagnoses.labels(condition=doc["condition"]).inc()

    def registered(self) -> frozenset[str]:
        return frozenset(row["id"] for row in self.repo.machines())

    def store_record_diagnosis(self, machine_id: str, doc: dict[str, Any]) -> tuple[str, dict[str, Any]]:
        """Apply the machine rule (module docstring) to one posted record's diagnosis and store it."""
        error, warning = machine_problem(machine_id, doc.get("machine_id") or "", self.registered())
        if error:
            raise RecordFormatError(error)
        if warning:
            doc = {**doc, "machine_id": machine_id, "warnings": [*doc.get("warnings", []), warning]}
        doc, plots = split_plots(doc)
        self.count([doc])
        diagnosis_id, _ = self.repo.add_diagnosis(machine_id=machine_id, doc=doc)
        if plots is not None:
            self.repo.put_plots(diagnosis_id, history=plots["history"], plots=plots["plots"])
        return diagnosis_id, self.repo.diagnosis(diagnosis_id) or {}

    def run_batch_file(self, job: dict[str, Any]) -> dict[str, Any]:
        """Diagnose every record of one uploaded file in a worker process (which reads the file itself, so
        no record crosses a process boundary) and store the results, keyed per record."""
        p = job["payload"]
        batch_id, position, sha = p["batch_id"], p["position"], p["sha256"]
        machine_id = p.get("machine_id")
        tasks = self.batch_tasks(machine_id)
        known = (self.repo.batch_file(batch_id, position) or {}).get("machines")
        named = [machine_id] if machine_id else (json.loads(known) if known else [])
        waiting = next((m for m in named if m in tasks and tasks[m] is None), None)
        if waiting is not None:  # known without parsing the file again
            self.repo.set_batch_file(batch_id, position, status="waiting", error=None)
            raise self.waiting_for(waiting)
        self.repo.set_batch_file(batch_id, position, status="running", error=None)
        parsed = self.blobs.parsed_path(sha)  # an earlier attempt's records: the upload itself is not read again
        source = self.blobs.path(sha) if parsed.exists() else self.blobs.fetch(sha)  # a local copy, verified
        args = (diagnose_file_in_worker, str(source), str(parsed), machine_id,
                tasks, self.registered(), self.settings.max_record_samples, self.settings.max_record_channels)
        solo = job["id"] in self._solo_jobs
        executor = self.executor
        try:
            outcomes = self._run_solo(*args) if solo else executor.submit(*args).result()
        except BrokenProcessPool:
            if not solo:  # every file in flight sees a worker's death: this one runs again, alone
                self.replace_broken_pool(executor)
                self._solo_jobs.add(job["id"])
                raise RetryJob("the diagnosis worker pool broke; the file is queued again, to run alone") \
                    from None
            self._solo_jobs.discard(job["id"])
            raise JobFailed("the diagnosis worker died on this file, alone in its pool (out of memory?)") from None
        self._solo_jobs.discard(job["id"])
        pending = next((o for o in outcomes if o.library_pending), None)
        if pending is not None:
            self.repo.set_batch_file(batch_id, position, status="waiting", machines=list(pending.machines))
            raise self.waiting_for(pending.machine_id)
        ids, failures = [], []
        for outcome in outcomes:
            if outcome.doc is None:
                failures.append((outcome.error or f"record {outcome.index}: not diagnosed")
                                .replace("{job_id}", job["id"]))
                continue
            doc, plots = split_plots(outcome.doc)
            self.count([doc])
            diagnosis_id, new = self.repo.add_diagnosis(machine_id=outcome.machine_id, doc=doc,
                                                        batch_id=batch_id, source_sha256=sha,
                                                        record_index=outcome.index)
            if plots is not None and new:
                self.repo.put_plots(diagnosis_id, history=plots["history"], plots=plots["plots"])
            ids.append(diagnosis_id)
        status = "done" if not failures else ("failed" if not ids else "partial")
        warnings = list(dict.fromkeys(w for outcome in outcomes for w in outcome.warnings))
        self.repo.set_batch_file(batch_id, position, status=status, n_records=len(outcomes),
                                 error="; ".join(failures) or None, warnings=warnings,
                                 machines=sorted({o.machine_id for o in outcomes}))
        if ids:
            self.repo.mark_upload_processed(sha)
        self.blobs.parsed_path(sha).unlink(missing_ok=True)
        return {"diagnoses": ids, "failures": failures}

    def purge_failed_uploads(self) -> int:
        """Delete uploads none of whose files could be diagnosed, once older than the retention; return how many."""
        cutoff = time.time() - self.settings.failed_upload_retention_s
        purged = 0
        for sha in self.repo.expired_failed_uploads(cutoff):
            age = self.blobs.age_s(sha)
            if age is not None and age < self.settings.failed_upload_retention_s:
                continue  # written again since (the same bytes uploaded anew): keep it
            self.blobs.delete(sha)
            self.repo.delete_upload(sha)
            purged += 1
        if purged:
            log.info("failed uploads deleted", extra={"uploads": purged,
                                                      "retention_s": self.settings.failed_upload_retention_s})
        return purged

    async def report(self, diagnosis_id: str) -> str | None:
        """The report page of a diagnosis: stored once rendered (in a worker process), so later views are a read."""
        from fastapi.concurrency import run_in_threadpool

        from service.report import REPORT_VERSION, render_report

        page = await run_in_threadpool(self.repo.report, diagnosis_id, version=REPORT_VERSION)
        if page is not None:
            return page
        lock = self._reports.setdefault(diagnosis_id, asyncio.Lock())
        try:
            async with lock:  # one render per diagnosis, however many ask at once
                page = await run_in_threadpool(self.repo.report, diagnosis_id, version=REPORT_VERSION)
                if page is not None:
                    return page
                row = await run_in_threadpool(self.repo.diagnosis, diagnosis_id)
                if row is None:
                    return None
                machine = await run_in_threadpool(self.repo.machine, row["machine_id"])
                trend = await run_in_threadpool(self.repo.diagnoses, row["machine_id"], since=None,
                                                until=row["created"], limit=500, newest=True)
                plots = await run_in_threadpool(self.repo.plots, diagnosis_id)
                history = await run_in_threadpool(self.repo.plot_history, row["machine_id"], since=None,
                                                  until=row["created"], limit=500)
                page = await self.run_in_pool(render_report, row,
                                              machine or {"id": row["machine_id"], "name": "(deleted)"}, trend[::-1],
                                              plots, history)
                await run_in_threadpool(self.repo.put_report, diagnosis_id, page, version=REPORT_VERSION)
                return page
        finally:
            self._reports.pop(diagnosis_id, None)
