"""The repository interface: everything the service keeps in its database, whatever the backend.

`service.storage.SqliteRepository` implements it on SQLite (WAL), one instance per data directory;
`service.postgres.PostgresRepository` on PostgreSQL, for several instances on one database
(`service.storage.open_repository` chooses by the ``database_url`` setting). Rows are plain dicts of JSON-able
values. The one piece of policy a backend owns is **claiming a job** (`Repository.claim_job`), and it lives in
that one method:

- a job is claimable when its status is ``queued`` and its ``not_before`` time has passed;
- within its lane, the highest ``priority`` goes first, then the oldest (``created``);
- claiming sets ``running``, counts an attempt and the start time, atomically: two runners (threads,
  processes or hosts) never claim the same job. SQLite gets that from ``BEGIN IMMEDIATE``; PostgreSQL
  (`service.postgres`) from ``SELECT ... FOR UPDATE SKIP LOCKED`` in the same method;
- a claim is a lease: the job names its claimer (``claimed_by``, the repository's ``owner``) and is its
  until ``lease_until``, which the runner's heartbeat pushes on (`Repository.renew_leases`) while the job
  runs. A job whose lease ran out has lost its claimer: `Repository.resume_interrupted_jobs` queues it again.
  On SQLite the data directory's lock also proves every other claimer gone, so their jobs are queued again at
  once; on PostgreSQL other instances are alive and only expired leases count.
- ending, retrying, parking or releasing a job (`Repository.finish_job`, ...) is the claimer's: it changes
  nothing once the job has ended or another owner has claimed it (the first owner's lease ran out while it
  still worked: what it stored stays, results being idempotent, but the job is the new owner's).

Lanes keep kinds of work apart: library builds have a lane of their own, so they never wait behind batch
files, and batch files never wait behind a build.
"""

from __future__ import annotations

import threading
from typing import Any, Protocol

__all__ = ["Repository"]


