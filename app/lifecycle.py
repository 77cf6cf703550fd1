"""What keeps one service's processes together: its data directory's lock, and children that
die with their parent.

A data directory belongs to one running service: :class:`DataDirLock` holds an exclusive lock
on ``<data dir>/sdm.lock`` (released by the kernel however the holder ends, ``kill -9``
included) and refuses a second holder with the first one's pid. Worker processes and the
embedded Redis ask the kernel for a signal when their parent dies (Linux ``PR_SET_PDEATHSIG``), so
none outlives a parent killed with ``SIGKILL``.
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import fcntl
import os
import signal
import sys
from pathlib import Path

#: Set for worker processes: the pid of the ``sdm serve`` process they must not outlive.
PARENT_PID = "SDM_PARENT_PID"
PR_SET_PDEATHSIG = 1
_libc = ctypes.CDLL(ctypes.util.find_library("c")) if sys.platform == "linux" else None
#: Resolved once, so that a child between fork and exec calls it without looking it up.
_prctl = None if _libc is None else _libc.prctl


class DataDirInUseError(ValueError):
    """Another running service holds this data directory."""


class DataDirLock:
    """The exclusive lock of a data directory, held until :meth:`release` or the process ends."""

    def __init__(self, data_dir: Path) -> None:
        data_dir.mkdir(parents=True, exist_ok=True)
        self.path = data_dir / "sdm.lock"
        self.fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o600)
        try:
            fcntl.flock(self.fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(self.fd, 32, 0).decode(errors="replace").strip() or "unknown"
            os.close(self.fd)
            raise DataDirInUseError(
                f"the data directory {data_dir} is in use by another sdm serve (pid {holder}); "
                "stop that one, or give this one its own --data-dir"
            ) from None
        os.ftruncate(self.fd, 0)
        os.pwrite(self.fd, f"{os.getpid()}\n".encode(), 0)

    def release(self) -> None:
        with contextlib.suppress(OSError):
            os.close(self.fd)


def die_with_parent(sig: int = signal.SIGKILL) -> None:
    """Ask the kernel to send ``sig`` to this process when its parent (the thread that started
    it) ends. No-op where the kernel has no such request (not Linux)."""
    if _prctl is not None:
        _prctl(PR_SET_PDEATHSIG, sig, 0, 0, 0)


def die_with_parent_process(parent_pid: int) -> None:
    """:func:`die_with_parent` for a worker process, and exit now if the parent is already gone
    (it may have died before the request was made)."""
    die_with_parent()
    if os.getppid() != parent_pid:
        os._exit(1)
