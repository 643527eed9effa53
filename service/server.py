"""Run the service (``couplingdx serve``): fail fast when it cannot start, then uvicorn with JSON logs.

Before anything is imported, opened or queued, the data directory's lock is taken (not with a PostgreSQL
``database_url``: then several instances share the state, and the database is asked to answer instead) and the
listening socket bound: a second service on the same data directory, a port in use, or a database that does
not answer, ends the command within seconds, with one line and exit code 3, and nothing changed on disk. Only
then is the app built and handed the lock and the socket.
"""

from __future__ import annotations

import json
import logging
import os
import socket
import sys
import time
from typing import Any

from service.exceptions import DataDirLocked
from service.settings import Settings

__all__ = ["EXIT_CANNOT_START", "bind_socket", "serve"]

EXIT_CANNOT_START = 3
log = logging.getLogger("couplingdx.service")


def bind_socket(host: str, port: int) -> socket.socket:
    """A listening TCP socket on ``host:port`` (IPv4 or IPv6, as the host resolves); OSError if it cannot be."""
    family, kind, proto, _, address = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM,
                                                         flags=socket.AI_PASSIVE)[0]
    sock = socket.socket(family, kind, proto)
    try:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # a restart need not wait out TIME_WAIT
        if family == socket.AF_INET6:
            sock.setsockopt(socket.IPPROTO_IPV6, socket.IPV6_V6ONLY, 0)
        sock.bind(address)
        sock.listen(2048)
        sock.set_inheritable(True)
    except BaseException:
        sock.close()
        raise
    return sock


def _fatal(settings: Settings, message: str, **extra: Any) -> int:
    if settings.log_json:
        print(json.dumps({"t": round(time.time(), 3), "level": "CRITICAL", "logger": "couplingdx.service",
                          "msg": f"cannot start: {message}", "exit_code": EXIT_CANNOT_START, **extra}),
              file=sys.stderr, flush=True)
    else:
        print(f"couplingdx: cannot start: {message}", file=sys.stderr, flush=True)
    return EXIT_CANNOT_START


def serve(settings: Settings, *, http: str = "auto") -> int:
    """Serve until stopped (SIGINT, SIGTERM); return the exit code: 0, or 3 if the service could not start."""
    from service.storage import lock_data_dir

    if settings.database_url:
        from service.postgres import database_problem

        problem = database_problem(settings.database_url)
        if problem:
            return _fatal(settings, problem, database=settings.database_url.rsplit("@", 1)[-1])
    try:
        lock = None if settings.database_url else lock_data_dir(settings.data_dir)  # PostgreSQL: instances share
    except DataDirLocked as exc:
        return _fatal(settings, str(exc), data_dir=str(settings.data_dir))
    except OSError as exc:
        return _fatal(settings, f"cannot use data directory {str(settings.data_dir)!r}: {exc.strerror}")
    try:
        try:
            sock = bind_socket(settings.host, settings.port)
        except OSError as exc:
            reason = "the port is in use" if exc.errno == 98 else (exc.strerror or str(exc))
            return _fatal(settings, f"cannot listen on {settings.host}:{settings.port}: {reason}",
                          host=settings.host, port=settings.port)
        return _run(settings, lock, sock, http)
    finally:
        if lock is not None:
            os.close(lock)


def _run(settings: Settings, lock: int | None, sock: socket.socket, http: str) -> int:
    import uvicorn

    from service.app import create_app
    from service.logs import configure_logging, uvicorn_log_config

    configure_logging(settings.log_json)
    config = uvicorn.Config(create_app(settings, data_dir_lock=lock), http=http, log_config=uvicorn_log_config(),
                            log_level="info", access_log=False, timeout_graceful_shutdown=30)
    server = uvicorn.Server(config)
    host = f"[{settings.host}]" if ":" in settings.host else settings.host
    log.info("serving", extra={"url": f"http://{host}:{settings.port}", "docs": "/docs",
                               "data_dir": str(settings.data_dir), "dev_mode": settings.dev_mode})
    try:
        server.run(sockets=[sock])
    finally:
        sock.close()
    return 0 if server.started else EXIT_CANNOT_START
