"""One pipelined connection per process for the hot commands (the decide and reward scripts and
the model-version check): the leanest client a Redis can have.

Each call writes its command (packed by hiredis) to the one connection and awaits its reply;
replies come back in order, parsed by hiredis as they arrive, so the requests in flight of a
process share one connection and one write per event-loop turn, with no pool, lock or retry
layer per command (redis-py's own client costs several times the CPU of a command's Redis work
here). One timeout covers each call. Errors are redis-py's: a lost or refused connection is a
``ConnectionError`` (every call in flight fails with it, and the next call connects again), a
call past its timeout a ``TimeoutError``, an error reply a ``ResponseError`` carrying Redis's
message (``NoScriptError`` for ``NOSCRIPT``), so the service answers them as it answers
redis-py's. A single Redis only (``redis://``, ``unix://``, with a password and a database);
a cluster goes through redis-py.
"""

from __future__ import annotations

import asyncio
import collections
from typing import Any
from urllib.parse import unquote, urlsplit

import hiredis
from redis.exceptions import ConnectionError as RedisConnectionError
from redis.exceptions import NoScriptError, ResponseError
from redis.exceptions import TimeoutError as RedisTimeoutError


class Protocol(asyncio.Protocol):
    """The connection: replies are handed to the calls in the order the commands were sent.
    Commands are written together once per event-loop turn (one system call for all the
    commands of the requests that turn served)."""

    def __init__(self) -> None:
        self.reader = hiredis.Reader()
        self.waiting: collections.deque[asyncio.Future[Any]] = collections.deque()
        self.transport: asyncio.Transport | None = None
        self.unsent: list[bytes] = []

    def write(self, command: bytes) -> None:
        if not self.unsent:
            asyncio.get_running_loop().call_soon(self.flush)
        self.unsent.append(command)

    def flush(self) -> None:
        commands, self.unsent = self.unsent, []
        if self.transport is not None:
            self.transport.write(b"".join(commands))

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self.transport = transport  # type: ignore[assignment]  # uvloop's are not asyncio's class

    def data_received(self, data: bytes) -> None:
        self.reader.feed(data)
        while (reply := self.reader.gets()) is not False:
            future = self.waiting.popleft()
            if future.done():  # its caller timed out: the reply is dropped, the order kept
                continue
            if isinstance(reply, hiredis.ReplyError):
                message = str(reply)
                error = NoScriptError if message.startswith("NOSCRIPT") else ResponseError
                future.set_exception(error(message))
            else:
                future.set_result(reply)

    def connection_lost(self, exc: Exception | None) -> None:
        self.transport = None
        while self.waiting:
            future = self.waiting.popleft()
            if not future.done():
                future.set_exception(RedisConnectionError(f"Redis closed the connection ({exc})"))


class PipelinedClient:
    """Calls on one pipelined connection to the Redis at ``url`` (see the module docstring)."""

    def __init__(self, url: str, timeout: float) -> None:
        parts = urlsplit(url)
        if parts.scheme not in ("redis", "unix"):
            raise ValueError(f"a pipelined client serves redis:// and unix:// URLs, not {url!r}")
        self.timeout = timeout
        self.address: str | tuple[str, int] = (
            parts.path
            if parts.scheme == "unix"
            else (parts.hostname or "localhost", parts.port or 6379)
        )
        self.password = None if parts.password is None else unquote(parts.password)
        self.username = None if parts.username is None else unquote(parts.username)
        db = parts.path.strip("/") if parts.scheme == "redis" else ""
        self.db = int(db) if db else 0
        self.protocol: Protocol | None = None
        self.connecting: asyncio.Lock | None = None

    @classmethod
    def serves(cls, url: str) -> bool:
        return urlsplit(url).scheme in ("redis", "unix")

    async def call(self, *args: Any) -> Any:
        """Send one command and return its reply (see the module docstring for errors)."""
        try:
            async with asyncio.timeout(self.timeout):
                protocol = self.protocol
                if protocol is None or protocol.transport is None:
                    protocol = await self.connect()
                return await self.send(protocol, args)
        except TimeoutError:  # asyncio.timeout's (redis-py's is another class)
            raise RedisTimeoutError(f"Redis did not answer within {self.timeout} s") from None
        except OSError as error:
            raise RedisConnectionError(f"cannot reach Redis: {error}") from None

    def send(self, protocol: Protocol, args: tuple[Any, ...]) -> asyncio.Future[Any]:
        assert protocol.transport is not None
        future = asyncio.get_running_loop().create_future()
        protocol.waiting.append(future)
        protocol.write(hiredis.pack_command(args))
        return future

    async def connect(self) -> Protocol:
        """The connection, opened (and authenticated) if there is none; one opening at a time."""
        if self.connecting is None:
            self.connecting = asyncio.Lock()
        async with self.connecting:
            if self.protocol is not None and self.protocol.transport is not None:
                return self.protocol
            loop = asyncio.get_running_loop()
            if isinstance(self.address, str):
                _, protocol = await loop.create_unix_connection(Protocol, self.address)
            else:
                host, port = self.address
                _, protocol = await loop.create_connection(Protocol, host, port)
            if self.password is not None:
                user = () if self.username is None else (self.username,)
                await self.send(protocol, ("AUTH", *user, self.password))
            if self.db:
                await self.send(protocol, ("SELECT", self.db))
            self.protocol = protocol
            return protocol

    def close(self) -> None:
        if self.protocol is not None and self.protocol.transport is not None:
            self.protocol.transport.close()
        self.protocol = None