class Repository(Protocol):
    """What the engine, the job runner and the routes need from a database."""

    jobs_added: threading.Event
    """Set whenever this process makes a job claimable, so idle runners start at once rather than at their
    next poll (jobs other instances add are found by polling)."""
    owner: str
    """Who this repository claims jobs as (host, process id, a nonce)."""
    lease_s: float
    """How long a claim lasts without renewal (s)."""

    def ping(self) -> bool: ...
    def close(self) -> None: ...

    # machines
    def create_machine(self, machine_id: str, name: str, rig_toml: str, rig_hash: str) -> dict[str, Any]:
        """Insert a machine; `service.exceptions.Conflict` if the id exists."""
        ...

    def upsert_machine(self, machine_id: str, name: str, rig_toml: str, rig_hash: str
                       ) -> tuple[dict[str, Any], bool]:
        """Insert or update; return the row and whether the rig changed."""
        ...

    def rename_machine(self, machine_id: str, name: str) -> dict[str, Any] | None: ...
    def set_machine_metadata(self, machine_id: str, metadata: dict[str, Any] | None) -> dict[str, Any] | None:
        """Store a machine's metadata (`MachineContext.to_mapping`: speed range, keyphasor, rotation, points,
        clearances) as JSON in its row's ``metadata`` (text, or None); return the row (None if no machine)."""
        ...

    def machine(self, machine_id: str) -> dict[str, Any] | None:
        """The machine's row: id, name, rig_toml, rig_hash, created, updated, metadata (JSON text or None)."""
        ...
    def machines(self) -> list[dict[str, Any]]: ...
    def delete_machine(self, machine_id: str) -> bool: ...

    # libraries (one row per rig hash)
    def library(self, rig_hash: str) -> dict[str, Any] | None: ...
    def libraries(self) -> list[dict[str, Any]]: ...
    def set_library(self, rig_hash: str, *, status: str, path: str | None = None, job_id: str | None = None,
                    error: str | None = None) -> None: ...

    # uploads and batches
    def add_upload(self, sha256: str, size: int) -> None: ...
    def mark_upload_processed(self, sha256: str) -> None: ...
    def expired_failed_uploads(self, cutoff: float) -> list[str]:
        """Uploads received before ``cutoff`` (unix s) whose every file failed, none still queued or running."""
        ...

    def delete_upload(self, sha256: str) -> None: ...
    def create_batch(self, batch_id: str, machine_id: str | None, files: list[tuple[str, str, int]],
                     job_kind: str, *, priority: int = 0, max_attempts: int = 5) -> list[str]:
        """Record a batch and one queued job per file (lane ``batch``), atomically; return the job ids."""
        ...

    def batch(self, batch_id: str) -> dict[str, Any] | None: ...
    def batch_file(self, batch_id: str, position: int) -> dict[str, Any] | None: ...
    def set_batch_file(self, batch_id: str, position: int, *, status: str, n_records: int | None = None,
                       error: str | None = None, warnings: list[str] | None = None,
                       machines: list[str] | None = None) -> None: ...

    # jobs
    def add_job(self, kind: str, payload: dict[str, Any], *, lane: str, priority: int = 0,
                max_attempts: int = 5) -> str: ...
    def claim_job(self, lane: str) -> dict[str, Any] | None:
        """Take the next claimable job of ``lane`` (see the module docstring), or None."""
        ...

    def renew_leases(self) -> int:
        """Push on, to ``lease_s`` from now, the lease of every job this owner is running; return how many."""
        ...

    def finish_job(self, job_id: str, *, status: str, error: str | None = None,
                   result: dict[str, Any] | None = None) -> None:
        """End a job: ``done`` (keeping the last failed attempt's reason, if any) or ``failed`` with its reason."""
        ...

    def retry_job(self, job_id: str, *, error: str, not_before: float) -> None:
        """Queue a failed attempt again, not before ``not_before`` (unix s), keeping its reason."""
        ...

    def park_job(self, job_id: str, *, waiting_for: str, not_before: float) -> None:
        """Queue a job that waits for something (a library build); the attempt is not counted."""
        ...

    def release_job(self, job_id: str) -> None:
        """Queue a running job again at once without counting the attempt (the service is stopping)."""
        ...

    def wake_jobs(self, waiting_for: str) -> int:
        """Make the jobs parked on ``waiting_for`` claimable now; return how many."""
        ...

    def requeue_job(self, job_id: str, *, max_attempts: int) -> bool:
        """Queue a finished job again from scratch (a manual retry); False if it is queued or running."""
        ...

    def resume_interrupted_jobs(self) -> tuple[int, list[dict[str, Any]]]:
        """Jobs left ``running`` by a process that died (their lease ran out; on SQLite, any other owner's):
        queue them again, or fail those that have used all their attempts; return how many were queued and
        the jobs failed."""
        ...

    def set_progress(self, job_id: str, progress: float) -> None: ...
    def job(self, job_id: str) -> dict[str, Any] | None: ...
    def jobs(self, *, status: str | None = None, lane: str | None = None, limit: int = 100) -> list[dict[str, Any]]: ...
    def job_counts(self) -> dict[tuple[str, str], int]:
        """Number of jobs per (lane, status)."""
        ...

    def queue_depth(self) -> int: ...

    # diagnoses and their reports
    def add_diagnosis(self, *, machine_id: str, doc: dict[str, Any], batch_id: str | None = None,
                      source_sha256: str | None = None, record_index: int = 0) -> tuple[str, bool]: ...
    def diagnosis(self, diagnosis_id: str) -> dict[str, Any] | None: ...
    def diagnoses(self, machine_id: str, *, since: float | None, until: float | None, limit: int,
                  newest: bool = False) -> list[dict]:
        """A machine's diagnoses in [since, until] (unix s): the oldest ``limit`` first, or the newest, newest first."""
        ...
    def latest_diagnoses(self, *, limit: int) -> list[dict[str, Any]]:
        """Per machine, its latest diagnosis (id, machine_id, created), at most ``limit`` machines."""
        ...

    def put_plots(self, diagnosis_id: str, *, history: dict[str, Any], plots: dict[str, Any]) -> None:
        """Keep a stored diagnosis' plot data (`diagnostics.plots.plot_data`) and its point of the machine's
        history (`diagnostics.plots.history_point`), keyed by the diagnosis and filed under its machine and
        creation time; a second call replaces them; nothing for an unknown diagnosis."""
        ...

    def plots(self, diagnosis_id: str) -> dict[str, Any] | None:
        """The diagnosis' plot data, or None."""
        ...

    def plot_history(self, machine_id: str, *, since: float | None, until: float | None, limit: int
                     ) -> list[dict[str, Any]]:
        """The history points of a machine's diagnoses in [since, until] (unix s), the newest ``limit`` of
        them, oldest first: each ``{"id", "created", **history}``."""
        ...

    def report(self, diagnosis_id: str, *, version: int) -> str | None: ...
    def put_report(self, diagnosis_id: str, html: str, *, version: int) -> None: ...

    # api keys
    def add_key(self, name: str, key_hash: str) -> str: ...
    def key_exists(self, key_hash: str) -> bool: ...
    def keys(self) -> list[dict[str, Any]]: ...
    def revoke_key(self, name_or_id: str) -> bool: ...
