"""API keys of a data directory, for the command line (``couplingdx keys create|list|revoke``).

The data directory is the one ``couplingdx serve`` would use with the same flag and environment
(``--data-dir``, else ``COUPLINGDX_DATA_DIR``, else ``./couplingdx-data``), and every command says which
it used, so a key is never stored where the service does not look. A key is shown once; only its sha256
is stored. Revoking takes effect at the service's next request (keys are looked up per request).
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from datetime import UTC, datetime

from service.exceptions import NotFound, ServiceError
from service.repository import Repository
from service.security import create_key, hash_key
from service.settings import Settings
from service.storage import open_repository

__all__ = ["KeyNameError", "create", "describe_data_dir", "list_keys", "revoke"]

MAX_NAME = 100


class KeyNameError(ServiceError, ValueError):
    """A key name that is empty, too long or not printable."""


@contextmanager
def _repo(settings: Settings) -> Iterator[Repository]:
    repo = open_repository(settings.data_dir, database_url=settings.database_url)
    try:
        yield repo
    finally:
        repo.close()


def _has_state(settings: Settings) -> bool:
    return settings.database_url is not None or (settings.data_dir / "couplingdx.sqlite").exists()


def describe_data_dir(settings: Settings) -> str:
    """Where the keys go, and whether a service has used that directory yet."""
    if settings.database_url:
        return f"database {settings.database_url.rsplit('@', 1)[-1]!r}"  # never the password
    path = settings.data_dir.resolve()
    used = (path / "couplingdx.sqlite").exists()
    return f"data directory {str(path)!r}" + ("" if used else " (new: no service has used it yet)")


def create(settings: Settings, name: str) -> tuple[str, str]:
    """A new key named ``name``: (the key, shown once; its id). Names are unique among active keys
    (`service.exceptions.Conflict` otherwise)."""
    name = name.strip()
    if not name:
        raise KeyNameError("--name must not be empty: name the key after who uses it (e.g. grafana, scada-1)")
    if len(name) > MAX_NAME or not name.isprintable():
        raise KeyNameError(f"--name={name[:40]!r} must be printable and at most {MAX_NAME} characters")
    if not settings.database_url:
        settings.data_dir.mkdir(parents=True, exist_ok=True)
    key = create_key()
    with _repo(settings) as repo:
        key_id = repo.add_key(name, hash_key(key))
    return key, key_id


def list_keys(settings: Settings) -> list[dict[str, str]]:
    """The keys of the data directory (never the keys themselves): id, name, created, revoked (UTC, ISO 8601)."""
    if not _has_state(settings):
        return []

    def when(t: float | None) -> str:
        return "" if t is None else datetime.fromtimestamp(t, UTC).isoformat(timespec="seconds")

    with _repo(settings) as repo:
        return [{"id": k["id"], "name": k["name"], "created": when(k["created"]), "revoked": when(k["revoked"])}
                for k in repo.keys()]


def revoke(settings: Settings, name_or_id: str) -> None:
    """Revoke the active key with this name or id; `NotFound` if there is none."""
    if not _has_state(settings):
        revoked = False
    else:
        with _repo(settings) as repo:
            revoked = repo.revoke_key(name_or_id)
    if not revoked:
        raise NotFound(f"no active API key is named {name_or_id!r} (or has that id) in "
                       f"{describe_data_dir(settings)}")

