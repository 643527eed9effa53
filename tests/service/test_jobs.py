"""The job queue: lanes and priorities, attempts with back-off, reasons kept, parked jobs, crash recovery,
and a retry that reuses the records parsed out of its upload."""

from __future__ import annotations

import threading
import time

import pytest

from service.blobs import BlobStore
from service.engine import Engine
from service.exceptions import JobFailed, LibraryNotReady, RetryJob
from service.jobs import JobRunner, backoff_s
from service.metrics import Metrics
from service.storage import SqliteRepository
from simulator.examples import reference_rig
from tests.service.conftest import make_settings, mcap_bytes, record


def test_jobs_are_claimed_by_lane_then_priority_then_age(repo):
    first = repo.add_job("batch_file", {"k": 1}, lane="batch")
    second = repo.add_job("batch_file", {"k": 2}, lane="batch")
    urgent = repo.add_job("batch_file", {"k": 3}, lane="batch", priority=10)
    build = repo.add_job("library", {"rig_hash": "h"}, lane="library")
    assert repo.claim_job("library")["id"] == build
    assert repo.claim_job("library") is None  # the lanes do not mix
    assert [repo.claim_job("batch")["id"] for _ in range(3)] == [urgent, first, second]
    assert repo.claim_job("batch") is None
    job = repo.job(first)
    assert job["status"] == "running" and job["attempts"] == 1 and job["started"] is not None


def test_a_job_backing_off_is_not_claimed_before_its_time_and_keeps_its_reason(repo):
    job_id = repo.add_job("batch_file", {}, lane="batch")
    repo.claim_job("batch")
    repo.retry_job(job_id, error="attempt 1 of 5 failed: disk full", not_before=time.time() + 3600)
    assert repo.claim_job("batch") is None
    repo.retry_job(job_id, error="attempt 1 of 5 failed: disk full", not_before=0)
    job = repo.claim_job("batch")
    assert job["id"] == job_id and job["attempts"] == 2
    repo.finish_job(job_id, status="done", result={"ok": True})
    assert repo.job(job_id)["error"] == "attempt 1 of 5 failed: disk full"  # the history stays


def test_parked_jobs_spend_no_attempt_and_wake_when_their_library_is_built(repo):
    job_id = repo.add_job("batch_file", {}, lane="batch")
    repo.claim_job("batch")
    repo.park_job(job_id, waiting_for="rig1", not_before=time.time() + 3600)
    assert repo.job(job_id)["attempts"] == 0 and repo.claim_job("batch") is None
    assert repo.wake_jobs("other") == 0 and repo.wake_jobs("rig1") == 1
    assert repo.claim_job("batch")["id"] == job_id


def test_jobs_a_dead_process_left_running_are_resumed_unless_they_used_every_attempt(open_repo):
    dead = open_repo(lease_s=0.0)  # a process whose leases run out at once: it died without renewing them
    fresh = dead.add_job("batch_file", {}, lane="batch")
    spent = dead.add_job("batch_file", {}, lane="batch", max_attempts=1)
    dead.claim_job("batch")
    dead.claim_job("batch")  # the process dies here, with both running
    repo = open_repo()  # the instance that starts (SQLite) or lives on (PostgreSQL)
    resumed, failed = repo.resume_interrupted_jobs()
    assert resumed == 1 and [j["id"] for j in failed] == [spent]
    assert repo.job(fresh)["status"] == "queued"
    assert repo.job(spent)["status"] == "failed" and "stopped while running" in repo.job(spent)["error"]


def test_backoff_doubles_up_to_its_cap():
    assert [backoff_s(n, base_s=2.0, max_s=10.0) for n in (1, 2, 3, 4, 5)] == [2.0, 4.0, 8.0, 10.0, 10.0]


class _FakeEngine:
    """An engine whose jobs do what the test says; records what the runner told it."""

    def __init__(self, repo, settings, handlers):
        self.repo, self.settings, self.handlers = repo, settings, handlers
        self.stopping = threading.Event()
        self.failed: list[tuple[str, str]] = []
        self.retrying: list[str] = []

    def build_library_job(self, job):
        return self.handlers["library"](job)

    def run_batch_file(self, job):
        return self.handlers["batch_file"](job)

    def job_failed(self, job, reason):
        self.failed.append((job["id"], reason))

    def job_retrying(self, job, reason):
        self.retrying.append(reason)

    def library_settled(self, rig_hash):
        return False

    def purge_failed_uploads(self):
        return 0


def _runner(repo, tmp_path, handlers, **kw):
    settings = make_settings(tmp_path, job_retry_base_s=1.0, job_retry_max_s=4.0, **kw)
    engine = _FakeEngine(repo, settings, handlers)
    return JobRunner(engine, workers=1, janitor=False), engine  # type: ignore[arg-type]


def test_a_transient_failure_is_retried_with_back_off_until_the_attempts_run_out(repo, tmp_path):
    def flaky(job):
        raise OSError(28, "No space left on device")

    runner, engine = _runner(repo, tmp_path, {"batch_file": flaky}, job_max_attempts=3)
    job_id = repo.add_job("batch_file", {}, lane="batch", max_attempts=3)
    delays = []
    for attempt in (1, 2, 3):
        job = repo.claim_job("batch")
        assert job is not None and job["attempts"] == attempt
        before = time.time()
        runner.run(job)
        row = repo.job(job_id)
        if attempt < 3:
            assert row["status"] == "queued" and f"attempt {attempt} of 3 failed" in row["error"]
            assert "No space left on device" in row["error"]
            delays.append(row["not_before"] - before)
            repo.retry_job(job_id, error=row["error"], not_before=0)  # the test does not wait the back-off out
    assert delays[0] == pytest.approx(1.0, abs=0.5) and delays[1] == pytest.approx(2.0, abs=0.5)
    row = repo.job(job_id)
    assert row["status"] == "failed" and row["error"].startswith("gave up after 3 attempts: OSError")
    assert engine.failed == [(job_id, row["error"])] and len(engine.retrying) == 2


