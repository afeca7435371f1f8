"""One run at a time per output: an exclusive ``flock`` on a lock file, held for the whole run.

``megaevent convert`` (per destination and shard) and ``megaevent frames`` (per OUT) take it
before they look at what the folder holds, so a second run into the same place fails at once
with the holder's pid instead of sweeping the first run's temporaries or interleaving its
journal. The lock is the kernel's: a run killed with SIGKILL releases it, and a stale lock file
left behind locks nothing. The file holds ``pid host`` of the holder, for the message only.
"""

from __future__ import annotations

import os
import socket
import time
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator

try:
    import fcntl
except ImportError:  # no flock (Windows): runs are not serialised there
    fcntl = None  # type: ignore[assignment]


class Busy(Exception):
    """Another process holds the lock; ``holder`` is its ``pid host`` (or ``unknown``)."""

    def __init__(self, path: Path, holder: str) -> None:
        super().__init__(f"{path} is held by another run (pid {holder})")
        self.path = path
        self.holder = holder


def _holder(fd: int) -> str:
    try:
        text = os.pread(fd, 256, 0).decode("utf-8", "replace").strip()
    except OSError:
        text = ""
    # Empty while the holder is between taking the lock and writing its pid.
    return text.replace(" ", " on ", 1) if text else "unknown"


@contextmanager
def exclusive(path: Path) -> Iterator[None]:
    """Holds an exclusive lock on ``path`` (created if missing) or raises :class:`Busy` at once.
    An OSError (a read-only or full destination) propagates. The file is removed on exit."""
    if fcntl is None:
        yield
        return
    while True:
        fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = _holder(fd)
            for _ in range(20):  # the holder writes its pid just after taking the lock
                if holder != "unknown":
                    break
                time.sleep(0.005)
                holder = _holder(fd)
            os.close(fd)
            raise Busy(path, holder) from None
        except BaseException:
            os.close(fd)
            raise
        # A holder that finished removed the file between our open and our flock: the lock we
        # got is on a file nobody else will open, so take the one now at the path.
        try:
            same = os.stat(path).st_ino == os.fstat(fd).st_ino
        except FileNotFoundError:
            same = False
        if same:
            break
        os.close(fd)
    try:
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()} {socket.gethostname()}\n".encode(), 0)
        yield
    finally:
        # Unlinked while still held, so a waiting opener either sees the old inode (and retries
        # above) or creates a new file.
        try:
            os.unlink(path)
        except OSError:
            pass
        os.close(fd)
