"""The two repository backends for the tests: SQLite in a temporary directory, and a real PostgreSQL.

PostgreSQL is the server at ``COUPLINGDX_TEST_DATABASE_URL`` (default: 127.0.0.1:5432, trust auth, database
``test``, as the build machines provide); each test gets a schema of its own, created empty and dropped
after it, named in the URL's ``search_path`` (so a `couplingdx serve` child process sees the same schema).
Where no server answers, or psycopg is not installed, the PostgreSQL cases skip and say why.
"""

from __future__ import annotations

import functools
import os
import uuid
from collections.abc import Iterator
from contextlib import contextmanager

import pytest

POSTGRES_URL = os.environ.get("COUPLINGDX_TEST_DATABASE_URL", "postgresql://postgres@127.0.0.1:5432/test")


@functools.cache
def postgres_unavailable() -> str | None:
    """Why the tests cannot use PostgreSQL, or None if they can."""
    try:
        import psycopg
    except ImportError:
        return "psycopg is not installed (pip install -e '.[postgres]')"
    try:
        with psycopg.connect(POSTGRES_URL, connect_timeout=3) as conn:
            conn.execute("SELECT 1")
    except psycopg.Error as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        return (f"no PostgreSQL at {POSTGRES_URL.rsplit('@', 1)[-1]} ({first}); start one (README, 'A fleet') or set "
                "COUPLINGDX_TEST_DATABASE_URL")
    return None


def with_search_path(url: str, schema: str) -> str:
    """``url`` whose connections use ``schema`` (libpq ``options=-csearch_path=...``)."""
    return f"{url}{'&' if '?' in url else '?'}options=-csearch_path%3D{schema}"


@contextmanager
def postgres_schema() -> Iterator[str]:
    """A new empty schema on the test server, dropped afterwards; yield a URL whose connections use it."""
    reason = postgres_unavailable()
    if reason:
        pytest.skip(reason)
    import psycopg

    schema = f"cdx_test_{uuid.uuid4().hex[:12]}"
    with psycopg.connect(POSTGRES_URL, autocommit=True) as conn:
        conn.execute(f"CREATE SCHEMA {schema}")
    try:
        yield with_search_path(POSTGRES_URL, schema)
    finally:
        with psycopg.connect(POSTGRES_URL, autocommit=True) as conn:
            conn.execute(f"DROP SCHEMA {schema} CASCADE")
