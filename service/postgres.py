"""Persistence on PostgreSQL, for several service instances on one database (``COUPLINGDX_DATABASE_URL``).

`PostgresRepository` implements `service.repository.Repository` with psycopg 3 and a connection pool (the
``postgres`` extra); rows come back exactly as `service.storage.SqliteRepository` gives them. What differs:

- the schema evolves by the numbered SQL files of ``service/migrations/postgres/`` (``0001_base.sql``, ...),
  applied at start-up in one transaction under an advisory lock and recorded in ``schema_version``: instances
  starting together migrate once, and a database from an older version opens as it is;
- a job is claimed with ``SELECT ... FOR UPDATE SKIP LOCKED``: claimers on other connections, processes or
  hosts skip the row one of them is taking instead of waiting for it;
- a claim is a lease (``claimed_by``, ``lease_until`` on the database's clock, so the hosts' clocks need not
  agree), renewed by the runner's heartbeat (`renew_leases`); `resume_interrupted_jobs` queues again only the
  jobs whose lease ran out, never those another live instance is running.
"""

from __future__ import annotations

import json
import os
import socket
import threading
import time
import uuid
from importlib import resources
from typing import Any

from service.exceptions import Conflict, DatabaseUnavailable

__all__ = ["MIGRATIONS_PACKAGE", "PostgresRepository", "apply_migrations", "database_problem", "migrations"]

MIGRATIONS_PACKAGE = "service.migrations.postgres"
MIGRATION_LOCK = 0x636F75706C  # pg_advisory_xact_lock key: "coupl"
SUMMARY_COLUMNS = ("id, machine_id, batch_id, created, condition, confidence, offset_m, angle_rad, offset_low_m, "
                   "offset_high_m, angle_low_rad, angle_high_rad, zone")
NOT_TAKEN = " AND status IN ('queued', 'running') AND NOT (status='running' AND claimed_by IS DISTINCT FROM %s)"
"""A job's end, retry or parking by this owner: not once it has ended, nor once another owner has taken it
(this owner's lease ran out meanwhile). Work done under a lost lease is kept (results are idempotent), but
its owner no longer changes the job's state."""
DB_NOW = "extract(epoch from clock_timestamp())"
"""The database's clock in unix seconds: leases are set and judged by it alone."""


def migrations() -> list[tuple[int, str, str]]:
    """The migrations shipped with the package: (version, file name, SQL), in order; versions 1, 2, ... with no gap."""
    found = []
    for entry in resources.files(MIGRATIONS_PACKAGE).iterdir():
        if entry.name.endswith(".sql"):
            found.append((int(entry.name.split("_", 1)[0]), entry.name, entry.read_text(encoding="utf-8")))
    found.sort()
    if [v for v, _, _ in found] != list(range(1, len(found) + 1)):
        raise RuntimeError(f"migrations {[name for _, name, _ in found]} are not numbered 1, 2, ... without gaps")
    return found


def apply_migrations(conn: Any, *, upto: int | None = None) -> tuple[int, int]:
    """Bring the schema of ``conn``'s search path to version ``upto`` (default: the newest) in the connection's
    current transaction; return (version before, version after). Commit is the caller's."""
    conn.execute("SELECT pg_advisory_xact_lock(%s)", (MIGRATION_LOCK,))
    conn.execute("CREATE TABLE IF NOT EXISTS schema_version (version INTEGER PRIMARY KEY, name TEXT NOT NULL, "
                 "applied DOUBLE PRECISION NOT NULL)")
    before = conn.execute("SELECT COALESCE(MAX(version), 0) AS v FROM schema_version").fetchone()["v"]
    known = migrations()
    if before > len(known):
        raise RuntimeError(f"the database's schema is version {before}, newer than this code's {len(known)}: "
                           "upgrade couplingdx")
    after = before
    for version, name, sql in known[before:upto]:
        conn.execute(sql)
        conn.execute("INSERT INTO schema_version VALUES (%s, %s, %s)", (version, name, time.time()))
        after = version
    return before, after


def database_problem(url: str, *, timeout_s: int = 5) -> str | None:
    """Why the service could not use the PostgreSQL database at ``url`` (one line), or None if it can."""
    try:
        import psycopg
        import psycopg_pool  # noqa: F401 - the repository's pool
    except ImportError:
        return "COUPLINGDX_DATABASE_URL needs the 'postgres' extra: pip install 'couplingdx[postgres]'"
    try:
        with psycopg.connect(url, connect_timeout=timeout_s) as conn:
            conn.execute("SELECT 1")
    except psycopg.Error as exc:
        lines = str(exc).strip().splitlines()
        return f"cannot reach the database {url.rsplit('@', 1)[-1]!r}: {lines[0] if lines else type(exc).__name__}"
    return None


