"""The service's exceptions: one root, each also the builtin it behaves like; `service.errors` maps them to HTTP."""

from __future__ import annotations

__all__ = [
    "BlobCorrupt",
    "BodyTooLarge",
    "Conflict",
    "DataDirLocked",
    "DatabaseUnavailable",
    "JobFailed",
    "JobStopped",
    "LibraryNotReady",
    "NotFound",
    "RetryJob",
    "ServiceError",
    "UnknownMachine",
    "UploadTooLarge",
]


class ServiceError(Exception):
    """Root of the service's own errors."""


class NotFound(ServiceError, LookupError):
    """A resource that does not exist (404)."""


class UnknownMachine(NotFound):
    """A machine id that is not registered (404)."""


class Conflict(ServiceError, ValueError):
    """A resource that exists already, or a change its state does not allow (409)."""


class BodyTooLarge(ServiceError, ValueError):
    """A request body over the configured limit (413)."""


class UploadTooLarge(BodyTooLarge):
    """An uploaded file over the configured size limit (413)."""


class DataDirLocked(ServiceError, RuntimeError):
    """Another service process holds this data directory."""


class LibraryNotReady(ServiceError, RuntimeError):
    """The machine's signature library is not usable yet (503 with Retry-After; a job waits for it)."""

    def __init__(self, machine_id: str, job_id: str | None, status: str, *, rig_hash: str | None = None,
                 progress: float | None = None) -> None:
        super().__init__(f"the signature library of machine {machine_id!r} is {status}; retry shortly")
        self.machine_id = machine_id
        self.job_id = job_id
        self.status = status
        self.rig_hash = rig_hash
        self.progress = progress


class RetryJob(ServiceError, RuntimeError):
    """The job could not run for a reason outside it (a diagnosis worker process died): try it again later."""


class JobFailed(ServiceError, RuntimeError):
    """The job failed for a reason another attempt would not change: it is not tried again."""


class JobStopped(ServiceError, RuntimeError):
    """The service is stopping: the job goes back to the queue without using up an attempt."""


class BlobCorrupt(JobFailed):
    """A stored blob whose content does not hash to its address: another attempt would read the same bytes."""


class DatabaseUnavailable(ServiceError, ConnectionError):
    """The PostgreSQL database cannot be used: not reachable, refused, or psycopg is not installed."""
