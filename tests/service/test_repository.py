"""The repository on both backends (SQLite and a real PostgreSQL): every method the service uses gives the
same rows, job claims are exclusive across clients, leases expire and are renewed, batch results are
idempotent whichever client stores them; and PostgreSQL's migrations, from an empty database and from the
previous version."""

from __future__ import annotations

import json
import threading
import time

import pytest

from service.exceptions import Conflict

DOC = {"condition": "parallel_misalignment", "confidence": 0.9, "offset_m": {"estimate": 2e-4, "low": 1e-4,
       "high": 3e-4}, "angle_rad": {"estimate": 0.0, "low": 0.0, "high": 1e-3}, "severity": {"zone": "B"}}


def test_machines_are_created_once_upserted_renamed_and_deleted(repo):
    row = repo.create_machine("k7", "compressor 7", "[rig]", "h1")
    assert row["id"] == "k7" and row["name"] == "compressor 7" and row["rig_hash"] == "h1"
    with pytest.raises(Conflict, match="exists already"):
        repo.create_machine("k7", "again", "[rig]", "h1")
    assert repo.upsert_machine("k7", "compressor 7", "[rig]", "h1")[1] is False  # same rig
    row, changed = repo.upsert_machine("k7", "compressor 7", "[rig2]", "h2")
    assert changed and row["rig_hash"] == "h2" and row["rig_toml"] == "[rig2]"
    assert repo.upsert_machine("p1", "pump", "[r]", "h3")[1] is True  # new
    assert repo.rename_machine("p1", "pump 1")["name"] == "pump 1"
    assert repo.rename_machine("nope", "x") is None
    assert [m["id"] for m in repo.machines()] == ["k7", "p1"]
    assert repo.delete_machine("p1") and not repo.delete_machine("p1") and repo.machine("p1") is None


def test_a_library_row_keeps_its_path_and_job_while_its_status_changes(repo):
    repo.set_library("h", status="building", job_id="job_1")
    repo.set_library("h", status="ready", path="/lib/h.json")
    lib = repo.library("h")
    assert (lib["status"], lib["path"], lib["job_id"], lib["error"]) == ("ready", "/lib/h.json", "job_1", None)
    repo.set_library("h", status="failed", error="no convergence")
    assert repo.library("h")["path"] == "/lib/h.json" and repo.library("h")["error"] == "no convergence"
    assert [r["rig_hash"] for r in repo.libraries()] == ["h"] and repo.library("other") is None


def test_a_batch_records_its_files_and_jobs_and_expired_failed_uploads_are_found(repo):
    for sha in ("a" * 64, "b" * 64):
        repo.add_upload(sha, 10)
    repo.add_upload("a" * 64, 10)  # the same content again: one row
    jobs = repo.create_batch("batch_1", "k7", [("a.mcap", "a" * 64, 10), ("b.mcap", "b" * 64, 10)], "batch_file",
                             priority=3, max_attempts=2)
    batch = repo.batch("batch_1")
    assert batch["machine_id"] == "k7" and [f["filename"] for f in batch["files"]] == ["a.mcap", "b.mcap"]
    assert [f["job_id"] for f in batch["files"]] == jobs and batch["files"][0]["warnings"] == []
    job = repo.job(jobs[1])
    assert job["payload"] == {"batch_id": "batch_1", "position": 1, "sha256": "b" * 64, "machine_id": "k7"}
    assert (job["lane"], job["priority"], job["max_attempts"], job["status"]) == ("batch", 3, 2, "queued")
    repo.set_batch_file("batch_1", 0, status="failed", n_records=1, error="bad file", warnings=["w"],
                        machines=["k7"])
    f = repo.batch_file("batch_1", 0)
    assert (f["status"], f["n_records"], f["error"], f["machines"]) == ("failed", 1, "bad file", '["k7"]')
    assert repo.batch("batch_1")["files"][0]["warnings"] == ["w"]
    repo.set_batch_file("batch_1", 0, status="failed", error="bad file")  # unchanged fields stay
    assert repo.batch_file("batch_1", 0)["n_records"] == 1
    later = time.time() + 10
    assert repo.expired_failed_uploads(later) == []  # both jobs still queued
    repo.finish_job(jobs[0], status="failed", error="bad file")
    assert repo.expired_failed_uploads(later) == ["a" * 64] and repo.expired_failed_uploads(0.0) == []
    repo.mark_upload_processed("a" * 64)
    assert repo.expired_failed_uploads(later) == []
    repo.delete_upload("a" * 64)
    assert repo.batch("nope") is None and repo.batch_file("batch_1", 9) is None


