"""The processes of a load test and the CPU time each one uses.

The service is ``sdm serve`` in its own session (stopped by its process group); its embedded
Redis daemonizes, so it is found by its working directory (the data directory), not as a child.
CPU time comes from ``/proc/<pid>/stat`` (user + system, and for processes gone since, what their
parent reaped), or, for a Redis given by URL, from its own ``INFO cpu``.
"""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Mapping
from pathlib import Path

import httpx
import redis

CLK_TCK = os.sysconf("SC_CLK_TCK")


def free_port() -> int:
    """A TCP port free on the loopback interface right now."""
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port: int = sock.getsockname()[1]
        return port


def serve_command(
    port: int, workers: int, data_dir: Path, redis_url: str | None = None
) -> list[str]:
    """The ``sdm serve`` command line on loopback ``port`` (the load tests, the test suite's
    servers and the service benchmark all start the service with it)."""
    command = [sys.executable, "-m", "sdm_core.cli", "serve", "--host", "127.0.0.1"]
    command += ["--port", str(port), "--workers", str(workers), "--data-dir", str(data_dir)]
    return command + ([] if redis_url is None else ["--redis-url", redis_url])


def _stat_fields(pid: int) -> list[str] | None:
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except (FileNotFoundError, ProcessLookupError, IndexError):
        return None


def cpu_seconds(pid: int, reaped: bool = True) -> float:
    """User + system CPU seconds of ``pid`` so far, plus (``reaped``) those of the children it
    has waited for; 0 once it is gone."""
    fields = _stat_fields(pid)
    if fields is None:
        return 0.0
    ticks = int(fields[11]) + int(fields[12])  # utime, stime
    if reaped:
        ticks += int(fields[13]) + int(fields[14])  # cutime, cstime
    return ticks / CLK_TCK


def descendants(pid: int) -> list[int]:
    """``pid`` and every process below it."""
    children: dict[int, list[int]] = {}
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit() and (fields := _stat_fields(int(entry.name))) is not None:
            children.setdefault(int(fields[1]), []).append(int(entry.name))
    found, todo = [], [pid]
    while todo:
        current = todo.pop()
        found.append(current)
        todo.extend(children.get(current, []))
    return found


def tree_cpu_seconds(pid: int, exclude: set[int] | None = None) -> float:
    """CPU seconds of ``pid`` and its live descendants (and what each reaped)."""
    return sum(cpu_seconds(p) for p in descendants(pid) if p not in (exclude or set()))


def process_in(directory: Path, command: str) -> int | None:
    """The process running ``command`` whose working directory is ``directory``."""
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            if (entry / "cwd").resolve() == directory.resolve() and command in (
                entry / "cmdline"
            ).read_text():
                return int(entry.name)
        except (FileNotFoundError, ProcessLookupError, PermissionError):
            continue
    return None


def alive(pid: int) -> bool:
    fields = _stat_fields(pid)
    return fields is not None and fields[0] != "Z"


def machine_busy_seconds() -> float:
    """CPU seconds the whole machine has been busy (not idle or waiting on I/O) since boot,
    summed over its CPUs."""
    values = [int(v) for v in Path("/proc/stat").read_text().split("\n", 1)[0].split()[1:]]
    return (sum(values[:8]) - values[3] - values[4]) / CLK_TCK


def redis_cpu_seconds(url: str) -> float | None:
    """CPU seconds a Redis server reports for itself (``INFO cpu``, children included)."""
    try:
        client = redis.Redis.from_url(url, socket_timeout=2)
        info = client.info("cpu")
        client.close()
    except redis.RedisError:
        return None
    keys = ("used_cpu_user", "used_cpu_sys", "used_cpu_user_children", "used_cpu_sys_children")
    return sum(float(info.get(key, 0.0)) for key in keys)


def wait_until(
    check: Callable[[], object],
    timeout: float,
    what: str,
    ignore: tuple[type[BaseException], ...] = (httpx.HTTPError, OSError),
    every: float = 0.1,
) -> None:
    """Call ``check`` every ``every`` seconds until it is true (errors in ``ignore`` count as
    not yet); a ``TimeoutError`` naming ``what`` after ``timeout`` seconds."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        with contextlib.suppress(*ignore):
            if check():
                return
        time.sleep(every)
    raise TimeoutError(f"{what} not ready after {timeout:.0f} s")


class Service:
    """``sdm serve`` on a free loopback port, in its own session, logging to ``log``, with the
    settings ``env`` (``SDM_*`` variables; the caller's own are not passed on)."""

    def __init__(
        self,
        data_dir: Path,
        log: Path,
        workers: int,
        redis_url: str | None,
        env: Mapping[str, str],
    ) -> None:
        self.data_dir, self.log, self.workers, self.redis_url = data_dir, log, workers, redis_url
        self.port = 0  # chosen at start, so that servers made before it cannot take it
        self.env = {k: v for k, v in os.environ.items() if not k.startswith("SDM_")}
        self.env.update(env)
        self.process: subprocess.Popen[bytes] | None = None
        self.redis_pid: int | None = None

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    def start(self, timeout: float = 120.0) -> None:
        """Start ``sdm serve`` and wait until it is ready: a few seconds on a quiet machine, but
        a busy one (several jobs on two cores) has taken over 60 s to import and start workers."""
        self.data_dir.mkdir(parents=True, exist_ok=True)
        self.port = free_port()
        command = serve_command(self.port, self.workers, self.data_dir, self.redis_url)
        with self.log.open("ab") as out:
            self.process = subprocess.Popen(
                command,
                stdout=out,
                stderr=subprocess.STDOUT,
                env=self.env,
                start_new_session=True,
            )
        wait_until(self.ready, timeout, f"sdm serve (log: {self.log})")
        if self.redis_url is None:
            self.redis_pid = process_in(self.data_dir, "redis-server")

    def ready(self) -> bool:
        assert self.process is not None
        if self.process.poll() is not None:
            tail = self.log.read_text(errors="replace")[-2000:]
            raise RuntimeError(f"sdm serve exited with code {self.process.returncode}:\n{tail}")
        return httpx.get(f"{self.url}/readyz", timeout=2).status_code == 200

    def api_pids(self) -> list[int]:
        """The ``sdm serve`` process and its workers."""
        if self.process is None:
            return []
        return [p for p in descendants(self.process.pid) if p != self.redis_pid]

    def api_cpu_seconds(self) -> float:
        return sum(cpu_seconds(p) for p in self.api_pids())

    def stop(self) -> None:
        """SIGTERM to the group (uvicorn shuts down, the embedded Redis saves and stops), then
        SIGKILL if it hangs; an embedded Redis left behind is stopped by its pid."""
        if self.process is None:
            return
        with contextlib.suppress(ProcessLookupError):
            os.killpg(self.process.pid, signal.SIGTERM)
        try:
            self.process.wait(20)
        except subprocess.TimeoutExpired:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(self.process.pid, signal.SIGKILL)
            self.process.wait(5)
        self.process = None
        if self.redis_pid is not None:
            deadline = time.monotonic() + 10
            while alive(self.redis_pid) and time.monotonic() < deadline:
                time.sleep(0.1)
            if alive(self.redis_pid):
                with contextlib.suppress(ProcessLookupError):
                    os.kill(self.redis_pid, signal.SIGTERM)
