"""``sdm serve``: the embedded Redis (unless a URL is given), then uvicorn with N workers."""

from __future__ import annotations

import ipaddress
import os
import shutil
import signal
import socket
import sys
from pathlib import Path

import uvicorn

from app.lifecycle import PARENT_PID, DataDirLock
from app.settings import Settings


def is_loopback(host: str) -> bool:
    """Whether ``host`` (a name or an address) resolves only to loopback addresses."""
    try:
        addresses = {info[4][0] for info in socket.getaddrinfo(host, None)}
    except socket.gaierror:
        return False
    return all(
        ipaddress.ip_address(str(address).split("%")[0]).is_loopback for address in addresses
    )


def serve(
    host: str,
    port: int,
    workers: int,
    data_dir: Path,
    redis_url: str | None,
    access_log: bool = False,
) -> None:
    """Run the service until interrupted. Raises ``ValueError`` for a setting it refuses, and
    :class:`app.lifecycle.DataDirInUseError` if another service runs on ``data_dir``."""
    os.environ["SDM_DATA_DIR"] = str(data_dir)
    os.environ["SDM_BIND_HOST"] = host
    if redis_url is not None:
        os.environ["SDM_REDIS_URL"] = redis_url
    settings = Settings()
    settings.keys  # noqa: B018 - a malformed SDM_API_KEYS fails here, before anything starts
    if not settings.keys and not is_loopback(host):
        raise ValueError(
            f"refusing to listen on {host} without API keys: set SDM_API_KEYS "
            '("admin:<key>,client:<key>") or bind to 127.0.0.1'
        )
    if workers < 1:
        raise ValueError(f"--workers must be at least 1, got {workers}")
    lock = DataDirLock(settings.data_dir)
    # uvicorn re-raises the SIGTERM it stopped on once it has shut down; exiting through
    # SystemExit instead lets the embedded Redis below save and stop.
    signal.signal(signal.SIGTERM, lambda signum, frame: sys.exit(0))
    embedded = None
    try:
        if settings.redis_url is None:  # one server for every worker process
            from app.store.embedded import EmbeddedRedis  # not imported by the workers

            embedded = EmbeddedRedis(settings.data_dir)
            os.environ["SDM_REDIS_URL"] = embedded.url
        if workers > 1:  # /metrics adds up the workers' counters
            metrics_dir = settings.data_dir / "prometheus"
            shutil.rmtree(metrics_dir, ignore_errors=True)
            metrics_dir.mkdir(parents=True)
            os.environ["PROMETHEUS_MULTIPROC_DIR"] = str(metrics_dir)
            os.environ[PARENT_PID] = str(os.getpid())  # workers die with this process
        # Workers begin by importing this process's __main__ (multiprocessing's spawn): the
        # `sdm` command line, which imports a command's modules only when it runs, so a worker
        # answers uvicorn's health check at once.
        uvicorn.run(
            "app.main:create_app",
            factory=True,
            host=host,
            port=port,
            workers=workers,
            access_log=access_log,
            log_level="info",
            timeout_keep_alive=settings.keep_alive_seconds,
            timeout_worker_healthcheck=settings.worker_healthcheck_seconds,
        )
    finally:
        if embedded is not None:
            embedded.shutdown()
        lock.release()