def test_batch_results_are_stored_once_per_batch_file_and_record_whichever_client_stores_them(open_repo):
    one, other = open_repo(), open_repo()
    first, new = one.add_diagnosis(machine_id="k7", doc=DOC, batch_id="b", source_sha256="s", record_index=0)
    again, new_again = other.add_diagnosis(machine_id="k7", doc=DOC, batch_id="b", source_sha256="s",
                                           record_index=0)
    assert new and not new_again and again == first
    assert one.add_diagnosis(machine_id="k7", doc=DOC, batch_id="b", source_sha256="s", record_index=1)[1]
    solo = [one.add_diagnosis(machine_id="k7", doc=DOC)[0] for _ in range(2)]  # outside batches: every call
    assert len(set(solo)) == 2
    row = other.diagnosis(first)
    assert row["doc"] == DOC and row["zone"] == "B" and row["offset_low_m"] == 1e-4 and row["batch_id"] == "b"


def test_many_clients_storing_the_same_results_at_once_store_each_once(open_repo):
    clients = [open_repo() for _ in range(3)]
    outcomes: list[tuple[str, bool]] = []
    lock = threading.Lock()

    def store(repo):
        for k in range(20):
            out = repo.add_diagnosis(machine_id="k7", doc=DOC, batch_id="b", source_sha256="s", record_index=k)
            with lock:
                outcomes.append(out)

    threads = [threading.Thread(target=store, args=(c,)) for c in clients]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert sum(new for _, new in outcomes) == 20 and len({i for i, _ in outcomes}) == 20
    assert len(clients[0].diagnoses("k7", since=None, until=None, limit=100)) == 20


def test_diagnoses_are_listed_by_time_and_the_latest_per_machine(repo):
    repo.create_machine("k7", "k7", "[r]", "h")
    repo.create_machine("p1", "p1", "[r]", "h")
    ids = [repo.add_diagnosis(machine_id="k7", doc=DOC)[0] for _ in range(3)]
    listed = repo.diagnoses("k7", since=None, until=None, limit=2)
    assert [r["id"] for r in listed] == ids[:2] and listed[0]["condition"] == DOC["condition"]
    assert [r["id"] for r in repo.diagnoses("k7", since=None, until=None, limit=2, newest=True)] == ids[:0:-1]
    t = repo.diagnosis(ids[1])["created"]
    assert [r["id"] for r in repo.diagnoses("k7", since=t, until=t, limit=10)] == [ids[1]]
    latest = repo.latest_diagnoses(limit=10)
    assert [(r["machine_id"], r["id"]) for r in latest] == [("k7", ids[2])]  # p1 has none


def test_machine_metadata_and_plot_data_are_kept_and_the_history_read_by_time(repo):
    repo.create_machine("k7", "k7", "[r]", "h")
    meta = {"speed_range_rpm": [2400, 3600], "points": [{"name": "K101-DE-X", "kind": "lateral_x", "station": 3}]}
    row = repo.set_machine_metadata("k7", meta)
    assert row is not None and json.loads(row["metadata"]) == meta
    assert json.loads(repo.machine("k7")["metadata"]) == meta
    assert repo.set_machine_metadata("k7", None)["metadata"] is None and repo.set_machine_metadata("nope", meta) is None
    ids = [repo.add_diagnosis(machine_id="k7", doc=DOC)[0] for _ in range(3)]
    for k, i in enumerate(ids):
        repo.put_plots(i, history={"offset_m": 1e-4 * k}, plots={"orbit": {"k": k}})
    repo.put_plots(ids[0], history={"offset_m": 5e-5}, plots={"orbit": {"k": 9}})  # again: replaced, not added
    repo.put_plots("dx_missing", history={}, plots={})  # no such diagnosis: nothing kept
    assert repo.plots(ids[0]) == {"orbit": {"k": 9}} and repo.plots("dx_missing") is None
    history = repo.plot_history("k7", since=None, until=None, limit=2)
    assert [h["id"] for h in history] == ids[1:] and history[-1]["offset_m"] == pytest.approx(2e-4)
    t = repo.diagnosis(ids[0])["created"]
    assert [h["id"] for h in repo.plot_history("k7", since=t, until=t, limit=10)] == [ids[0]]


