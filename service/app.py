"""create_app(settings) -> FastAPI: routers, error handlers, limits, metrics; no I/O at import.

On start-up the app takes the data directory's lock (a second service on the same directory is refused),
opens the database, registers the bundled ``paper`` machine, and starts the job runner, which first
re-queues whatever a killed process left running.
"""

from __future__ import annotations

import json
import logging
import os
import time
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from typing import Any

from fastapi import FastAPI
from starlette.types import ASGIApp, Message, Receive, Scope, Send
from threadpoolctl import threadpool_limits

from service.engine import Engine
from service.errors import BodyTooLarge, install_error_handlers
from service.jobs import JobRunner
from service.metrics import Metrics
from service.routes import batches, diagnoses, health, machines
from service.settings import Settings
from service.storage import BlobStore, Repository, lock_data_dir
from simulator.sweep import code_version

__all__ = ["create_app"]

log = logging.getLogger("couplingdx.service")


class _JsonFormatter(logging.Formatter):
    """One JSON object per log line: time, level, logger, message and any ``extra`` fields."""

    _skip = set(logging.LogRecord("", 0, "", 0, "", (), None).__dict__) | {"message", "asctime"}

    def format(self, record: logging.LogRecord) -> str:
        doc: dict[str, Any] = {"t": round(record.created, 3), "level": record.levelname, "logger": record.name,
                               "msg": record.getMessage()}
        doc.update({k: v for k, v in record.__dict__.items() if k not in self._skip})
        if record.exc_info:
            doc["exc"] = self.formatException(record.exc_info).splitlines()[-1]
        return json.dumps(doc, default=str)


def _configure_logging(json_logs: bool) -> None:
    root = logging.getLogger("couplingdx")
    if not root.handlers:
        handler = logging.StreamHandler()
        handler.setFormatter(_JsonFormatter() if json_logs else logging.Formatter("%(levelname)s %(message)s"))
        root.addHandler(handler)
        root.setLevel(logging.INFO)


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
                                        f"{self.max_bytes}")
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
    body = json.dumps({"detail": detail}).encode()
    await send({"type": "http.response.start", "status": status,
                "headers": [(b"content-type", b"application/json"), (b"content-length", str(len(body)).encode())]})
    await send({"type": "http.response.body", "body": body})


def create_app(settings: Settings | None = None) -> FastAPI:
    """Build the service; nothing touches the disk until the app starts."""
    settings = settings or Settings()
    metrics = Metrics()

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        _configure_logging(settings.log_json)
        settings.data_dir.mkdir(parents=True, exist_ok=True)
        lock = lock_data_dir(settings.data_dir)
        repo = Repository(settings.data_dir / "couplingdx.sqlite")
        blobs = BlobStore(settings.data_dir / "blobs")
        swept = blobs.sweep_partial()  # uploads a killed process left half-written (their requests failed)
        engine = Engine(settings, repo, blobs, metrics)
        engine.ensure_default_machine()
        blas = threadpool_limits(limits=1, user_api="blas")  # small matrices: threads only contend
        engine.executor.submit(int).result(timeout=120)  # start the diagnosis workers before the first request
        runner = JobRunner(engine, workers=settings.job_workers)
        runner.start()
        app.state.settings, app.state.engine, app.state.runner = settings, engine, runner
        log.info("service started", extra={"data_dir": str(settings.data_dir), "dev_mode": settings.dev_mode,
                                           "version": code_version(), "partial_uploads_removed": swept})
        try:
            yield
        finally:
            runner.stop()
            engine.close()
            blas.restore_original_limits()
            os.close(lock)
            log.info("service stopped")

    app = FastAPI(title="couplingdx", version=code_version(), lifespan=lifespan,
                  description="Gear-coupling misalignment diagnostics for multi-rotor trains.")
    app.state.metrics = metrics
    install_error_handlers(app)
    for router in (health.router, machines.router, diagnoses.router, batches.router):
        app.include_router(router)

    app.add_middleware(_Timing, metrics=metrics)  # type: ignore[arg-type]
    app.add_middleware(_Limits, max_bytes=settings.max_upload_bytes)  # type: ignore[arg-type]
    return app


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
