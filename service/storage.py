"""Persistence on SQLite (WAL): machines, libraries, uploads, batches, jobs, diagnoses, reports and API keys.

`SqliteRepository` implements `service.repository.Repository`; the schema evolves by numbered migrations
(``PRAGMA user_version``), so a data directory written by an older version opens as it is. For several
instances, `open_repository` gives `service.postgres.PostgresRepository` instead. Uploads
themselves live in the blob store (`service.blobs`).
"""

from __future__ import annotations

import fcntl
import json
import os
import socket
import sqlite3
import threading
import time
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from service.blobs import BlobStore, BlobWriter, UploadTooLarge
from service.exceptions import Conflict, DataDirLocked
from service.repository import Repository

__all__ = ["BlobStore", "BlobWriter", "DataDirLocked", "SqliteRepository", "UploadTooLarge", "lock_data_dir",
           "new_id", "open_repository"]

SCHEMA = """
CREATE TABLE IF NOT EXISTS machines (id TEXT PRIMARY KEY, name TEXT NOT NULL, rig_toml TEXT NOT NULL,
    rig_hash TEXT NOT NULL, created REAL NOT NULL, updated REAL NOT NULL);
CREATE TABLE IF NOT EXISTS libraries (rig_hash TEXT PRIMARY KEY, path TEXT, status TEXT NOT NULL, job_id TEXT,
    error TEXT, updated REAL NOT NULL);
CREATE TABLE IF NOT EXISTS uploads (sha256 TEXT PRIMARY KEY, size INTEGER NOT NULL, created REAL NOT NULL,
    processed INTEGER NOT NULL DEFAULT 0);
CREATE TABLE IF NOT EXISTS batches (id TEXT PRIMARY KEY, machine_id TEXT, created REAL NOT NULL);
CREATE TABLE IF NOT EXISTS batch_files (batch_id TEXT NOT NULL, position INTEGER NOT NULL, filename TEXT NOT NULL,
    sha256 TEXT NOT NULL, size INTEGER NOT NULL, status TEXT NOT NULL, n_records INTEGER, error TEXT, job_id TEXT,
    warnings TEXT, PRIMARY KEY (batch_id, position));
CREATE TABLE IF NOT EXISTS jobs (id TEXT PRIMARY KEY, kind TEXT NOT NULL, payload TEXT NOT NULL, status TEXT NOT NULL,
    progress REAL NOT NULL DEFAULT 0, error TEXT, result TEXT, attempts INTEGER NOT NULL DEFAULT 0,
    created REAL NOT NULL, updated REAL NOT NULL);
CREATE INDEX IF NOT EXISTS jobs_status ON jobs (status, created);
CREATE TABLE IF NOT EXISTS diagnoses (id TEXT PRIMARY KEY, machine_id TEXT NOT NULL, batch_id TEXT,
    source_sha256 TEXT, record_index INTEGER NOT NULL DEFAULT 0, created REAL NOT NULL, condition TEXT NOT NULL,
    confidence REAL NOT NULL, offset_m REAL NOT NULL, angle_rad REAL NOT NULL, doc TEXT NOT NULL,
    UNIQUE (batch_id, source_sha256, record_index));
CREATE INDEX IF NOT EXISTS diagnoses_machine ON diagnoses (machine_id, created);
CREATE TABLE IF NOT EXISTS api_keys (id TEXT PRIMARY KEY, name TEXT NOT NULL, hash TEXT NOT NULL UNIQUE,
    created REAL NOT NULL);
"""