def test_reports_are_kept_per_version(repo):
    repo.put_report("dx_1", "<p>one</p>", version=1)
    repo.put_report("dx_1", "<p>two</p>", version=2)
    assert repo.report("dx_1", version=2) == "<p>two</p>" and repo.report("dx_1", version=1) is None


def test_keys_are_unique_among_active_ones_and_revocable(repo):
    key_id = repo.add_key("grafana", "hash1")
    with pytest.raises(Conflict, match="exists already"):
        repo.add_key("grafana", "hash2")
    assert repo.key_exists("hash1") and [k["id"] for k in repo.keys()] == [key_id]
    assert repo.revoke_key("grafana") and not repo.revoke_key(key_id) and not repo.key_exists("hash1")
    repo.add_key("grafana", "hash2")  # the name is free again
    assert [k["revoked"] is None for k in repo.keys()] == [False, True]


def test_job_reads_counts_progress_and_a_manual_retry(repo):
    done = repo.add_job("batch_file", {"k": 1}, lane="batch")
    repo.add_job("library", {"rig_hash": "h"}, lane="library")
    repo.claim_job("batch")
    repo.set_progress(done, 0.5)
    assert repo.job(done)["progress"] == 0.5
    assert not repo.requeue_job(done, max_attempts=3)  # still running
    repo.finish_job(done, status="done", result={"records": 2})
    job = repo.job(done)
    assert job["status"] == "done" and job["result"] == {"records": 2} and job["progress"] == 1
    assert repo.job_counts() == {("batch", "done"): 1, ("library", "queued"): 1} and repo.queue_depth() == 1
    assert [j["lane"] for j in repo.jobs(status="queued")] == ["library"]
    assert [j["id"] for j in repo.jobs(lane="batch")] == [done] and len(repo.jobs(limit=1)) == 1
    assert repo.requeue_job(done, max_attempts=3)
    job = repo.job(done)
    assert (job["status"], job["attempts"], job["max_attempts"]) == ("queued", 0, 3)
    assert repo.ping() and repo.job("nope") is None


def test_a_stopping_service_gives_its_job_back_without_using_an_attempt(repo):
    job_id = repo.add_job("batch_file", {}, lane="batch")
    repo.claim_job("batch")
    repo.release_job(job_id)
    assert repo.job(job_id)["status"] == "queued" and repo.job(job_id)["attempts"] == 0


