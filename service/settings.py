"""Settings of the service, from the environment (prefix ``COUPLINGDX_``); handed to routes as a dependency."""

from __future__ import annotations

from pathlib import Path

from pydantic import Field, field_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

__all__ = ["Settings"]


class Settings(BaseSettings):
    """Everything an operator sets: where data lives, limits, security, the library grid, the executor."""

    model_config = SettingsConfigDict(env_prefix="COUPLINGDX_", extra="forbid")

    data_dir: Path = Path("couplingdx-data")
    """SQLite database, content-addressed uploads and signature libraries live here."""
    database_url: str | None = None
    """``postgresql://USER@HOST:PORT/DB``: keep the state in PostgreSQL (`service.postgres`) instead of the data
    directory's SQLite file, so that several instances, on one host or many, share one queue. Needs the
    ``postgres`` extra. Unset (the default): SQLite, one instance per data directory."""
    database_pool_size: int = Field(10, ge=2, le=200)
    """Most connections one instance opens to PostgreSQL (its job threads, heartbeat and request threads share
    them)."""
    blob_url: str | None = None
    """``s3://BUCKET/PREFIX``: keep uploads in this S3-compatible bucket (`service.s3blobs`, the ``s3`` extra;
    credentials the usual way: ``AWS_ACCESS_KEY_ID``, ``AWS_SECRET_ACCESS_KEY``, ...), cached in the data directory,
    so every instance of a fleet reads every upload. Unset: the data directory's ``blobs/``."""
    s3_endpoint_url: str | None = None
    """The S3 API's address when it is not AWS's (MinIO, Ceph, ...), e.g. ``http://minio:9000``."""
    job_lease_s: float = Field(30.0, gt=0)
    """A claimed job belongs to its instance this long, renewed every third of it while the job runs; a job whose
    lease ran out (its instance died or lost the database) goes back to the queue for another instance."""
    host: str = "127.0.0.1"
    port: int = Field(8000, ge=1, le=65535)
    dev_mode: bool = False
    """Development mode: requests from loopback need no API key. Everything else always does."""
    max_upload_bytes: int = Field(1 << 30, ge=1)
    """Largest request body accepted (413 beyond)."""
    sync_max_bytes: int = Field(16 << 20, ge=1)
    """Diagnosis requests larger than this become jobs (202) instead of being answered at once."""
    max_record_samples: int = Field(20_000_000, ge=1)
    """Largest record (channels x samples) the service diagnoses."""
    max_record_channels: int = Field(256, ge=1)
    """Most channels in one record (a record of a million one-sample channels is refused, not ground through)."""
    job_workers: int = Field(2, ge=1, le=16)
    """Threads that run jobs; each batch file is read and diagnosed whole in one diagnosis process (or Dask
    worker), so two threads keep two cores busy."""
    library_speed_rpm: str = "2400:3600:7"
    library_offset_mm: str = "0:0.5:11"
    library_angle_mrad: str = "0:8.8:9"
    library_unbalance_kgm: str = "0:0.001:2"
    library_basis_step_rpm: float = Field(50.0, gt=0)
    library_workers: int | None = None
    dask_address: str | None = None
    """Run library builds and diagnoses on this Dask scheduler (tcp://HOST:PORT) instead of local processes;
    its workers must see the data directory at the same path (the libraries are read from it)."""
    log_json: bool = True
    """One JSON object per log line (the default); false gives plain lines for a terminal."""
    cache_dir: Path | None = None
    """Where signature libraries are kept, shared by rig hash with every data directory and with the command
    line's cache (`couplingdx library default`): default ``$COUPLINGDX_CACHE_DIR``, else
    ``$XDG_CACHE_HOME/couplingdx``, else ``~/.cache/couplingdx``. A file found there is verified before use."""
    default_machine: str | None = "paper"
    """The machine registered at first start with the bundled paper rig; ``/readyz`` is 503 until its library
    is usable. Empty: none (readiness then needs only the database and the job runner)."""
    job_max_attempts: int = Field(5, ge=1, le=100)
    """Attempts of a job whose failure may be transient (a worker process died, the disk was full)."""
    job_retry_base_s: float = Field(2.0, gt=0)
    """Back-off before the second attempt; it doubles for each further one, up to ``job_retry_max_s``."""
    job_retry_max_s: float = Field(300.0, gt=0)
    library_wait_s: float = Field(60.0, gt=0)
    """A job waiting for a library build is woken when the build ends, and looks again after this at the latest."""
    failed_upload_retention_s: float = Field(7 * 86400.0, ge=0)
    """Uploads none of whose files could be diagnosed are deleted this long after they arrived (7 days)."""
    janitor_interval_s: float = Field(3600.0, gt=0)
    """How often expired failed uploads are looked for (and once at start-up)."""
    metrics_max_machines: int = Field(500, ge=0)
    """Most machines with per-machine gauges in /metrics (bounded label cardinality; the rest are counted)."""

    @field_validator("blob_url")
    @classmethod
    def _s3_only(cls, url: str | None) -> str | None:
        if not url:
            return None
        if not url.startswith("s3://") or len(url) <= len("s3://") or url[5] == "/":
            raise ValueError(f"blob_url={url!r} must be s3://BUCKET or s3://BUCKET/PREFIX (unset: the data "
                             "directory's blobs/)")
        return url

    @field_validator("database_url")
    @classmethod
    def _postgres_only(cls, url: str | None) -> str | None:
        if not url:
            return None
        if not url.startswith(("postgresql://", "postgres://")):
            raise ValueError(f"database_url={url.split('@')[-1]!r} must be a postgresql:// URL (unset: SQLite in "
                             "the data directory)")
        return url