MIGRATIONS: tuple[str, ...] = (
    # 1: job lanes, priorities, back-off and timing; what a batch file's records name; interval bounds and
    # ISO zone beside each diagnosis (for trend plots without parsing documents); stored reports; revocable keys.
    """
    ALTER TABLE jobs ADD COLUMN lane TEXT NOT NULL DEFAULT 'batch';
    ALTER TABLE jobs ADD COLUMN priority INTEGER NOT NULL DEFAULT 0;
    ALTER TABLE jobs ADD COLUMN not_before REAL NOT NULL DEFAULT 0;
    ALTER TABLE jobs ADD COLUMN max_attempts INTEGER NOT NULL DEFAULT 5;
    ALTER TABLE jobs ADD COLUMN waiting_for TEXT;
    ALTER TABLE jobs ADD COLUMN started REAL;
    ALTER TABLE jobs ADD COLUMN finished REAL;
    UPDATE jobs SET lane = 'library' WHERE kind = 'library';
    CREATE INDEX jobs_claim ON jobs (lane, status, priority DESC, created);
    CREATE INDEX jobs_waiting ON jobs (waiting_for) WHERE waiting_for IS NOT NULL;
    ALTER TABLE batch_files ADD COLUMN machines TEXT;
    CREATE INDEX batch_files_sha ON batch_files (sha256);
    ALTER TABLE diagnoses ADD COLUMN offset_low_m REAL;
    ALTER TABLE diagnoses ADD COLUMN offset_high_m REAL;
    ALTER TABLE diagnoses ADD COLUMN angle_low_rad REAL;
    ALTER TABLE diagnoses ADD COLUMN angle_high_rad REAL;
    ALTER TABLE diagnoses ADD COLUMN zone TEXT;
    UPDATE diagnoses SET offset_low_m = json_extract(doc, '$.offset_m.low'),
        offset_high_m = json_extract(doc, '$.offset_m.high'), angle_low_rad = json_extract(doc, '$.angle_rad.low'),
        angle_high_rad = json_extract(doc, '$.angle_rad.high'), zone = json_extract(doc, '$.severity.zone');
    CREATE TABLE reports (diagnosis_id TEXT PRIMARY KEY, version INTEGER NOT NULL, html TEXT NOT NULL,
        created REAL NOT NULL);
    ALTER TABLE api_keys ADD COLUMN revoked REAL;
    """,
    # 2: who claimed a running job and until when (unix s): the lease the runner's heartbeat renews.
    """
    ALTER TABLE jobs ADD COLUMN claimed_by TEXT;
    ALTER TABLE jobs ADD COLUMN lease_until REAL;
    UPDATE jobs SET lease_until = 0 WHERE status = 'running';
    """,
    # 3: a machine's metadata (speed range, keyphasor, rotation, measurement points, clearances) as JSON; the
    # plot data of each diagnosis (orbit, centreline, waveform) and its point of the machine-history plots
    # (trend, Bode, polar), so those plots need neither the record nor a re-analysis.
    """
    ALTER TABLE machines ADD COLUMN metadata TEXT;
    CREATE TABLE diagnosis_plots (diagnosis_id TEXT PRIMARY KEY, machine_id TEXT NOT NULL, created REAL NOT NULL,
        history TEXT NOT NULL, plots TEXT NOT NULL);
    CREATE INDEX diagnosis_plots_machine ON diagnosis_plots (machine_id, created);
    """,
)

NOT_TAKEN = " AND status IN ('queued', 'running') AND NOT (status='running' AND claimed_by IS NOT ?)"
"""A job's end, retry or parking by this owner: not once it has ended, nor once another owner has taken it
(this owner's lease ran out meanwhile)."""

SUMMARY_COLUMNS = ("id, machine_id, batch_id, created, condition, confidence, offset_m, angle_rad, offset_low_m, "
                   "offset_high_m, angle_low_rad, angle_high_rad, zone")


def new_id(prefix: str) -> str:
    return f"{prefix}_{uuid.uuid4().hex[:16]}"


