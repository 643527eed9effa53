"""Settings of the service, from the environment (prefix ``COUPLINGDX_``); handed to routes as a dependency."""

from __future__ import annotations

from pathlib import Path

from pydantic import Field
from pydantic_settings import BaseSettings, SettingsConfigDict

__all__ = ["Settings"]


class Settings(BaseSettings):
    """Everything an operator sets: where data lives, limits, security, the library grid, the executor."""

    model_config = SettingsConfigDict(env_prefix="COUPLINGDX_", extra="forbid")

    data_dir: Path = Path("couplingdx-data")
    """SQLite database, content-addressed uploads and signature libraries live here."""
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
    library_basis_step_rpm: float = Field(10.0, gt=0)
    library_workers: int | None = None
    dask_address: str | None = None
    """Run library builds and diagnoses on this Dask scheduler (tcp://HOST:PORT) instead of local processes;
    its workers must see the data directory at the same path (the libraries are read from it)."""
    log_json: bool = True
