"""The job runner: worker threads that take queued jobs from the database and run them.

Status transitions are queued -> running -> done | failed. At start-up every job a dead process left
'running' is queued again, so work survives a crash (the job functions are idempotent).
"""

from __future__ import annotations

import logging
import threading
import time
import traceback

from service.engine import Engine, LibraryNotReady, RetryJob

__all__ = ["JobRunner"]

log = logging.getLogger("couplingdx.jobs")


class JobRunner:
    """Poll the jobs table with ``workers`` threads until stopped."""

    def __init__(self, engine: Engine, *, workers: int = 1, poll_s: float = 0.2) -> None:
        self.engine = engine
        self.workers = workers
        self.poll_s = poll_s
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []

    def start(self) -> None:
        resumed = self.engine.repo.resume_interrupted_jobs()
        if resumed:
            log.info("resumed interrupted jobs", extra={"jobs": resumed})
        for k in range(self.workers):
            thread = threading.Thread(target=self._loop, name=f"couplingdx-job-{k}", daemon=True)
            thread.start()
            self._threads.append(thread)

    def stop(self) -> None:
        self._stop.set()
        self.engine.repo.jobs_added.set()
        for thread in self._threads:
            thread.join(timeout=30)

    @property
    def alive(self) -> bool:
        return bool(self._threads) and all(t.is_alive() for t in self._threads)

    def _loop(self) -> None:
        repo = self.engine.repo
        while not self._stop.is_set():
            job = repo.claim_job()
            if job is None:
                repo.jobs_added.wait(self.poll_s)
                repo.jobs_added.clear()
                continue
            started = time.perf_counter()
            try:
                if job["kind"] == "library":
                    result = self.engine.build_library_job(job)
                elif job["kind"] == "batch_file":
                    result = self.engine.run_batch_file(job)
                else:
                    raise ValueError(f"unknown job kind {job['kind']!r}")
                repo.finish_job(job["id"], status="done", result=result)
                log.info("job done", extra={"job": job["id"], "kind": job["kind"],
                                            "seconds": round(time.perf_counter() - started, 3)})
            except (LibraryNotReady, RetryJob):
                repo.requeue(job["id"])  # waits for the library build queued before it, or for a new pool
                self._stop.wait(self.poll_s)
            except Exception as exc:  # noqa: BLE001 - a failing job must not stop the runner
                repo.finish_job(job["id"], status="failed", error=f"{type(exc).__name__}: {exc}")
                log.warning("job failed", extra={"job": job["id"], "kind": job["kind"],
                                                 "error": traceback.format_exception_only(exc)[-1].strip()})
