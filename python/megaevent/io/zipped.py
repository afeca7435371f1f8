"""Recordings inside zip archives, read without extracting them (NYC-Event-VPR ships its .raw
files zipped): each member is spooled to a temporary file that is removed as soon as it is open
(see :mod:`megaevent.io.spool`), and the members opened last are kept open for the next reads."""

from __future__ import annotations

import atexit
import os
import shutil
import tempfile
import zipfile
from pathlib import Path
from typing import Any, Callable, Dict, List, Optional, Tuple

from .base import Source
from .errors import RecordingError, TruncatedFileError
from .headers import SensorSize
from .recording import EventRecording
from .sources import open_source
from .spool import spool, unlink_quietly

#: Free space left on the temporary file system after a spool (bytes), so a spool never fills it.
SPOOL_RESERVE = 1 << 30


class _Borrowed:
    """A cached source lent to one :class:`EventRecording`: its ``close()`` returns it to the cache."""

    def __init__(self, source: Source, release: Callable[[], None]) -> None:
        self.__dict__.update(_source=source, _release=release, _closed=False)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._source, name)

    def __setattr__(self, name: str, value: Any) -> None:
        setattr(self._source, name, value)

    def close(self) -> None:
        if not self._closed:
            self.__dict__["_closed"] = True
            self._release()


class _ZipSpool:
    """The sources of the zip members opened last, kept open so that the passes of an export (time
    range, frames, events after the last window) spool a member once where they fit: at most
    ``MEGAEVENT_ZIP_SPOOL_GB`` (default 0: the last member only) of spooled bytes are held, the
    least recently used closed first, but never one a recording is reading. Each pass of an export
    visits every recording in turn, so a budget smaller than the whole dataset spools each member
    once per pass; consecutive reads of one member (evaluation batches) spool it once."""

    def __init__(self) -> None:
        self.open: "Dict[Tuple[Any, ...], Tuple[Source, int]]" = {}  # in order of use, the last used last
        self.users: "Dict[Tuple[Any, ...], int]" = {}  # recordings reading each member now: never closed under them
        self.leftovers: List[Path] = []  # spools that could not be removed while open (Windows)
        atexit.register(self.clear)

    @staticmethod
    def budget() -> int:
        text = os.environ.get("MEGAEVENT_ZIP_SPOOL_GB", "0")
        try:
            return max(0, int(float(text) * 2**30))
        except ValueError:
            raise ValueError(f"MEGAEVENT_ZIP_SPOOL_GB={text!r} is not a number of GiB") from None

    def get(self, key: Tuple[Any, ...]) -> Optional[Source]:
        hit = self.open.pop(key, None)
        if hit is None:
            return None
        self.open[key] = hit
        return hit[0]

    def make_room(self, size: int) -> None:
        """Closes the least recently used members until ``size`` more bytes fit the budget."""
        budget = self.budget()
        for key in list(self.open):
            if sum(n for _, n in self.open.values()) + size <= budget:
                break
            if not self.users.get(key):
                self.open.pop(key)[0].close()
        for path in self.leftovers:
            unlink_quietly(path)
        self.leftovers = []

    def trim(self) -> None:
        """Closes the least recently used members not in use while over the budget, the last one kept."""
        budget = self.budget()
        for key in list(self.open)[:-1]:
            if sum(n for _, n in self.open.values()) <= budget:
                break
            if not self.users.get(key):
                self.open.pop(key)[0].close()

    def clear(self) -> None:
        while self.open:
            self.open.pop(next(iter(self.open)))[0].close()
        for path in self.leftovers:
            unlink_quietly(path)
        self.leftovers = []


_ZIP_SPOOL = _ZipSpool()


def _spool_member(archive: Path, member: str) -> Tuple[Source, int]:
    shown = archive / member
    try:
        zf = zipfile.ZipFile(archive)
    except (OSError, zipfile.BadZipFile) as exc:
        raise TruncatedFileError(archive, f"not a readable zip archive ({exc})") from None
    with zf:
        try:
            info = zf.getinfo(member)
        except KeyError:
            raise RecordingError(archive, f"holds no {member}") from None
        _ZIP_SPOOL.make_room(info.file_size)
        tmpdir = tempfile.gettempdir()
        free = shutil.disk_usage(tmpdir).free
        if info.file_size + SPOOL_RESERVE > free:
            raise RecordingError(shown, f"reading it from the archive spools its {info.file_size / 2**30:.1f} GiB to {tmpdir}, which has "
                                        f"{free / 2**30:.1f} GiB free; point TMPDIR at a larger disk, or extract the archive")
        with spool("megaevent-zip-", Path(member).suffix) as out:
            try:
                with os.fdopen(out.fd, "wb") as f, zf.open(info) as src:
                    shutil.copyfileobj(src, f, 16 << 20)
            except (OSError, zipfile.BadZipFile, EOFError) as exc:
                raise TruncatedFileError(shown, f"cannot be read from the archive ({exc}); the archive is truncated or damaged") from None
            try:
                source = open_source(out.path)
            except RecordingError as exc:
                raise type(exc)(shown, str(exc).split(": ", 1)[-1]) from None
    if out.kept:  # the next spool or the exit removes it
        _ZIP_SPOOL.leftovers.append(out.path)
    source.path = shown  # messages name the archive's file, not the spool
    return source, int(info.file_size)


def open_zip_member(archive: Path, member: str, sensor_size: Optional[SensorSize] = None, **options: Any) -> EventRecording:
    """An :class:`~megaevent.io.EventRecording` of one file inside a zip archive, without asking
    anyone to extract it. The member is spooled, in 16 MiB pieces, to a temporary file (in
    ``TMPDIR``; refused when it would leave less than :data:`SPOOL_RESERVE` bytes free there),
    opened, and removed at once: the readers of ``.raw`` (eventcv, the Rust EVT 2.0 index) map or
    index the file when they open it and never reopen the path, so no spool outlives the process,
    however it ends. The members opened last stay open for the next calls, within
    ``MEGAEVENT_ZIP_SPOOL_GB`` (see :class:`_ZipSpool`; by default the last one only, so the disk
    holds one member at a time). Errors name ``archive/member``."""
    st = archive.stat()
    key = (str(archive.resolve()), member, st.st_size, st.st_mtime_ns)
    source = _ZIP_SPOOL.get(key)
    if source is None:
        source, size = _spool_member(archive, member)
        _ZIP_SPOOL.open[key] = (source, size)
    _ZIP_SPOOL.users[key] = _ZIP_SPOOL.users.get(key, 0) + 1

    def release() -> None:
        _ZIP_SPOOL.users[key] -= 1
        _ZIP_SPOOL.trim()

    lent = _Borrowed(source, release)
    try:
        return EventRecording(archive / member, sensor_size, _source=lent, **options)  # type: ignore[arg-type]
    except BaseException:
        lent.close()
        raise
