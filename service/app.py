"""create_app(settings) -> FastAPI: routers, error handlers, limits, metrics, offline docs; no I/O at import.

On start-up the app takes the data directory's lock (a second service on the same directory is refused;
`service.server` takes it before anything else, so that fails at once; with ``database_url`` set the state
is PostgreSQL's, several instances share it, and no lock is taken), opens the database, registers
the default machine, makes every machine's library usable (verified from the shared cache, or queued to
build), and starts the job runner, which first re-queues whatever a killed process left running. The API
documentation (Swagger UI at ``/docs``, ReDoc at ``/redoc``) is served from the package: it works in a
plant network without internet.
"""

from __future__ import annotations

import logging
import os
import time
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager

from fastapi import FastAPI
from fastapi_offline import FastAPIOffline
from starlette.types import ASGIApp, Message, Receive, Scope, Send
from threadpoolctl import threadpool_limits

from service.blobs import open_blob_store
from service.engine import Engine
from service.errors import install_error_handlers, json_body
from service.exceptions import BodyTooLarge
from service.jobs import JobRunner
from service.logs import configure_logging
from service.metrics import Metrics
from service.routes import batches, diagnoses, health, jobs, machines
from service.settings import Settings
from service.storage import lock_data_dir, open_repository
from simulator.sweep import code_version

__all__ = ["create_app"]

log = logging.getLogger("couplingdx.service")

PARTIAL_UPLOAD_AGE_S = 24 * 3600.0
"""With several instances on one blob store, a partial upload this old (s) is a dead process's, not a live request's."""

TAGS = [
    {"name": "machines", "description": "Machines and their rig model; a machine's signature library and diagnoses."},
    {"name": "diagnoses", "description": "Stored diagnoses (`couplingdx.diagnosis/1`) and their HTML reports."},
    {"name": "batches", "description": "Many recordings at once, as jobs."},
    {"name": "jobs", "description": "Library builds and batch files: status, attempts, reasons; retry."},
    {"name": "health", "description": "Liveness, readiness and Prometheus metrics (no API key)."},
]


class _Limits:
    """Refuse bodies over ``max_bytes`` (413), whether or not they declare a Content-Length."""

    def __init__(self, app: ASGIApp, max_bytes: int) -> None:
        self.app, self.max_bytes = app, max_bytes

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        declared = dict(scope.get("headers", [])).get(b"content-length")
        if declared is not None and declared.isdigit() and int(declared) > self.max_bytes:
            await _send_json(send, 413, f"request body of {int(declared)} bytes is over the limit of "
                                        f"{self.max_bytes} bytes")
            return
        seen = 0

        async def limited() -> Message:
            nonlocal seen
            message = await receive()
            if message["type"] == "http.request":
                seen += len(message.get("body", b""))
                if seen > self.max_bytes:
                    raise BodyTooLarge(f"request body over the limit of {self.max_bytes} bytes")
            return message

        await self.app(scope, limited, send)


async def _send_json(send: Send, status: int, detail: str) -> None:
    body = json_body(detail)
    await send({"type": "http.response.start", "status": status,
                "headers": [(b"content-type", b"application/json"), (b"content-length", str(len(body)).encode())]})
    await send({"type": "http.response.body", "body": body})


def create_app(settings: Settings | None = None, *, data_dir_lock: int | None = None) -> FastAPI:
    """Build the service; nothing touches the disk until the app starts. ``data_dir_lock``: the data
    directory's lock, already taken (by `service.server`); the app takes it itself otherwise."""
    settings = settings or Settings()
    metrics = Metrics()

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        configure_logging(settings.log_json)
        started = time.perf_counter()
        shared = settings.database_url is not None  # several instances may share the state: no lock of one's own
        lock = data_dir_lock if data_dir_lock is not None or shared else lock_data_dir(settings.data_dir)
        repo = open_repository(settings.data_dir, database_url=settings.database_url, lease_s=settings.job_lease_s,
                               pool_size=settings.database_pool_size)
        blobs = open_blob_store(settings)
        # uploads a killed process left half-written (their requests failed); with other instances writing to
        # the same store, only those too old to belong to a request still running
        swept = blobs.sweep_partial(min_age_s=PARTIAL_UPLOAD_AGE_S if shared else 0.0)
        engine = Engine(settings, repo, blobs, metrics)
        metrics.watch_machines(repo, max_machines=settings.metrics_max_machines)
        blas = threadpool_limits(limits=1, user_api="blas")  # small matrices: threads only contend
        runner = JobRunner(engine, workers=settings.job_workers)
        try:
            engine.ensure_default_machine()
            engine.ensure_libraries()
            engine.executor.submit(int).result(timeout=120)  # start the diagnosis workers before the first request
            runner.start()
            app.state.settings, app.state.engine, app.state.runner = settings, engine, runner
            log.info("service started", extra={"data_dir": str(settings.data_dir), "dev_mode": settings.dev_mode,
                                               "version": code_version(), "partial_uploads_removed": swept,
                                               "library_dir": str(engine.libraries.directory),
                                               "seconds": round(time.perf_counter() - started, 2)})
            yield
        finally:
            runner.stop()
            engine.close()
            blas.restore_original_limits()
            repo.close()
            if data_dir_lock is None and lock is not None:
                os.close(lock)
            log.info("service stopped")

    app = FastAPIOffline(title="couplingdx", version=code_version(), lifespan=lifespan, openapi_tags=TAGS,
                         description=DESCRIPTION, favicon_url=None)
    app.state.metrics = metrics
    install_error_handlers(app)
    for router in (health.router, machines.router, diagnoses.router, batches.router, jobs.router):
        app.include_router(router)

    app.add_middleware(_Timing, metrics=metrics)  # type: ignore[arg-type]
    app.add_middleware(_Limits, max_bytes=settings.max_upload_bytes)  # type: ignore[arg-type]
    return app


DESCRIPTION = """Gear-coupling misalignment diagnostics for multi-rotor trains.

Every `/v1` route needs an API key (`X-API-Key: ...` or `Authorization: Bearer ...`; create one with
`couplingdx keys create --name NAME`), except from loopback in development mode. Errors are JSON
`{"detail": "..."}` with a 4xx status and the reason; 503 (with `Retry-After`) while a signature library
is being built.
"""


class _Timing:
    """Request latency into the metrics and one structured log line per request (a pure ASGI middleware)."""

    def __init__(self, app: ASGIApp, metrics: Metrics) -> None:
        self.app, self.metrics = app, metrics

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        started = time.perf_counter()
        status = [500]

        async def capture(message: Message) -> None:
            if message["type"] == "http.response.start":
                status[0] = message["status"]
            await send(message)

        try:
            await self.app(scope, receive, capture)
        finally:
            path = getattr(scope.get("route"), "path", "unmatched")
            elapsed = time.perf_counter() - started
            self.metrics.latency.labels(method=scope["method"], route=path, status=str(status[0])).observe(elapsed)
            if path not in ("/metrics", "/healthz"):
                log.info("request", extra={"method": scope["method"], "route": path, "status": status[0],
                                           "ms": round(elapsed * 1e3, 1)})
