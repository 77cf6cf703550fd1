"""Real servers for the tests: redis-server processes and the service under uvicorn."""

from __future__ import annotations

import contextlib
import shutil
import subprocess
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Protocol

import httpx
import redis

from loadtests import processes
from loadtests.processes import free_port

REPO = Path(__file__).resolve().parent.parent


def wait_until(check: Callable[[], object], timeout: float, what: str) -> None:
    """:func:`loadtests.processes.wait_until`, where any error means not yet."""
    processes.wait_until(check, timeout, what, ignore=(Exception,), every=0.05)


class RedisServer:
    """A separate redis-server on a free loopback port, with its data in ``directory``."""

    def __init__(self, directory: Path, persistent: bool = False) -> None:
        binary = shutil.which("redis-server")
        if binary is None:
            raise RuntimeError("redis-server is not installed (.ci/run installs it with apt-get)")
        self.binary, self.directory, self.persistent = binary, directory, persistent
        self.port = free_port()
        self.process: subprocess.Popen[bytes] | None = None
        directory.mkdir(parents=True, exist_ok=True)

    @property
    def url(self) -> str:
        return f"redis://127.0.0.1:{self.port}/0"

    def start(self) -> None:
        persistence = (
            ["--appendonly", "yes", "--appendfsync", "always"]
            if self.persistent
            else ["--save", "", "--appendonly", "no"]
        )
        self.process = subprocess.Popen(
            [
                self.binary,
                "--port",
                str(self.port),
                "--bind",
                "127.0.0.1",
                "--dir",
                str(self.directory),
                *persistence,
            ],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        client = redis.Redis(port=self.port)
        wait_until(client.ping, 10, "redis-server")
        client.close()

    def stop(self) -> None:
        if self.process is not None:
            self.process.terminate()  # SIGTERM: redis saves (AOF is fsynced on every write)
            self.process.wait(10)
            self.process = None

    def client(self) -> redis.Redis:
        return redis.Redis(port=self.port)


class Service(processes.Service):
    """``sdm serve`` in a subprocess: real HTTP through uvicorn, with N workers, sweeping
    default rewards and refreshing models faster than the defaults so tests run quickly."""

    def __init__(
        self,
        data_dir: Path,
        redis_url: str | None = None,
        workers: int = 1,
        env: dict[str, str] | None = None,
    ) -> None:
        fast = {"SDM_SWEEP_INTERVAL_SECONDS": "0.1", "SDM_MODEL_REFRESH_SECONDS": "0.05"}
        settings = {**fast, **(env or {})}
        super().__init__(data_dir, data_dir / "service.log", workers, redis_url, settings)

    def client(self, **headers: str) -> httpx.Client:
        return httpx.Client(base_url=self.url, timeout=10, headers=headers)


class Server(Protocol):
    def start(self) -> None: ...
    def stop(self) -> None: ...


@contextlib.contextmanager
def running(server: Server) -> Iterator[None]:
    """``server`` started for the block, and stopped after it (even if starting failed)."""
    try:
        server.start()
        yield
    finally:
        server.stop()


class RedisCluster:
    """A Redis Cluster of ``masters`` redis-server primaries (no replicas, no persistence) on
    free loopback ports, with their cluster state files in ``directory``. Once ``start``
    returns, every node serves its slots and sees the whole cluster as ``ok``."""

    def __init__(self, directory: Path, masters: int = 3) -> None:
        binary, cli = shutil.which("redis-server"), shutil.which("redis-cli")
        if binary is None or cli is None:
            raise RuntimeError("redis-server is not installed (.ci/run installs it with apt-get)")
        self.binary, self.cli, self.directory = binary, cli, directory
        # Each node needs a client port and a cluster bus port (by default port + 10000, which
        # can lie past 65535 for an ephemeral port, hence --cluster-port): all distinct.
        ports: list[int] = []
        while len(ports) < 2 * masters:
            port = free_port()
            if port not in ports:
                ports.append(port)
        self.ports, self.bus_ports = ports[:masters], ports[masters:]
        self.processes: dict[int, subprocess.Popen[bytes]] = {}
        directory.mkdir(parents=True, exist_ok=True)

    @property
    def url(self) -> str:
        """Any one node: the client discovers the others from it."""
        return f"redis://127.0.0.1:{self.ports[0]}"

    def start(self) -> None:
        try:
            for port in self.ports:
                self.start_node(port)
            subprocess.run(
                [
                    self.cli,
                    "--cluster",
                    "create",
                    *(f"127.0.0.1:{port}" for port in self.ports),
                    "--cluster-replicas",
                    "0",
                    "--cluster-yes",
                ],
                check=True,
                capture_output=True,
                timeout=30,
            )
            wait_until(self.is_ok, 20, "cluster_state:ok on every node")
        except BaseException:
            self.stop()
            raise

    def start_node(self, port: int) -> None:
        """Start (or restart: its cluster state file remembers the cluster) one node."""
        bus_port = self.bus_ports[self.ports.index(port)]
        self.processes[port] = subprocess.Popen(
            [
                self.binary,
                "--port",
                str(port),
                "--bind",
                "127.0.0.1",
                "--dir",
                str(self.directory),
                "--cluster-enabled",
                "yes",
                "--cluster-port",
                str(bus_port),
                "--cluster-config-file",
                str(self.directory / f"nodes-{port}.conf"),
                "--save",
                "",
                "--appendonly",
                "no",
            ],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        client = self.node(port)
        wait_until(client.ping, 10, f"redis-server (cluster node {port})")
        client.close()

    def stop_node(self, port: int) -> None:
        process = self.processes.pop(port, None)
        if process is not None:
            process.terminate()
            process.wait(10)

    def stop(self) -> None:
        for port in list(self.processes):
            self.stop_node(port)

    def is_ok(self) -> bool:
        """Every node sees all slots served (``CLUSTER INFO`` says ``cluster_state:ok``)."""
        for port in self.ports:
            client = self.node(port)
            try:
                info = client.cluster("INFO")  # parsed into a dict
            finally:
                client.close()
            if info["cluster_state"] != "ok":
                return False
        return True

    def port_of(self, key: str) -> int:
        """The port of the primary serving ``key``'s slot, as the cluster itself says."""
        client = self.node(self.ports[0])
        try:
            slot = int(client.cluster("KEYSLOT", key))
            for first, last, primary, *_ in client.cluster("SLOTS"):
                if first <= slot <= last:
                    return int(primary[1])
        finally:
            client.close()
        raise LookupError(f"no node serves slot {slot}")

    def node(self, port: int) -> redis.Redis:
        """A plain client of one node (commands on keys of other nodes' slots get MOVED)."""
        return redis.Redis(port=port)

    def client(self) -> redis.RedisCluster:
        return redis.RedisCluster(host="127.0.0.1", port=self.ports[0])
