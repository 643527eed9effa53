"""Fixtures of the service tests: an app on a temporary data directory with a small library grid.

Libraries are shared by rig hash in a cache directory, as in production: one cache for the whole test
session (so the small paper library is built once), never the user's own (~/.cache/couplingdx). Tests
of the sharing itself give their own ``cache_dir``.
"""

from __future__ import annotations

import io
import time
import warnings
from pathlib import Path

import numpy as np
import pytest

from diagnostics.mcap import write_mcap
from diagnostics.records import write_record
from service.settings import Settings
from simulator.config import Misalignment, OperatingPoint
from simulator.examples import reference_rig
from simulator.sensors import NoiseSpec, SensorLayout, synthesize_record

warnings.filterwarnings("ignore", message=".*httpx.*", category=DeprecationWarning)

SMALL_GRID = {"library_speed_rpm": "2900:3100:2", "library_offset_mm": "0", "library_angle_mrad": "0",
              "library_unbalance_kgm": "0", "library_basis_step_rpm": 50.0, "library_workers": 1}


_CACHE: dict[str, Path] = {}


@pytest.fixture(scope="session", autouse=True)
def library_cache(tmp_path_factory):
    """The session's library cache (COUPLINGDX_CACHE_DIR for the services the tests start)."""
    _CACHE["dir"] = tmp_path_factory.mktemp("library-cache")
    return _CACHE["dir"]


def cache_dir() -> Path:
    return _CACHE["dir"]


def make_settings(tmp_path, **kw) -> Settings:
    return Settings(**{"data_dir": tmp_path / "data", "dev_mode": True, "log_json": True, "cache_dir": cache_dir(),
                       **SMALL_GRID, **kw})


def wait_ready(client, machine="paper", timeout=120.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        lib = client.get(f"/v1/machines/{machine}/library").json()
        if lib.get("status") == "ready":
            return lib
        time.sleep(0.2)
    raise AssertionError(f"library of {machine} not ready: {lib}")


def record(machine="paper", offset_m=2e-4, angle_rad=4.4e-3, seed=0, duration_s=1.0):
    op = OperatingPoint(speed_hz=50.0, misalignment=Misalignment(offset_m=offset_m, angle_rad=angle_rad))
    rig = reference_rig()
    rec, _ = synthesize_record(rig, op, SensorLayout.full(rig), sample_rate_hz=4000.0, duration_s=duration_s,
                               noise=NoiseSpec(0.2e-6, 1e-6), rng=np.random.default_rng(seed), machine_id=machine)
    return rec


def npz_bytes(rec) -> bytes:
    import tempfile
    from pathlib import Path

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "r.npz"
        write_record(rec, path)
        return path.read_bytes()


def mcap_bytes(*recs) -> bytes:
    buf = io.BytesIO()
    write_mcap(list(recs), buf)
    return buf.getvalue()


@pytest.fixture
def client(tmp_path):
    from fastapi.testclient import TestClient

    from service.app import create_app

    with TestClient(create_app(make_settings(tmp_path))) as c:
        wait_ready(c)
        yield c


@pytest.fixture(scope="module")
def shared_client(tmp_path_factory):
    """One app for a whole module, for tests that do not depend on each other's state (faster)."""
    from fastapi.testclient import TestClient

    from service.app import create_app

    with TestClient(create_app(make_settings(tmp_path_factory.mktemp("shared")))) as c:
        wait_ready(c)
        yield c


@pytest.fixture
def postgres_url():
    """A PostgreSQL URL on an empty schema of its own (skips where no server answers: `tests.service.backends`)."""
    from tests.service.backends import postgres_schema

    with postgres_schema() as url:
        yield url


@pytest.fixture(params=["sqlite", "postgres"])
def open_repo(request, tmp_path):
    """``open_repo(**kw)``: a repository on one store per test, SQLite or PostgreSQL (each test runs on both).
    Every call is another client of the same state, as another process would be (``owner``, ``lease_s``)."""
    from service.storage import SqliteRepository

    opened = []

    def sqlite(**kw):
        opened.append(SqliteRepository(tmp_path / "db.sqlite", **kw))
        return opened[-1]

    if request.param == "sqlite":
        yield sqlite
    else:
        from service.postgres import PostgresRepository
        from tests.service.backends import postgres_schema

        with postgres_schema() as url:
            def postgres(**kw):
                opened.append(PostgresRepository(url, pool_size=4, **kw))
                return opened[-1]

            postgres.url = url  # type: ignore[attr-defined]
            yield postgres
            for repo in opened:
                repo.close()
        return
    for repo in opened:
        repo.close()


@pytest.fixture
def repo(open_repo):
    """A repository, on each backend in turn."""
    return open_repo()