def _job(row: dict[str, Any] | None) -> dict[str, Any] | None:
    if row is None:
        return None
    job = dict(row)
    job["payload"] = json.loads(job["payload"])
    job["result"] = json.loads(job["result"]) if job.get("result") else None
    return job


def _new_id(prefix: str) -> str:
    return f"{prefix}_{uuid.uuid4().hex[:16]}"


class PostgresRepository:
    """All SQL for PostgreSQL; every method runs one short transaction on a pooled connection (thread-safe)."""

    def __init__(self, url: str, *, lease_s: float = 30.0, pool_size: int = 8, owner: str | None = None) -> None:
        problem = database_problem(url)
        if problem:  # at once, in one line, rather than the pool's timeout
            raise DatabaseUnavailable(problem)
        from psycopg.rows import dict_row
        from psycopg_pool import ConnectionPool

        self.url, self.lease_s = url, lease_s
        self.owner = owner or f"{socket.gethostname()}:{os.getpid()}:{uuid.uuid4().hex[:8]}"
        """Who claims this repository's jobs: host, process and a nonce (a restarted process is another owner)."""
        self.jobs_added = threading.Event()
        self._pool = ConnectionPool(url, min_size=1, max_size=pool_size, kwargs={"row_factory": dict_row},
                                    open=True, name="couplingdx")
        try:
            self._pool.wait(timeout=30.0)
            with self._pool.connection() as conn:
                self.schema_versions = apply_migrations(conn)
                """(version found, version now) of the schema at start-up."""
        except BaseException:
            self._pool.close()
            raise

    def close(self) -> None:
        self._pool.close()

    def _one(self, sql: str, params: Any = ()) -> dict[str, Any] | None:
        with self._pool.connection() as conn:
            return conn.execute(sql, params).fetchone()

    def _all(self, sql: str, params: Any = ()) -> list[dict[str, Any]]:
        with self._pool.connection() as conn:
            return conn.execute(sql, params).fetchall()

    def _run(self, sql: str, params: Any = ()) -> int:
        """Execute one statement in its own transaction; return the rows it changed."""
        with self._pool.connection() as conn:
            return conn.execute(sql, params).rowcount

    def ping(self) -> bool:
        return (self._one("SELECT 1 AS one") or {}).get("one") == 1

    # machines
    def create_machine(self, machine_id: str, name: str, rig_toml: str, rig_hash: str) -> dict[str, Any]:
        from psycopg.errors import UniqueViolation

        now = time.time()
        try:
            self._run("INSERT INTO machines (id, name, rig_toml, rig_hash, created, updated) "
                      "VALUES (%s,%s,%s,%s,%s,%s)", (machine_id, name, rig_toml, rig_hash, now, now))
        except UniqueViolation:
            raise Conflict(f"machine {machine_id!r} exists already: PUT or PATCH /v1/machines/{machine_id} "
                           "changes it") from None
        return self.machine(machine_id) or {}

    def upsert_machine(self, machine_id: str, name: str, rig_toml: str, rig_hash: str) -> tuple[dict[str, Any], bool]:
        now = time.time()
        with self._pool.connection() as conn:
            old = conn.execute("SELECT rig_hash FROM machines WHERE id=%s FOR UPDATE", (machine_id,)).fetchone()
            row = conn.execute(
                "INSERT INTO machines (id, name, rig_toml, rig_hash, created, updated) VALUES (%s,%s,%s,%s,%s,%s) "
                "ON CONFLICT (id) DO UPDATE SET name=excluded.name, "
                "rig_toml=excluded.rig_toml, rig_hash=excluded.rig_hash, updated=excluded.updated RETURNING *",
                (machine_id, name, rig_toml, rig_hash, now, now)).fetchone()
        return row, old is None or old["rig_hash"] != rig_hash

    def rename_machine(self, machine_id: str, name: str) -> dict[str, Any] | None:
        return self._one("UPDATE machines SET name=%s, updated=%s WHERE id=%s RETURNING *",
                         (name, time.time(), machine_id))

    def set_machine_metadata(self, machine_id: str, metadata: dict[str, Any] | None) -> dict[str, Any] | None:
        return self._one("UPDATE machines SET metadata=%s, updated=%s WHERE id=%s RETURNING *",
                         (None if metadata is None else json.dumps(metadata), time.time(), machine_id))

    def machine(self, machine_id: str) -> dict[str, Any] | None:
        return self._one("SELECT * FROM machines WHERE id=%s", (machine_id,))

    def machines(self) -> list[dict[str, Any]]:
        return self._all("SELECT * FROM machines ORDER BY id")

    def delete_machine(self, machine_id: str) -> bool:
        return self._run("DELETE FROM machines WHERE id=%s", (machine_id,)) > 0

    # libraries
    def library(self, rig_hash: str) -> dict[str, Any] | None:
        return self._one("SELECT * FROM libraries WHERE rig_hash=%s", (rig_hash,))

    def libraries(self) -> list[dict[str, Any]]:
        return self._all("SELECT * FROM libraries ORDER BY rig_hash")

    def set_library(self, rig_hash: str, *, status: str, path: str | None = None, job_id: str | None = None,
                    error: str | None = None) -> None:
        self._run("INSERT INTO libraries VALUES (%s,%s,%s,%s,%s,%s) ON CONFLICT (rig_hash) DO UPDATE SET "
                  "path=COALESCE(excluded.path, libraries.path), status=excluded.status, "
                  "job_id=COALESCE(excluded.job_id, libraries.job_id), error=excluded.error, updated=excluded.updated",
                  (rig_hash, path, status, job_id, error, time.time()))

    # uploads and batches
    def add_upload(self, sha256: str, size: int) -> None:
        self._run("INSERT INTO uploads VALUES (%s,%s,%s,0) ON CONFLICT DO NOTHING", (sha256, size, time.time()))

    def mark_upload_processed(self, sha256: str) -> None:
        self._run("UPDATE uploads SET processed=1 WHERE sha256=%s", (sha256,))

    def expired_failed_uploads(self, cutoff: float) -> list[str]:
        rows = self._all(
            "SELECT u.sha256 FROM uploads u WHERE u.created < %s AND u.processed = 0 "
            "AND NOT EXISTS (SELECT 1 FROM batch_files f WHERE f.sha256 = u.sha256 AND f.status != 'failed') "
            "AND NOT EXISTS (SELECT 1 FROM batch_files f JOIN jobs j ON j.id = f.job_id "
            "                WHERE f.sha256 = u.sha256 AND j.status IN ('queued', 'running'))", (cutoff,))
        return [r["sha256"] for r in rows]

    def delete_upload(self, sha256: str) -> None:
        self._run("DELETE FROM uploads WHERE sha256=%s", (sha256,))

    def create_batch(self, batch_id: str, machine_id: str | None, files: list[tuple[str, str, int]],
                     job_kind: str, *, priority: int = 0, max_attempts: int = 5) -> list[str]:
        now = time.time()
        jobs, batch_files = [], []
        for position, (filename, sha256, size) in enumerate(files):
            job_id = _new_id("job")
            payload = {"batch_id": batch_id, "position": position, "sha256": sha256, "machine_id": machine_id}
            jobs.append((job_id, job_kind, json.dumps(payload), now, now, "batch", priority, max_attempts))
            batch_files.append((batch_id, position, filename, sha256, size, job_id))
        with self._pool.connection() as conn, conn.cursor() as cur:
            cur.execute("INSERT INTO batches VALUES (%s,%s,%s)", (batch_id, machine_id, now))
            cur.executemany(self._INSERT_JOB, jobs)
            cur.executemany("INSERT INTO batch_files (batch_id, position, filename, sha256, size, status, job_id) "
                            "VALUES (%s,%s,%s,%s,%s,'queued',%s)", batch_files)
        self.jobs_added.set()
        return [job[0] for job in jobs]

    def batch(self, batch_id: str) -> dict[str, Any] | None:
        with self._pool.connection() as conn:
            row = conn.execute("SELECT * FROM batches WHERE id=%s", (batch_id,)).fetchone()
            if row is None:
                return None
            files = [{**r, "warnings": json.loads(r["warnings"] or "[]")} for r in conn.execute(
                "SELECT * FROM batch_files WHERE batch_id=%s ORDER BY position", (batch_id,))]
            results = conn.execute(f"SELECT {SUMMARY_COLUMNS}, source_sha256, record_index FROM diagnoses "
                                   "WHERE batch_id=%s ORDER BY source_sha256, record_index", (batch_id,)).fetchall()
        return {**row, "files": files, "results": results}

    def batch_file(self, batch_id: str, position: int) -> dict[str, Any] | None:
        return self._one("SELECT * FROM batch_files WHERE batch_id=%s AND position=%s", (batch_id, position))

    def set_batch_file(self, batch_id: str, position: int, *, status: str, n_records: int | None = None,
                       error: str | None = None, warnings: list[str] | None = None,
                       machines: list[str] | None = None) -> None:
        """Set a batch file's status; ``warnings`` and ``machines``, when given, replace the stored ones."""
        self._run("UPDATE batch_files SET status=%s, n_records=COALESCE(%s, n_records), error=%s, "
                  "warnings=COALESCE(%s, warnings), machines=COALESCE(%s, machines) WHERE batch_id=%s AND position=%s",
                  (status, n_records, error, None if warnings is None else json.dumps(warnings),
                   None if machines is None else json.dumps(machines), batch_id, position))

    # jobs
    _INSERT_JOB = ("INSERT INTO jobs (id, kind, payload, status, created, updated, lane, priority, max_attempts) "
                   "VALUES (%s,%s,%s,'queued',%s,%s,%s,%s,%s)")

    def add_job(self, kind: str, payload: dict[str, Any], *, lane: str, priority: int = 0,
                max_attempts: int = 5) -> str:
        job_id, now = _new_id("job"), time.time()
        self._run(self._INSERT_JOB, (job_id, kind, json.dumps(payload), now, now, lane, priority, max_attempts))
        self.jobs_added.set()
        return job_id

    def claim_job(self, lane: str) -> dict[str, Any] | None:
        """The next claimable job of ``lane``, leased to this repository's owner for ``lease_s``; rows other
        claimers hold are skipped, not waited for."""
        now = time.time()
        return _job(self._one(
            "UPDATE jobs SET status='running', attempts=attempts+1, started=%(now)s, updated=%(now)s, "
            f"waiting_for=NULL, claimed_by=%(owner)s, lease_until={DB_NOW} + %(lease)s "
            "WHERE id = (SELECT id FROM jobs WHERE lane=%(lane)s AND status='queued' AND not_before<=%(now)s "
            "            ORDER BY priority DESC, created LIMIT 1 FOR UPDATE SKIP LOCKED) RETURNING *",
            {"now": now, "owner": self.owner, "lease": self.lease_s, "lane": lane}))

    def renew_leases(self) -> int:
        """Extend the lease of every job this owner is running by ``lease_s`` from now; return how many."""
        return self._run(f"UPDATE jobs SET lease_until={DB_NOW} + %s WHERE status='running' AND claimed_by=%s",
                         (self.lease_s, self.owner))

    def finish_job(self, job_id: str, *, status: str, error: str | None = None,
                   result: dict[str, Any] | None = None) -> None:
        now = time.time()
        self._run("UPDATE jobs SET status=%s, error=COALESCE(%s, error), result=%s, finished=%s, updated=%s, "
                  f"progress=CASE WHEN %s='done' THEN 1 ELSE progress END, lease_until=NULL WHERE id=%s{NOT_TAKEN}",
                  (status, error, json.dumps(result) if result is not None else None, now, now, status, job_id,
                   self.owner))

    def retry_job(self, job_id: str, *, error: str, not_before: float) -> None:
        self._run("UPDATE jobs SET status='queued', error=%s, not_before=%s, updated=%s, lease_until=NULL "
                  f"WHERE id=%s{NOT_TAKEN}", (error, not_before, time.time(), job_id, self.owner))
        self.jobs_added.set()

    def park_job(self, job_id: str, *, waiting_for: str, not_before: float) -> None:
        self._run("UPDATE jobs SET status='queued', attempts=GREATEST(attempts-1, 0), waiting_for=%s, "
                  f"not_before=%s, updated=%s, lease_until=NULL WHERE id=%s{NOT_TAKEN}",
                  (waiting_for, not_before, time.time(), job_id, self.owner))

    def release_job(self, job_id: str) -> None:
        self._run("UPDATE jobs SET status='queued', attempts=GREATEST(attempts-1, 0), not_before=0, updated=%s, "
                  "lease_until=NULL WHERE id=%s AND status='running' AND claimed_by=%s",
                  (time.time(), job_id, self.owner))

    def wake_jobs(self, waiting_for: str) -> int:
        woken = self._run("UPDATE jobs SET not_before=0, waiting_for=NULL, updated=%s "
                          "WHERE waiting_for=%s AND status='queued'", (time.time(), waiting_for))
        if woken:
            self.jobs_added.set()
        return woken

    def requeue_job(self, job_id: str, *, max_attempts: int) -> bool:
        changed = self._run("UPDATE jobs SET status='queued', attempts=0, max_attempts=%s, not_before=0, "
                            "progress=0, updated=%s WHERE id=%s AND status IN ('done', 'failed')",
                            (max_attempts, time.time(), job_id))
        if changed:
            self.jobs_added.set()
        return changed > 0

    def resume_interrupted_jobs(self) -> tuple[int, list[dict[str, Any]]]:
        """Running jobs whose lease ran out (their instance died): queue them again, or fail those that have
        used all their attempts; the jobs of live instances, which renew their leases, are left alone."""
        now = time.time()
        expired = f"status='running' AND (lease_until IS NULL OR lease_until <= {DB_NOW})"
        with self._pool.connection() as conn:
            spent = [_job(r) for r in conn.execute(
                "UPDATE jobs SET status='failed', finished=%s, updated=%s, lease_until=NULL, error='the service "
                "stopped while running this job on each of its ' || attempts || ' attempts (does it crash the "
                f"service?)' WHERE {expired} AND attempts>=max_attempts RETURNING *", (now, now)).fetchall()]
            queued = conn.execute(f"UPDATE jobs SET status='queued', not_before=0, updated=%s, lease_until=NULL "
                                  f"WHERE {expired}", (now,)).rowcount
        if queued:
            self.jobs_added.set()
        return queued, [j for j in spent if j is not None]

    def set_progress(self, job_id: str, progress: float) -> None:
        self._run("UPDATE jobs SET progress=%s, updated=%s WHERE id=%s", (progress, time.time(), job_id))

    def job(self, job_id: str) -> dict[str, Any] | None:
        return _job(self._one("SELECT * FROM jobs WHERE id=%s", (job_id,)))

    def jobs(self, *, status: str | None = None, lane: str | None = None, limit: int = 100) -> list[dict[str, Any]]:
        rows = self._all("SELECT * FROM jobs WHERE (%(status)s::text IS NULL OR status=%(status)s) "
                         "AND (%(lane)s::text IS NULL OR lane=%(lane)s) ORDER BY created DESC LIMIT %(limit)s",
                         {"status": status, "lane": lane, "limit": limit})
        return [j for j in map(_job, rows) if j is not None]

    def job_counts(self) -> dict[tuple[str, str], int]:
        rows = self._all("SELECT lane, status, COUNT(*) AS n FROM jobs GROUP BY lane, status")
        return {(r["lane"], r["status"]): r["n"] for r in rows}

    def queue_depth(self) -> int:
        row = self._one("SELECT COUNT(*) AS n FROM jobs WHERE status IN ('queued','running')")
        return row["n"] if row else 0

    # diagnoses
    def add_diagnosis(self, *, machine_id: str, doc: dict[str, Any], batch_id: str | None = None,
                      source_sha256: str | None = None, record_index: int = 0) -> tuple[str, bool]:
        """Store a diagnosis once per (batch, source, record), whichever instance stores it first; return its
        id and whether it is new."""
        offset, angle = doc["offset_m"], doc["angle_rad"]
        with self._pool.connection() as conn:
            row = conn.execute(
                "INSERT INTO diagnoses (id, machine_id, batch_id, source_sha256, record_index, created, condition, "
                "confidence, offset_m, angle_rad, doc, offset_low_m, offset_high_m, angle_low_rad, angle_high_rad, "
                "zone) VALUES (%s,%s,%s,%s,%s,%s,%s,%s,%s,%s,%s,%s,%s,%s,%s,%s) "
                "ON CONFLICT (batch_id, source_sha256, record_index) DO NOTHING RETURNING id",
                (_new_id("dx"), machine_id, batch_id, source_sha256, record_index, time.time(), doc["condition"],
                 doc["confidence"], offset["estimate"], angle["estimate"], json.dumps(doc), offset.get("low"),
                 offset.get("high"), angle.get("low"), angle.get("high"),
                 (doc.get("severity") or {}).get("zone"))).fetchone()
            if row is not None:
                return row["id"], True
            old = conn.execute("SELECT id FROM diagnoses WHERE batch_id=%s AND source_sha256=%s AND record_index=%s",
                               (batch_id, source_sha256, record_index)).fetchone()
        return old["id"], False  # type: ignore[index]

    def diagnosis(self, diagnosis_id: str) -> dict[str, Any] | None:
        row = self._one("SELECT * FROM diagnoses WHERE id=%s", (diagnosis_id,))
        if row is not None:
            row["doc"] = json.loads(row["doc"])
        return row

    def diagnoses(self, machine_id: str, *, since: float | None, until: float | None, limit: int,
                  newest: bool = False) -> list[dict]:
        return self._all(
            f"SELECT {SUMMARY_COLUMNS} FROM diagnoses WHERE machine_id=%s AND created>=%s AND created<=%s "
            f"ORDER BY created {'DESC' if newest else 'ASC'} LIMIT %s",
            (machine_id, since if since is not None else 0.0, until if until is not None else 1e300, limit))

    def latest_diagnoses(self, *, limit: int) -> list[dict[str, Any]]:
        return self._all(
            "SELECT d.id, d.machine_id, d.created FROM machines m JOIN diagnoses d ON d.id = "
            "(SELECT id FROM diagnoses WHERE machine_id = m.id ORDER BY created DESC LIMIT 1) "
            "ORDER BY m.id LIMIT %s", (limit,))

    def report(self, diagnosis_id: str, *, version: int) -> str | None:
        row = self._one("SELECT html FROM reports WHERE diagnosis_id=%s AND version=%s", (diagnosis_id, version))
        return row["html"] if row else None

    def put_report(self, diagnosis_id: str, html: str, *, version: int) -> None:
        self._run("INSERT INTO reports VALUES (%s,%s,%s,%s) ON CONFLICT (diagnosis_id) DO UPDATE SET "
                  "version=excluded.version, html=excluded.html, created=excluded.created",
                  (diagnosis_id, version, html, time.time()))

    # plot data
    def put_plots(self, diagnosis_id: str, *, history: dict[str, Any], plots: dict[str, Any]) -> None:
        self._run("INSERT INTO diagnosis_plots SELECT id, machine_id, created, %s, %s FROM diagnoses WHERE id=%s "
                  "ON CONFLICT (diagnosis_id) DO UPDATE SET history=excluded.history, plots=excluded.plots",
                  (json.dumps(history), json.dumps(plots), diagnosis_id))

    def plots(self, diagnosis_id: str) -> dict[str, Any] | None:
        row = self._one("SELECT plots FROM diagnosis_plots WHERE diagnosis_id=%s", (diagnosis_id,))
        return json.loads(row["plots"]) if row else None

    def plot_history(self, machine_id: str, *, since: float | None, until: float | None, limit: int
                     ) -> list[dict[str, Any]]:
        rows = self._all(
            "SELECT diagnosis_id, created, history FROM diagnosis_plots WHERE machine_id=%s AND created>=%s AND "
            "created<=%s ORDER BY created DESC LIMIT %s",
            (machine_id, since if since is not None else 0.0, until if until is not None else 1e300, limit))
        return [{"id": r["diagnosis_id"], "created": r["created"], **json.loads(r["history"])} for r in rows][::-1]

    # api keys
    def add_key(self, name: str, key_hash: str) -> str:
        key_id = _new_id("key")
        with self._pool.connection() as conn:
            conn.execute("SELECT pg_advisory_xact_lock(hashtext(%s))", (f"api_key:{name}",))  # one name, one key
            if conn.execute("SELECT 1 FROM api_keys WHERE name=%s AND revoked IS NULL", (name,)).fetchone():
                raise Conflict(f"an API key named {name!r} exists already: revoke it first, or choose another name")
            conn.execute("INSERT INTO api_keys (id, name, hash, created) VALUES (%s,%s,%s,%s)",
                         (key_id, name, key_hash, time.time()))
        return key_id

    def key_exists(self, key_hash: str) -> bool:
        return self._one("SELECT 1 AS one FROM api_keys WHERE hash=%s AND revoked IS NULL", (key_hash,)) is not None

    def keys(self) -> list[dict[str, Any]]:
        return self._all("SELECT id, name, created, revoked FROM api_keys ORDER BY created")

    def revoke_key(self, name_or_id: str) -> bool:
        return self._run("UPDATE api_keys SET revoked=%s WHERE (id=%s OR name=%s) AND revoked IS NULL",
                         (time.time(), name_or_id, name_or_id)) > 0