def test_a_permanent_failure_fails_at_once_with_its_reason(repo, tmp_path):
    def broken(job):
        raise JobFailed("the diagnosis worker died on this file, alone in its pool")

    runner, engine = _runner(repo, tmp_path, {"batch_file": broken})
    job_id = repo.add_job("batch_file", {}, lane="batch")
    runner.run(repo.claim_job("batch"))
    assert repo.job(job_id)["status"] == "failed" and repo.job(job_id)["attempts"] == 1
    assert engine.failed == [(job_id, "the diagnosis worker died on this file, alone in its pool")]


def test_a_broken_pool_is_retried_at_once_and_a_library_wait_parks(repo, tmp_path):
    calls = []

    def handler(job):
        calls.append(job["attempts"])
        if len(calls) == 1:
            raise RetryJob("the diagnosis worker pool broke")
        if len(calls) == 2:
            raise LibraryNotReady("k7", "job_x", "building", rig_hash="rig7")
        return {"ok": True}

    runner, _ = _runner(repo, tmp_path, {"batch_file": handler})
    job_id = repo.add_job("batch_file", {}, lane="batch")
    runner.run(repo.claim_job("batch"))
    assert repo.job(job_id)["not_before"] <= time.time()  # no back-off: the pool was replaced
    runner.run(repo.claim_job("batch"))
    row = repo.job(job_id)
    assert row["waiting_for"] == "rig7" and row["attempts"] == 1 and repo.claim_job("batch") is None
    repo.wake_jobs("rig7")
    runner.run(repo.claim_job("batch"))
    assert repo.job(job_id)["status"] == "done" and calls == [1, 2, 2]


def test_a_library_build_queued_behind_batch_jobs_starts_without_waiting_for_them(repo, tmp_path):
    release = threading.Event()
    build_started = threading.Event()

    def slow_file(job):
        assert release.wait(60), "the batch files were never released"
        return {}

    def build(job):
        build_started.set()
        return {}

    runner, _ = _runner(repo, tmp_path, {"batch_file": slow_file, "library": build})
    for k in range(10):
        repo.add_job("batch_file", {"k": k}, lane="batch")
    runner.start()
    try:
        deadline = time.monotonic() + 60
        while repo.job_counts().get(("batch", "running"), 0) < 1 and time.monotonic() < deadline:
            time.sleep(0.01)
        build_id = repo.add_job("library", {"rig_hash": "h"}, lane="library")
        # every batch slot is taken by a file that does not end until the build has started
        assert build_started.wait(60), "the library build waited behind the batch files"
        assert repo.job_counts().get(("batch", "done"), 0) == 0
    finally:
        release.set()
        runner.stop()
    assert repo.job(build_id)["status"] == "done"


def test_a_retry_reuses_the_records_parsed_out_of_its_upload(tmp_path):
    """A file uploaded while its machine's library builds is parsed once: after the build, the job runs on
    the parsed records, even though the upload itself has since become unreadable."""
    settings = make_settings(tmp_path)
    settings.data_dir.mkdir(parents=True)
    repo = SqliteRepository(settings.data_dir / "couplingdx.sqlite")
    blobs = BlobStore(settings.data_dir / "blobs")
    engine = Engine(settings, repo, blobs, Metrics())
    runner = JobRunner(engine, workers=1, janitor=False)  # not started: the test runs each job itself
    try:
        engine.ensure_default_machine()
        while (job := repo.claim_job("library")) is not None:
            runner.run(job)
        rig = reference_rig().model_copy(update={"name": "k7", "torsional_damping_beta_s": 6.1e-6})
        engine.create_machine("k7", "compressor 7", rig)
        sha = blobs.put_bytes(mcap_bytes(record(machine="k7", seed=3)))
        repo.add_upload(sha, 1)
        (job_id,) = repo.create_batch("batch_1", None, [("k7.mcap", sha, 1)], "batch_file")
        runner.run(repo.claim_job("batch"))
        job = repo.job(job_id)
        assert job["status"] == "queued" and job["waiting_for"] == rig.config_hash() and job["attempts"] == 0
        assert blobs.parsed_path(sha).exists() and repo.batch_file("batch_1", 0)["status"] == "waiting"
        assert repo.claim_job("batch") is None  # parked until the build ends
        blobs.path(sha).write_bytes(b"no longer a recording")
        runner.run(repo.claim_job("library"))  # the build ends and wakes the file
        runner.run(repo.claim_job("batch"))
        assert repo.job(job_id)["status"] == "done", repo.job(job_id)["error"]
        (result,) = repo.batch("batch_1")["results"]
        assert result["machine_id"] == "k7" and not blobs.parsed_path(sha).exists()
    finally:
        engine.close()


def test_an_arithmetic_failure_of_the_diagnostics_is_bad_input_not_a_500(monkeypatch):
    """A record the readers let through but the diagnostics trip over (schemathesis found one: a bare
    ValueError from the order analysis) is a RecordFormatError, answered 422."""
    import service.worker
    from diagnostics.errors import RecordFormatError

    def trips(*args, **kw):
        raise ValueError("cannot convert float NaN to integer")

    monkeypatch.setattr(service.worker, "diagnose", trips)
    monkeypatch.setattr(service.worker, "_worker_bases", lambda path: None)
    with pytest.raises(RecordFormatError, match="could not be diagnosed .ValueError: cannot convert"):
        service.worker.diagnose_record_in_worker("lib", reference_rig().to_toml_text(), {}, record())
