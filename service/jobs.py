"""The job runner: threads per lane that claim jobs from the repository and run them, and a janitor.

Lanes: one thread builds libraries (lane ``library``) and ``job_workers`` threads diagnose batch files
(lane ``batch``), so a library build never waits behind batch files, however many are queued, and files
keep flowing while a library builds. Within a lane the repository hands out the highest priority first,
then the oldest (`service.repository`).

What happens to a job:

- it succeeds: ``done``;
- it waits for a library (`LibraryNotReady`): it is parked, without using up an attempt, until the
  build ends (or ``library_wait_s`` passes); its upload is not parsed again (`service.parsed`);
- it fails for a reason another attempt cannot change (a malformed file, a rig the simulator cannot
  solve, `JobFailed`): ``failed`` at once, with the reason;
- it fails otherwise (a worker process died, the disk was full): it is tried again, at most
  ``job_max_attempts`` times in all, after an exponential back-off (``job_retry_base_s``, doubling, at
  most ``job_retry_max_s``); a worker pool that broke under it is retried at once. The reason of each
  failed attempt stays on the job; after the last one it is ``failed`` with it;
- the service stops: a running build checkpoints, and the job goes back to the queue unchanged.

At start-up the jobs a dead process left ``running`` are queued again (the job functions are
idempotent), except those that have used all their attempts: a job that kills the service every time
it runs fails instead of looping. A heartbeat thread renews the leases of this instance's running jobs
every third of ``job_lease_s`` and, as often, takes back the jobs of instances whose leases ran out
(`service.repository`), so a killed instance's files are finished by another within a lease and a beat.
"""

from __future__ import annotations

import logging
import threading
import time
import traceback
from typing import Any

from diagnostics.errors import DiagnosticsError
from service.engine import Engine
from service.exceptions import Conflict, JobFailed, JobStopped, LibraryNotReady, NotFound, RetryJob
from simulator.errors import ConvergenceError, ModelError

__all__ = ["LANES", "JobRunner", "backoff_s"]

LANES = ("library", "batch")
PERMANENT = (DiagnosticsError, ModelError, ConvergenceError, JobFailed, Conflict, NotFound)
"""Failures another attempt would not change."""

log = logging.getLogger("couplingdx.jobs")


def backoff_s(attempt: int, *, base_s: float, max_s: float) -> float:
    """Seconds to wait after failed attempt number ``attempt`` (1, 2, ...): ``base_s``, doubling, capped."""
    return min(max_s, base_s * 2.0 ** max(0, attempt - 1))


def _reason(exc: BaseException) -> str:
    if isinstance(exc, DiagnosticsError | ModelError | JobFailed | RetryJob):
        return str(exc)
    return traceback.format_exception_only(exc)[-1].strip()