def lock_data_dir(data_dir: Path) -> int:
    """Take the data directory's exclusive lock for this process (a second service on it is refused) and
    write this process's id into the lock file; return its descriptor (the lock lasts until it is closed)."""
    data_dir.mkdir(parents=True, exist_ok=True)
    fd = os.open(data_dir / "service.lock", os.O_RDWR | os.O_CREAT, 0o600)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        holder = os.pread(fd, 32, 0).decode("ascii", "replace").strip()
        os.close(fd)
        who = f" (pid {holder})" if holder.isdigit() else ""
        raise DataDirLocked(f"data directory {str(data_dir)!r} is in use by another couplingdx service{who}") \
            from None
    os.ftruncate(fd, 0)
    os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
    return fd


def open_repository(data_dir: Path, *, database_url: str | None = None, lease_s: float = 30.0,
                    pool_size: int = 10) -> Repository:
    """The service's repository: PostgreSQL at ``database_url`` (`service.postgres`, several instances may
    share it), else the data directory's SQLite file (one instance, under the data directory's lock)."""
    if database_url:
        from service.postgres import PostgresRepository

        return PostgresRepository(database_url, lease_s=lease_s, pool_size=pool_size)
    return SqliteRepository(data_dir / "couplingdx.sqlite", lease_s=lease_s)


def _job(row: sqlite3.Row | None) -> dict[str, Any] | None:
    if row is None:
        return None
    job = dict(row)
    job["payload"] = json.loads(job["payload"])
    job["result"] = json.loads(job["result"]) if job.get("result") else None
    return job


