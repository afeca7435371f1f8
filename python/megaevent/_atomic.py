"""Whole-or-nothing files: the package's Python writers make every output appear by renaming a
temporary file beside it, so a reader, a rerun or a crash never sees half a file.

The temporary is the core's (``_core.temp_path``): ``.{name}.{pid}-{n}.megaevent-tmp`` in the
target's folder, the one naming every writer of the package uses, Rust or Python (hidden, so
folder walks skip it; ``megaevent convert`` and ``megaevent frames`` sweep these names after a
kill). It is created with
``os.open(..., 0o666)``, so the output gets the mode a plain ``open(path, "wb")`` would give it
(``0o666`` less the umask), not ``tempfile.mkstemp``'s private 0600, and it is removed on any
error, KeyboardInterrupt included. A write error that names no file (a full disk, a file too
large) is raised again naming the target.

``fsync=True`` flushes the file to disk before the rename, so the output also survives a power
cut, not only a crash of the process: for files that are costly to remake (checkpoints,
indexes). Without it the rename still makes the output whole or absent after a crash.
"""

from __future__ import annotations

import os
from contextlib import contextmanager
from pathlib import Path
from typing import BinaryIO, Iterator, Tuple, Union

from . import _core

PathLike = Union[str, "os.PathLike[str]"]


def _create_temp(path: Path) -> Tuple[int, Path]:
    """A new, empty temporary file beside ``path``, opened for writing."""
    flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_BINARY", 0) | getattr(os, "O_CLOEXEC", 0)
    for _ in range(100):
        tmp = Path(_core.temp_path(path))
        try:
            return os.open(tmp, flags, 0o666), tmp
        except FileExistsError:
            continue
    raise FileExistsError(f"no free temporary name beside {path}")


@contextmanager
def _removed_on_error(tmp: Path, path: Path) -> Iterator[None]:
    try:
        yield
    except OSError as e:
        tmp.unlink(missing_ok=True)
        if e.filename is None and e.errno is not None:
            raise OSError(e.errno, e.strerror, str(path)) from e
        raise
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


@contextmanager
def atomic_file(path: PathLike, *, fsync: bool = False) -> Iterator[BinaryIO]:
    """A binary file open for writing; what the block writes into it replaces ``path`` when the
    block ends without an error. For writers that stream into a file object (``torch.save``,
    ``savefig``, faiss's callback writer)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = _create_temp(path)
    with _removed_on_error(tmp, path):
        with os.fdopen(fd, "wb") as f:
            yield f
            if fsync:
                f.flush()
                os.fsync(f.fileno())
        os.replace(tmp, path)


@contextmanager
def atomic_path(path: PathLike, *, fsync: bool = False) -> Iterator[Path]:
    """The path of a new, empty temporary file beside ``path``, for writers that open a file by
    name (``numpy.lib.format.open_memmap``); it replaces ``path`` when the block ends without an
    error (the writer must have closed it by then)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = _create_temp(path)
    os.close(fd)
    with _removed_on_error(tmp, path):
        yield tmp
        if fsync:
            fd = os.open(tmp, os.O_RDONLY | getattr(os, "O_CLOEXEC", 0))
            try:
                os.fsync(fd)
            finally:
                os.close(fd)
        os.replace(tmp, path)


def write_atomic(path: PathLike, data: bytes, *, fsync: bool = False) -> None:
    """Writes ``data`` to ``path`` whole or not at all (see the module documentation)."""
    with atomic_file(path, fsync=fsync) as f:
        f.write(data)