def test_clients_claiming_at_once_never_claim_a_job_twice(open_repo):
    seed = open_repo()
    ids = {seed.add_job("batch_file", {"k": k}, lane="batch") for k in range(60)}
    clients = [open_repo() for _ in range(3)]
    claimed: list[str] = []
    lock = threading.Lock()

    def drain(repo):
        while (job := repo.claim_job("batch")) is not None:
            with lock:
                claimed.append(job["id"])

    threads = [threading.Thread(target=drain, args=(c,)) for c in clients for _ in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert sorted(claimed) == sorted(ids)  # each once, none lost
    assert {j["claimed_by"] for j in seed.jobs(limit=100)} <= {c.owner for c in clients}


def test_a_claim_is_a_lease_its_owner_renews_and_an_expired_one_goes_back_to_the_queue(open_repo):
    live = open_repo(lease_s=3600.0)
    job_id = live.add_job("batch_file", {}, lane="batch")
    claimed = live.claim_job("batch")
    assert claimed["claimed_by"] == live.owner and claimed["lease_until"] > time.time() + 3000
    other = open_repo(lease_s=3600.0)
    assert other.renew_leases() == 0 and live.renew_leases() == 1
    live.lease_s = 0.0
    live.renew_leases()  # renewed to "now": the next look finds it expired, as if the owner had stopped beating
    resumed, failed = other.resume_interrupted_jobs()
    assert (resumed, failed) == (1, []) and repo_status(other, job_id) == "queued"
    again = other.claim_job("batch")
    assert again["id"] == job_id and again["attempts"] == 2 and again["claimed_by"] == other.owner


def test_an_owner_whose_lease_ran_out_no_longer_changes_the_job_another_has_taken(open_repo):
    slow, other = open_repo(lease_s=0.0), open_repo()  # slow: paused past its lease (not dead)
    job_id = slow.add_job("batch_file", {}, lane="batch")
    slow.claim_job("batch")
    assert other.resume_interrupted_jobs()[0] == 1 and other.claim_job("batch")["id"] == job_id
    slow.retry_job(job_id, error="attempt 1 failed", not_before=0)  # would queue it while the other runs it
    slow.park_job(job_id, waiting_for="h", not_before=0)
    slow.release_job(job_id)
    slow.finish_job(job_id, status="failed", error="late")
    job = other.job(job_id)
    assert (job["status"], job["claimed_by"], job["error"]) == ("running", other.owner, None)
    other.finish_job(job_id, status="done", result={"ok": True})
    assert other.job(job_id)["status"] == "done"
    slow.finish_job(job_id, status="failed", error="later still")  # an ended job stays as it ended
    slow.retry_job(job_id, error="later still", not_before=0)
    assert other.job(job_id)["status"] == "done" and other.job(job_id)["error"] is None


def repo_status(repo, job_id: str) -> str:
    return repo.job(job_id)["status"]


@pytest.fixture
def postgres_repo(postgres_url):
    from service.postgres import PostgresRepository

    opened = []

    def open_(**kw):
        opened.append(PostgresRepository(postgres_url, pool_size=2, **kw))
        return opened[-1]

    yield open_
    for repo in opened:
        repo.close()


def test_postgres_leaves_the_jobs_of_a_live_instance_alone(postgres_repo):
    live, starting = postgres_repo(lease_s=3600.0), postgres_repo()
    job_id = live.add_job("batch_file", {}, lane="batch")
    live.claim_job("batch")
    assert starting.resume_interrupted_jobs() == (0, [])  # unlike SQLite, where the lock proves it dead
    assert starting.job(job_id)["status"] == "running" and starting.claim_job("batch") is None


def test_postgres_migrates_an_empty_database_to_the_newest_version(postgres_repo, postgres_url):
    import psycopg

    from service.postgres import migrations

    repo = postgres_repo()
    newest = len(migrations())
    assert newest >= 2 and repo.schema_versions == (0, newest)
    with psycopg.connect(postgres_url) as conn:
        versions = [r[0] for r in conn.execute("SELECT version FROM schema_version ORDER BY version")]
        tables = {r[0] for r in conn.execute("SELECT table_name FROM information_schema.tables "
                                             "WHERE table_schema = current_schema()")}
    assert versions == list(range(1, newest + 1))
    assert tables >= {"machines", "libraries", "uploads", "batches", "batch_files", "jobs", "diagnoses", "reports",
                      "api_keys", "schema_version"}
    assert postgres_repo().schema_versions == (newest, newest)  # a second instance finds nothing to do


def test_postgres_migrates_a_database_of_the_previous_version_keeping_its_rows(postgres_repo, postgres_url):
    import psycopg
    from psycopg.rows import dict_row

    from service.postgres import apply_migrations, migrations

    newest = len(migrations())
    with psycopg.connect(postgres_url, row_factory=dict_row) as conn:  # the previous version, with a job running
        assert apply_migrations(conn, upto=newest - 1) == (0, newest - 1)
        conn.execute("INSERT INTO machines VALUES ('k7', 'k7', '[r]', 'h', 1, 1)")
        conn.execute("INSERT INTO jobs (id, kind, payload, status, created, updated, lane, attempts) "
                     "VALUES ('job_old', 'batch_file', '{}', 'running', 1, 1, 'batch', 1)")
    repo = postgres_repo()
    assert repo.schema_versions == (newest - 1, newest)
    assert repo.machine("k7")["name"] == "k7"
    assert repo.resume_interrupted_jobs() == (1, [])  # a job running before leases existed has none: it is taken back
    assert repo.claim_job("batch")["id"] == "job_old"


def test_postgres_refuses_a_schema_newer_than_the_code(postgres_repo, postgres_url):
    import psycopg

    postgres_repo()
    with psycopg.connect(postgres_url) as conn:
        conn.execute("INSERT INTO schema_version VALUES (999, '0999_future.sql', 0)")
    with pytest.raises(RuntimeError, match="newer than this code"):
        postgres_repo()


def test_both_backends_implement_every_method_of_the_interface_with_its_signature():
    import inspect

    from service.postgres import PostgresRepository
    from service.repository import Repository
    from service.storage import SqliteRepository

    methods = [name for name, value in vars(Repository).items() if callable(value) and not name.startswith("_")]
    assert len(methods) > 30 and "renew_leases" in methods
    for backend in (SqliteRepository, PostgresRepository):
        for name in methods:
            wanted = inspect.signature(getattr(Repository, name))
            got = inspect.signature(getattr(backend, name))
            assert list(got.parameters) == list(wanted.parameters), f"{backend.__name__}.{name}{got} != {wanted}"
            assert [p.kind for p in got.parameters.values()] == [p.kind for p in wanted.parameters.values()]
