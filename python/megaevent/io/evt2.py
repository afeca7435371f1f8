"""Prophesee RAW EVT 2.0, decoded by the Rust core straight from the memory-mapped file.

One parallel pass indexes the payload (the TIME_HIGH in effect every 64 Ki words); a range
read then decodes only the blocks that can hold it, in parallel, into
:data:`megaevent.events.EVENT_DTYPE` records. Through eventcv the same read went by its
``(N, 4)`` uint64 rows (32 bytes an event), most of a windowed pass over a recording's time.
"""

from __future__ import annotations

import mmap
import os
from pathlib import Path
from typing import BinaryIO, Optional, Tuple

import numpy as np

from .. import _core
from ..events import EVENT_DTYPE
from .errors import RecordingError, TruncatedFileError
from .headers import RawHeader
from .sources import Source

_INT64 = (-(1 << 63), (1 << 63) - 1)


class Evt2Source(Source):
    """The source of EVT 2.0 files (see the module docstring). The file stays mapped, not
    read, until :meth:`close`: the page cache holds what was decoded."""

    format = "evt2"

    def __init__(self, path: Path, header: RawHeader) -> None:
        self.path, self.header, self.sensor_size = path, header, header.geometry
        self.size_hint = header.size_hint()
        self._map: Optional[mmap.mmap] = None
        self._file: Optional[BinaryIO] = None
        self._size = header.header_bytes + header.payload_bytes
        payload = np.zeros(0, np.uint8)
        if header.payload_bytes:
            try:
                self._file = open(path, "rb")
                self._map = mmap.mmap(self._file.fileno(), 0, access=mmap.ACCESS_READ)
                payload = np.frombuffer(self._map, np.uint8, header.payload_bytes, header.header_bytes)
            except (OSError, ValueError) as exc:  # ValueError: the file shrank since its header was read
                self.close()
                raise RecordingError(path, f"could not map it for reading: {exc}") from None
        self._payload = payload
        self._index = _core.evt2_index(payload)
        self.n_events: Optional[int] = int(self._index.events)

    def time_range(self) -> Optional[Tuple[int, int]]:
        if not self.n_events:
            return None
        return int(self._index.first_t), int(self._index.last_t)

    def read(self, t0: int, t1: int) -> np.ndarray:
        if t1 <= t0 or not self.n_events:
            return np.zeros(0, EVENT_DTYPE)
        # EVT 2.0 times stay below 2^34 µs, so clamping to int64 loses no event.
        lo, hi = max(int(t0), _INT64[0]), min(int(t1), _INT64[1])
        if self._file is None:
            raise ValueError(f"{self.path}: the recording is closed")
        # Touching mapped pages past a file's new end kills the process (SIGBUS): a file cut
        # while open is refused instead (a file replaced by a rename stays mapped whole).
        size = os.fstat(self._file.fileno()).st_size
        if size < self._size:
            raise TruncatedFileError(self.path, f"the file was cut to {size} bytes while open (it had {self._size}); reopen it")
        return _core.evt2_read(self._payload, self._index, lo, hi).view(EVENT_DTYPE)

    def close(self) -> None:
        self._payload = np.zeros(0, np.uint8)
        if self._map is not None:
            try:
                self._map.close()
            except BufferError:  # a view of the map is still alive somewhere; the GC closes it
                pass
            self._map = None
        if self._file is not None:
            self._file.close()
            self._file = None