class SqliteRepository:
    """All SQL lives here; every method opens its own short transaction (safe across threads)."""

    def __init__(self, path: Path, *, lease_s: float = 30.0, owner: str | None = None) -> None:
        self.path, self.lease_s = path, lease_s
        self.owner = owner or f"{socket.gethostname()}:{os.getpid()}:{uuid.uuid4().hex[:8]}"
        """Who claims this repository's jobs (host, process, nonce); one owner per data directory at a time."""
        self._local = threading.local()
        self.jobs_added = threading.Event()
        self._migrate()

    def _conn(self) -> sqlite3.Connection:
        conn = getattr(self._local, "conn", None)
        if conn is None:
            conn = sqlite3.connect(self.path, timeout=30.0, isolation_level=None)
            conn.row_factory = sqlite3.Row
            conn.execute("PRAGMA journal_mode=WAL")
            conn.execute("PRAGMA synchronous=NORMAL")
            conn.execute("PRAGMA foreign_keys=ON")
            self._local.conn = conn
        return conn

    def _migrate(self) -> None:
        conn = self._conn()
        conn.executescript(SCHEMA)
        columns = {row["name"] for row in conn.execute("PRAGMA table_info(batch_files)")}
        if "warnings" not in columns:  # a data directory from before reader warnings were kept
            conn.execute("ALTER TABLE batch_files ADD COLUMN warnings TEXT")
        with self._tx() as db:  # one writer migrates; the others find the version raised
            version = db.execute("PRAGMA user_version").fetchone()[0]
            for number, script in enumerate(MIGRATIONS[version:], start=version + 1):
                for statement in filter(str.strip, script.split(";")):
                    db.execute(statement)
                db.execute(f"PRAGMA user_version = {number}")

    @contextmanager
    def _tx(self) -> Iterator[sqlite3.Connection]:
        conn = self._conn()
        conn.execute("BEGIN IMMEDIATE")
        try:
            yield conn
            conn.execute("COMMIT")
        except BaseException:
            conn.execute("ROLLBACK")
            raise

    def close(self) -> None:
        """Close this thread's connection (the others close with their threads)."""
        conn = getattr(self._local, "conn", None)
        if conn is not None:
            conn.close()
            self._local.conn = None

    def ping(self) -> bool:
        return self._conn().execute("SELECT 1").fetchone()[0] == 1

    # machines
    def create_machine(self, machine_id: str, name: str, rig_toml: str, rig_hash: str) -> dict[str, Any]:
        now = time.time()
        try:
            with self._tx() as db:
                db.execute("INSERT INTO machines (id, name, rig_toml, rig_hash, created, updated) VALUES "
                           "(?,?,?,?,?,?)", (machine_id, name, rig_toml, rig_hash, now, now))
        except sqlite3.IntegrityError:
            raise Conflict(f"machine {machine_id!r} exists already: PUT or PATCH /v1/machines/{machine_id} "
                           "changes it") from None
        return self.machine(machine_id) or {}

    def upsert_machine(self, machine_id: str, name: str, rig_toml: str, rig_hash: str) -> tuple[dict[str, Any], bool]:
        now = time.time()
        with self._tx() as db:
            old = db.execute("SELECT rig_hash FROM machines WHERE id=?", (machine_id,)).fetchone()
            if old is None:
                db.execute("INSERT INTO machines (id, name, rig_toml, rig_hash, created, updated) VALUES "
                           "(?,?,?,?,?,?)", (machine_id, name, rig_toml, rig_hash, now, now))
            else:
                db.execute("UPDATE machines SET name=?, rig_toml=?, rig_hash=?, updated=? WHERE id=?",
                           (name, rig_toml, rig_hash, now, machine_id))
        return self.machine(machine_id) or {}, old is None or old["rig_hash"] != rig_hash

    def rename_machine(self, machine_id: str, name: str) -> dict[str, Any] | None:
        with self._tx() as db:
            db.execute("UPDATE machines SET name=?, updated=? WHERE id=?", (name, time.time(), machine_id))
        return self.machine(machine_id)

    def set_machine_metadata(self, machine_id: str, metadata: dict[str, Any] | None) -> dict[str, Any] | None:
        with self._tx() as db:
            db.execute("UPDATE machines SET metadata=?, updated=? WHERE id=?",
                       (None if metadata is None else json.dumps(metadata), time.time(), machine_id))
        return self.machine(machine_id)

    def machine(self, machine_id: str) -> dict[str, Any] | None:
        row = self._conn().execute("SELECT * FROM machines WHERE id=?", (machine_id,)).fetchone()
        return dict(row) if row else None

    def machines(self) -> list[dict[str, Any]]:
        return [dict(r) for r in self._conn().execute("SELECT * FROM machines ORDER BY id")]

    def delete_machine(self, machine_id: str) -> bool:
        with self._tx() as db:
            return db.execute("DELETE FROM machines WHERE id=?", (machine_id,)).rowcount > 0

    # libraries
    def library(self, rig_hash: str) -> dict[str, Any] | None:
        row = self._conn().execute("SELECT * FROM libraries WHERE rig_hash=?", (rig_hash,)).fetchone()
        return dict(row) if row else None

    def libraries(self) -> list[dict[str, Any]]:
        return [dict(r) for r in self._conn().execute("SELECT * FROM libraries ORDER BY rig_hash")]

    def set_library(self, rig_hash: str, *, status: str, path: str | None = None, job_id: str | None = None,
                    error: str | None = None) -> None:
        with self._tx() as db:
            db.execute("INSERT INTO libraries VALUES (?,?,?,?,?,?) ON CONFLICT(rig_hash) DO UPDATE SET "
                       "path=COALESCE(excluded.path, path), status=excluded.status, "
                       "job_id=COALESCE(excluded.job_id, job_id), error=excluded.error, updated=excluded.updated",
                       (rig_hash, path, status, job_id, error, time.time()))

    # uploads and batches
    def add_upload(self, sha256: str, size: int) -> None:
        with self._tx() as db:
            db.execute("INSERT OR IGNORE INTO uploads VALUES (?,?,?,0)", (sha256, size, time.time()))

    def mark_upload_processed(self, sha256: str) -> None:
        with self._tx() as db:
            db.execute("UPDATE uploads SET processed=1 WHERE sha256=?", (sha256,))

    def expired_failed_uploads(self, cutoff: float) -> list[str]:
        rows = self._conn().execute(
            "SELECT u.sha256 FROM uploads u WHERE u.created < ? AND u.processed = 0 "
            "AND NOT EXISTS (SELECT 1 FROM batch_files f WHERE f.sha256 = u.sha256 AND f.status != 'failed') "
            "AND NOT EXISTS (SELECT 1 FROM batch_files f JOIN jobs j ON j.id = f.job_id "
            "                WHERE f.sha256 = u.sha256 AND j.status IN ('queued', 'running'))", (cutoff,))
        return [r[0] for r in rows]

    def delete_upload(self, sha256: str) -> None:
        with self._tx() as db:
            db.execute("DELETE FROM uploads WHERE sha256=?", (sha256,))

    def create_batch(self, batch_id: str, machine_id: str | None, files: list[tuple[str, str, int]],
                     job_kind: str, *, priority: int = 0, max_attempts: int = 5) -> list[str]:
        now = time.time()
        job_ids = []
        with self._tx() as db:
            db.execute("INSERT INTO batches VALUES (?,?,?)", (batch_id, machine_id, now))
            for position, (filename, sha256, size) in enumerate(files):
                job_id = new_id("job")
                payload = {"batch_id": batch_id, "position": position, "sha256": sha256, "machine_id": machine_id}
                self._insert_job(db, job_id, job_kind, payload, "batch", priority, max_attempts, now)
                db.execute("INSERT INTO batch_files (batch_id, position, filename, sha256, size, status, job_id) "
                           "VALUES (?,?,?,?,?,'queued',?)", (batch_id, position, filename, sha256, size, job_id))
                job_ids.append(job_id)
        self.jobs_added.set()
        return job_ids

    def batch(self, batch_id: str) -> dict[str, Any] | None:
        row = self._conn().execute("SELECT * FROM batches WHERE id=?", (batch_id,)).fetchone()
        if row is None:
            return None
        files = [{**dict(r), "warnings": json.loads(r["warnings"] or "[]")} for r in self._conn().execute(
            "SELECT * FROM batch_files WHERE batch_id=? ORDER BY position", (batch_id,))]
        results = [dict(r) for r in self._conn().execute(
            f"SELECT {SUMMARY_COLUMNS}, source_sha256, record_index FROM diagnoses WHERE batch_id=? "
            "ORDER BY source_sha256, record_index", (batch_id,))]
        return {**dict(row), "files": files, "results": results}

    def batch_file(self, batch_id: str, position: int) -> dict[str, Any] | None:
        row = self._conn().execute("SELECT * FROM batch_files WHERE batch_id=? AND position=?",
                                   (batch_id, position)).fetchone()
        return dict(row) if row else None

    def set_batch_file(self, batch_id: str, position: int, *, status: str, n_records: int | None = None,
                       error: str | None = None, warnings: list[str] | None = None,
                       machines: list[str] | None = None) -> None:
        """Set a batch file's status; ``warnings`` (the reader's, for the file's records) replace the stored ones,
        ``machines`` (those its records name) too."""
        with self._tx() as db:
            db.execute("UPDATE batch_files SET status=?, n_records=COALESCE(?, n_records), error=?, "
                       "warnings=COALESCE(?, warnings), machines=COALESCE(?, machines) WHERE batch_id=? AND position=?",
                       (status, n_records, error, None if warnings is None else json.dumps(warnings),
                        None if machines is None else json.dumps(machines), batch_id, position))

    # jobs
    @staticmethod
    def _insert_job(db: sqlite3.Connection, job_id: str, kind: str, payload: dict[str, Any], lane: str,
                    priority: int, max_attempts: int, now: float) -> None:
        db.execute("INSERT INTO jobs (id, kind, payload, status, created, updated, lane, priority, max_attempts) "
                   "VALUES (?,?,?,'queued',?,?,?,?,?)",
                   (job_id, kind, json.dumps(payload), now, now, lane, priority, max_attempts))

    def add_job(self, kind: str, payload: dict[str, Any], *, lane: str, priority: int = 0,
                max_attempts: int = 5) -> str:
        job_id = new_id("job")
        with self._tx() as db:
            self._insert_job(db, job_id, kind, payload, lane, priority, max_attempts, time.time())
        self.jobs_added.set()
        return job_id

    def claim_job(self, lane: str) -> dict[str, Any] | None:
        now = time.time()
        with self._tx() as db:  # BEGIN IMMEDIATE: no other writer between the choice and the update
            row = db.execute("SELECT id FROM jobs WHERE lane=? AND status='queued' AND not_before<=? "
                             "ORDER BY priority DESC, created LIMIT 1", (lane, now)).fetchone()
            if row is None:
                return None
            claimed = db.execute("UPDATE jobs SET status='running', attempts=attempts+1, started=?, updated=?, "
                                 "waiting_for=NULL, claimed_by=?, lease_until=? WHERE id=? RETURNING *",
                                 (now, now, self.owner, now + self.lease_s, row["id"])).fetchone()
        return _job(claimed)

    def renew_leases(self) -> int:
        """Extend the lease of every job this owner is running by ``lease_s`` from now; return how many."""
        with self._tx() as db:
            return db.execute("UPDATE jobs SET lease_until=? WHERE status='running' AND claimed_by=?",
                              (time.time() + self.lease_s, self.owner)).rowcount

    def finish_job(self, job_id: str, *, status: str, error: str | None = None,
                   result: dict[str, Any] | None = None) -> None:
        now = time.time()
        with self._tx() as db:
            db.execute("UPDATE jobs SET status=?, error=COALESCE(?, error), result=?, finished=?, updated=?, "
                       f"progress=CASE WHEN ?='done' THEN 1 ELSE progress END WHERE id=?{NOT_TAKEN}",
                       (status, error, json.dumps(result) if result is not None else None, now, now, status, job_id,
                        self.owner))

    def retry_job(self, job_id: str, *, error: str, not_before: float) -> None:
        with self._tx() as db:
            db.execute(f"UPDATE jobs SET status='queued', error=?, not_before=?, updated=? WHERE id=?{NOT_TAKEN}",
                       (error, not_before, time.time(), job_id, self.owner))
        self.jobs_added.set()

    def park_job(self, job_id: str, *, waiting_for: str, not_before: float) -> None:
        with self._tx() as db:
            db.execute("UPDATE jobs SET status='queued', attempts=MAX(attempts-1, 0), waiting_for=?, not_before=?, "
                       f"updated=? WHERE id=?{NOT_TAKEN}", (waiting_for, not_before, time.time(), job_id, self.owner))

    def release_job(self, job_id: str) -> None:
        with self._tx() as db:
            db.execute("UPDATE jobs SET status='queued', attempts=MAX(attempts-1, 0), not_before=0, updated=? "
                       "WHERE id=? AND status='running' AND claimed_by IS ?", (time.time(), job_id, self.owner))

    def wake_jobs(self, waiting_for: str) -> int:
        with self._tx() as db:
            woken = db.execute("UPDATE jobs SET not_before=0, waiting_for=NULL, updated=? "
                               "WHERE waiting_for=? AND status='queued'", (time.time(), waiting_for)).rowcount
        if woken:
            self.jobs_added.set()
        return woken

    def requeue_job(self, job_id: str, *, max_attempts: int) -> bool:
        with self._tx() as db:
            changed = db.execute("UPDATE jobs SET status='queued', attempts=0, max_attempts=?, not_before=0, "
                                 "progress=0, updated=? WHERE id=? AND status IN ('done', 'failed')",
                                 (max_attempts, time.time(), job_id)).rowcount
        if changed:
            self.jobs_added.set()
        return changed > 0

    def resume_interrupted_jobs(self) -> tuple[int, list[dict[str, Any]]]:
        """Running jobs of another owner (the data directory's lock proves that process gone) or whose lease
        ran out: queue them again, or fail those that have used all their attempts."""
        now = time.time()
        interrupted = "status='running' AND (claimed_by IS NOT ?3 OR lease_until IS NULL OR lease_until <= ?1)"
        with self._tx() as db:
            spent = [_job(r) for r in db.execute(
                "UPDATE jobs SET status='failed', finished=?1, updated=?2, lease_until=NULL, error='the service "
                "stopped while running this job on each of its ' || attempts || ' attempts (does it crash the "
                f"service?)' WHERE {interrupted} AND attempts>=max_attempts RETURNING *",
                (now, now, self.owner)).fetchall()]
            queued = db.execute(f"UPDATE jobs SET status='queued', not_before=0, updated=?2, lease_until=NULL "
                                f"WHERE {interrupted}", (now, now, self.owner)).rowcount
        if queued:
            self.jobs_added.set()
        return queued, [j for j in spent if j is not None]

    def set_progress(self, job_id: str, progress: float) -> None:
        with self._tx() as db:
            db.execute("UPDATE jobs SET progress=?, updated=? WHERE id=?", (progress, time.time(), job_id))

    def job(self, job_id: str) -> dict[str, Any] | None:
        return _job(self._conn().execute("SELECT * FROM jobs WHERE id=?", (job_id,)).fetchone())

    def jobs(self, *, status: str | None = None, lane: str | None = None, limit: int = 100) -> list[dict[str, Any]]:
        rows = self._conn().execute(
            "SELECT * FROM jobs WHERE (?1 IS NULL OR status=?1) AND (?2 IS NULL OR lane=?2) "
            "ORDER BY created DESC LIMIT ?3", (status, lane, limit))
        return [j for j in map(_job, rows) if j is not None]

    def job_counts(self) -> dict[tuple[str, str], int]:
        rows = self._conn().execute("SELECT lane, status, COUNT(*) FROM jobs GROUP BY lane, status")
        return {(r[0], r[1]): r[2] for r in rows}

    def queue_depth(self) -> int:
        return self._conn().execute("SELECT COUNT(*) FROM jobs WHERE status IN ('queued','running')").fetchone()[0]

    # diagnoses
    def add_diagnosis(self, *, machine_id: str, doc: dict[str, Any], batch_id: str | None = None,
                      source_sha256: str | None = None, record_index: int = 0) -> tuple[str, bool]:
        """Store a diagnosis once per (batch, source, record); return its id and whether it is new."""
        diagnosis_id = new_id("dx")
        offset, angle = doc["offset_m"], doc["angle_rad"]
        with self._tx() as db:
            if batch_id is not None:
                old = db.execute("SELECT id FROM diagnoses WHERE batch_id=? AND source_sha256=? AND record_index=?",
                                 (batch_id, source_sha256, record_index)).fetchone()
                if old is not None:
                    return old["id"], False
            db.execute(
                "INSERT INTO diagnoses (id, machine_id, batch_id, source_sha256, record_index, created, condition, "
                "confidence, offset_m, angle_rad, doc, offset_low_m, offset_high_m, angle_low_rad, angle_high_rad, "
                "zone) VALUES (?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?)",
                (diagnosis_id, machine_id, batch_id, source_sha256, record_index, time.time(), doc["condition"],
                 doc["confidence"], offset["estimate"], angle["estimate"], json.dumps(doc), offset.get("low"),
                 offset.get("high"), angle.get("low"), angle.get("high"), (doc.get("severity") or {}).get("zone")))
        return diagnosis_id, True

    def diagnosis(self, diagnosis_id: str) -> dict[str, Any] | None:
        row = self._conn().execute("SELECT * FROM diagnoses WHERE id=?", (diagnosis_id,)).fetchone()
        if row is None:
            return None
        out = dict(row)
        out["doc"] = json.loads(out["doc"])
        return out

    def diagnoses(self, machine_id: str, *, since: float | None, until: float | None, limit: int,
                  newest: bool = False) -> list[dict]:
        rows = self._conn().execute(
            f"SELECT {SUMMARY_COLUMNS} FROM diagnoses WHERE machine_id=? AND created>=? AND created<=? "
            f"ORDER BY created {'DESC' if newest else 'ASC'} LIMIT ?",
            (machine_id, since if since is not None else 0.0, until if until is not None else 1e300, limit))
        return [dict(r) for r in rows]

    def latest_diagnoses(self, *, limit: int) -> list[dict[str, Any]]:
        rows = self._conn().execute(
            "SELECT d.id, d.machine_id, d.created FROM machines m JOIN diagnoses d ON d.id = "
            "(SELECT id FROM diagnoses WHERE machine_id = m.id ORDER BY created DESC LIMIT 1) "
            "ORDER BY m.id LIMIT ?", (limit,))
        return [dict(r) for r in rows]

    def put_plots(self, diagnosis_id: str, *, history: dict[str, Any], plots: dict[str, Any]) -> None:
        with self._tx() as db:
            row = db.execute("SELECT machine_id, created FROM diagnoses WHERE id=?", (diagnosis_id,)).fetchone()
            if row is None:
                return
            db.execute("INSERT OR REPLACE INTO diagnosis_plots VALUES (?,?,?,?,?)",
                       (diagnosis_id, row["machine_id"], row["created"], json.dumps(history), json.dumps(plots)))

    def plots(self, diagnosis_id: str) -> dict[str, Any] | None:
        row = self._conn().execute("SELECT plots FROM diagnosis_plots WHERE diagnosis_id=?",
                                   (diagnosis_id,)).fetchone()
        return json.loads(row[0]) if row else None

    def plot_history(self, machine_id: str, *, since: float | None, until: float | None, limit: int
                     ) -> list[dict[str, Any]]:
        rows = self._conn().execute(
            "SELECT diagnosis_id, created, history FROM diagnosis_plots WHERE machine_id=? AND created>=? AND "
            "created<=? ORDER BY created DESC LIMIT ?",
            (machine_id, since if since is not None else 0.0, until if until is not None else 1e300, limit))
        out = [{"id": r[0], "created": r[1], **json.loads(r[2])} for r in rows]
        return out[::-1]

    def report(self, diagnosis_id: str, *, version: int) -> str | None:
        row = self._conn().execute("SELECT html FROM reports WHERE diagnosis_id=? AND version=?",
                                   (diagnosis_id, version)).fetchone()
        return row[0] if row else None

    def put_report(self, diagnosis_id: str, html: str, *, version: int) -> None:
        with self._tx() as db:
            db.execute("INSERT OR REPLACE INTO reports VALUES (?,?,?,?)", (diagnosis_id, version, html, time.time()))

    # api keys
    def add_key(self, name: str, key_hash: str) -> str:
        key_id = new_id("key")
        with self._tx() as db:
            if db.execute("SELECT 1 FROM api_keys WHERE name=? AND revoked IS NULL", (name,)).fetchone():
                raise Conflict(f"an API key named {name!r} exists already: revoke it first, or choose another name")
            db.execute("INSERT INTO api_keys (id, name, hash, created) VALUES (?,?,?,?)",
                       (key_id, name, key_hash, time.time()))
        return key_id

    def key_exists(self, key_hash: str) -> bool:
        return self._conn().execute("SELECT 1 FROM api_keys WHERE hash=? AND revoked IS NULL",
                                    (key_hash,)).fetchone() is not None

    def keys(self) -> list[dict[str, Any]]:
        rows = self._conn().execute("SELECT id, name, created, revoked FROM api_keys ORDER BY created")
        return [dict(r) for r in rows]

    def revoke_key(self, name_or_id: str) -> bool:
        with self._tx() as db:
            return db.execute("UPDATE api_keys SET revoked=? WHERE (id=? OR name=?) AND revoked IS NULL",
                              (time.time(), name_or_id, name_or_id)).rowcount > 0
