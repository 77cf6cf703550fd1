"""Kept-alive connections: a request is never left without an answer by the server's idle close.

uvicorn closes a connection that has been idle for its keep-alive timeout (5 s unless told
otherwise). A client pool that takes such a connection just as the server closes it sends its
request into a closed socket and gets no HTTP answer at all: under load, a few requests per run
of ``sdm loadtest`` failed this way (``HTTPConnectionClosed``). ``sdm serve`` now keeps idle
connections for ``SDM_KEEP_ALIVE_SECONDS`` (75 s by default), longer than common client pools
and load balancers keep them idle (60 s), so that the client side closes first.

The probes below send on a connection without checking whether the server has closed it, as a
pool does that took the connection an instant before the close arrived: every request sent
after the server's close stands for what that race gives the client.
"""

from __future__ import annotations

import socket
import threading
import time
from pathlib import Path
from urllib.parse import urlsplit

from tests.servers import Service, running

REQUEST = b"GET /healthz HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n"
#: Idle times probed, around uvicorn's default keep-alive timeout of 5 s.
IDLE_SECONDS = [4.0 + 0.05 * i for i in range(50)]


def answered(sock: socket.socket) -> bool:
    """Whether a whole HTTP 200 response (head and body) came back before the connection
    closed."""
    data = b""
    try:
        while b"\r\n\r\n" not in data:
            chunk = sock.recv(65536)
            if not chunk:
                return False
            data += chunk
        head, _, body = data.partition(b"\r\n\r\n")
        length = next(
            int(line.split(b":", 1)[1])
            for line in head.split(b"\r\n")
            if line.lower().startswith(b"content-length:")
        )
        while len(body) < length:
            chunk = sock.recv(65536)
            if not chunk:
                return False
            body += chunk
    except (ConnectionResetError, TimeoutError):
        return False
    return head.startswith(b"HTTP/1.1 200")


def idle_probes(url: str, idle_seconds: list[float]) -> dict[float, bool]:
    """For each idle time, on a connection of its own: one request answered, the connection
    left idle that long, then a second request; whether the second one got an answer."""
    parts = urlsplit(url)
    address = (parts.hostname or "127.0.0.1", parts.port or 80)
    results: dict[float, bool] = {}

    def probe(idle: float) -> None:
        with socket.create_connection(address, timeout=10) as sock:
            sock.sendall(REQUEST)
            assert answered(sock), "the first request on a new connection was not answered"
            time.sleep(idle)
            try:
                sock.sendall(REQUEST)
            except (BrokenPipeError, ConnectionResetError):
                results[idle] = False
                return
            results[idle] = answered(sock)

    threads = [threading.Thread(target=probe, args=(idle,)) for idle in idle_seconds]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    return results


def test_a_request_sent_as_a_5_second_keep_alive_ends_gets_no_answer(tmp_path: Path) -> None:
    """The cause, reproduced with the timeout the service had (uvicorn's default)."""
    service = Service(tmp_path, env={"SDM_KEEP_ALIVE_SECONDS": "5"})
    with running(service):
        results = idle_probes(service.url, IDLE_SECONDS)
    assert all(results[idle] for idle in IDLE_SECONDS if idle < 4.9), results
    unanswered = [idle for idle in IDLE_SECONDS if not results[idle]]
    # The server's timer fires at 5 s (later on a busy machine): every probe sent after it is
    # left without an answer. A machine would have to stall 1.4 s for none to be.
    assert unanswered and min(unanswered) >= 4.9, results


def test_the_default_keep_alive_answers_requests_on_idle_connections(
    embedded_service: Service,
) -> None:
    results = idle_probes(embedded_service.url, IDLE_SECONDS)
    assert all(results.values()), [idle for idle, ok in results.items() if not ok]