class JobRunner:
    """Run the repository's jobs with a thread per lane slot until stopped."""

    def __init__(self, engine: Engine, *, workers: int = 1, poll_s: float = 0.2, janitor: bool = True) -> None:
        self.engine = engine
        self.workers = workers
        self.poll_s = poll_s
        self.janitor = janitor
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []

    def start(self) -> None:
        self._resume()
        slots = [("library", 0)] + [("batch", k) for k in range(self.workers)]
        for lane, k in slots:
            thread = threading.Thread(target=self._loop, args=(lane,), name=f"couplingdx-{lane}-{k}", daemon=True)
            thread.start()
            self._threads.append(thread)
        thread = threading.Thread(target=self._heartbeat, name="couplingdx-heartbeat", daemon=True)
        thread.start()
        self._threads.append(thread)
        if self.janitor:
            thread = threading.Thread(target=self._janitor, name="couplingdx-janitor", daemon=True)
            thread.start()
            self._threads.append(thread)

    def stop(self, timeout_s: float = 60.0) -> None:
        self.engine.stopping.set()
        self._stop.set()
        self.engine.repo.jobs_added.set()
        deadline = time.monotonic() + timeout_s
        for thread in self._threads:
            thread.join(timeout=max(0.0, deadline - time.monotonic()))

    @property
    def alive(self) -> bool:
        return bool(self._threads) and all(t.is_alive() for t in self._threads)

    def _loop(self, lane: str) -> None:
        repo = self.engine.repo
        while not self._stop.is_set():
            try:
                job = repo.claim_job(lane)
            except Exception:  # noqa: BLE001 - a locked or failing database must not end the lane
                log.exception("cannot claim a job", extra={"lane": lane})
                self._stop.wait(self.poll_s * 5)
                continue
            if job is None:
                repo.jobs_added.wait(self.poll_s)
                repo.jobs_added.clear()
                continue
            self.run(job)

    def run(self, job: dict[str, Any]) -> None:
        """Run one claimed job and record what became of it (see the module docstring)."""
        repo, settings = self.engine.repo, self.engine.settings
        started = time.perf_counter()
        context = {"job": job["id"], "kind": job["kind"], "attempt": job["attempts"]}
        try:
            if job["kind"] == "library":
                result = self.engine.build_library_job(job)
            elif job["kind"] == "batch_file":
                result = self.engine.run_batch_file(job)
            else:
                raise JobFailed(f"unknown job kind {job['kind']!r}")
        except LibraryNotReady as exc:
            waiting_for = exc.rig_hash or f"machine:{exc.machine_id}"
            repo.park_job(job["id"], waiting_for=waiting_for, not_before=time.time() + settings.library_wait_s)
            if exc.rig_hash and self.engine.library_settled(exc.rig_hash):  # it ended while this job was parked
                repo.wake_jobs(waiting_for)
            log.info("job waits for a library", extra={**context, "rig_hash": exc.rig_hash})
        except JobStopped:
            repo.release_job(job["id"])
            log.info("job given back: the service is stopping", extra=context)
        except PERMANENT as exc:
            self._fail(job, _reason(exc), context)
        except Exception as exc:  # noqa: BLE001 - any other failure may be transient: back off and retry
            reason = _reason(exc)
            if job["attempts"] >= job["max_attempts"]:
                self._fail(job, f"gave up after {job['attempts']} attempts: {reason}", context)
                return
            delay = 0.0 if isinstance(exc, RetryJob) else backoff_s(
                job["attempts"], base_s=settings.job_retry_base_s, max_s=settings.job_retry_max_s)
            note = f"attempt {job['attempts']} of {job['max_attempts']} failed: {reason}"
            repo.retry_job(job["id"], error=note, not_before=time.time() + delay)
            self.engine.job_retrying(job, note)
            log.warning("job failed; retrying", extra={**context, "error": reason, "retry_in_s": round(delay, 1)},
                        exc_info=not isinstance(exc, RetryJob))
        else:
            repo.finish_job(job["id"], status="done", result=result)
            log.info("job done", extra={**context, "seconds": round(time.perf_counter() - started, 3)})

    def _fail(self, job: dict[str, Any], reason: str, context: dict[str, Any]) -> None:
        self.engine.repo.finish_job(job["id"], status="failed", error=reason)
        self.engine.job_failed(job, reason)
        log.warning("job failed", extra={**context, "error": reason})

    def _resume(self) -> None:
        """Queue again the jobs whose claimer died (`Repository.resume_interrupted_jobs`); fail the spent ones."""
        resumed, spent = self.engine.repo.resume_interrupted_jobs()
        for job in spent:
            self.engine.job_failed(job, job["error"])
            log.warning("job failed", extra={"job": job["id"], "kind": job["kind"], "error": job["error"]})
        if resumed:
            log.info("resumed interrupted jobs", extra={"jobs": resumed})

    def _heartbeat(self) -> None:
        """Every third of the lease: renew this instance's leases, and take back the jobs of instances whose
        leases ran out (on PostgreSQL, the other instances may die at any time, not only before a start)."""
        interval_s = self.engine.repo.lease_s / 3.0
        while not self._stop.wait(interval_s):
            try:
                self.engine.repo.renew_leases()
                self._resume()
            except Exception:  # noqa: BLE001 - a database that is away now may be back at the next beat
                log.exception("cannot renew job leases")

    def _janitor(self) -> None:
        while not self._stop.is_set():
            try:
                self.engine.purge_failed_uploads()
            except Exception:  # noqa: BLE001 - the janitor tries again at its next round
                log.exception("cannot delete expired failed uploads")
            self._stop.wait(self.engine.settings.janitor_interval_s)
