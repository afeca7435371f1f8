"""Spool files: a temporary copy of what a reader can only open as a file (a zip member, the EVT
payloads of a bag's packets), removed as soon as the reader has opened it.

The readers of spools (eventcv, the Rust EVT 2.0 index) map or index the file when they open it
and never reopen the path, so the file can go at once and no spool outlives the process, however
it ends. While one is being written, an exception (Ctrl-C) or a SIGTERM removes it.
"""

from __future__ import annotations

import atexit
import functools
import os
import signal
import tempfile
import threading
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Callable, Iterator


def unlink_quietly(path: Path) -> None:
    try:
        os.unlink(path)
    except OSError:
        pass


def _remove_on_sigterm(path: Path) -> Callable[[], None]:
    """Makes a SIGTERM remove ``path`` while it is being written; returns the undo.

    Under SIGTERM's default action the process dies without running ``atexit``, so a file it was
    writing stays behind (a SLURM time limit, ``kill``). Where that default is in force, and only
    in the main thread (the only one that may set handlers), a handler is set that removes the
    file, puts the default back and sends itself SIGTERM again: the process still dies of SIGTERM.
    A Python handler already set (or SIG_IGN, or a handler from C) is left alone: whatever such a
    handler raises unwinds through the writer, which removes the file on its way out."""
    sig = getattr(signal, "SIGTERM", None)
    if sig is None or threading.current_thread() is not threading.main_thread() or signal.getsignal(sig) is not signal.SIG_DFL:
        return lambda: None

    def on_term(signum: int, frame: Any) -> None:
        unlink_quietly(path)
        signal.signal(sig, signal.SIG_DFL)
        os.kill(os.getpid(), sig)

    try:
        signal.signal(sig, on_term)
    except (ValueError, OSError):
        return lambda: None

    def undo() -> None:
        if signal.getsignal(sig) is on_term:  # not one set since, by someone else
            signal.signal(sig, signal.SIG_DFL)

    return undo


class Spool:
    """A spool being written: ``fd`` open for writing at ``path``. ``kept`` turns True where the
    file could not be removed while open (Windows): its reader's ``close()`` or the exit of the
    process removes it then (an ``atexit`` hook stays registered for it)."""

    def __init__(self, fd: int, path: Path) -> None:
        self.fd, self.path, self.kept = fd, path, False


@contextmanager
def spool(prefix: str, suffix: str) -> Iterator[Spool]:
    """A new temporary file (in ``TMPDIR``) for the block to write and open its reader on. When
    the block ends the file is removed, before the SIGTERM handler goes (the block's reader holds
    it open); if the block raises, it is removed too, and the error goes on."""
    fd, name = tempfile.mkstemp(prefix=prefix, suffix=suffix)
    out = Spool(fd, Path(name))
    remove = functools.partial(unlink_quietly, out.path)
    atexit.register(remove)
    undo_sigterm = _remove_on_sigterm(out.path)
    try:
        yield out
        try:
            os.unlink(out.path)
        except OSError:  # an open file cannot be removed here (Windows)
            out.kept = True
        else:
            atexit.unregister(remove)
    except BaseException:
        remove()
        atexit.unregister(remove)
        raise
    finally:
        undo_sigterm()
