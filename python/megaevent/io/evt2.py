"""Prophesee RAW EVT 2.0, decoded by the Rust core.

Opening reads the payload once in 64 MiB chunks to index it (the TIME_HIGH in effect and the
event count every 64 Ki words); a range read then reads only the blocks that can hold it and
decodes them in parallel into :data:`megaevent.events.EVENT_DTYPE` records. Through eventcv the
same read went by its ``(N, 4)`` uint64 rows (32 bytes an event), most of a windowed pass over a
recording's time. The file is read, not memory-mapped: a mapped file cut by another process
kills the reader with SIGBUS when it touches the lost pages, where a short read is an error.
"""

from __future__ import annotations

import os
import threading
from pathlib import Path
from typing import BinaryIO, Optional, Tuple

import numpy as np

from .. import _core
from ..events import EVENT_DTYPE
from .base import _END, _START, Source
from .errors import RecordingError, TruncatedFileError
from .headers import RawHeader

_PREADV = hasattr(os, "preadv")

#: Payload bytes read at a time while indexing: whole blocks of 64 Ki 4-byte words.
INDEX_CHUNK = 256 * 4 * (1 << 16)


class Evt2Source(Source):
    """The source of EVT 2.0 files (see the module docstring). Reads may run from several
    threads; the file stays open until :meth:`close`."""

    format = "evt2"

    def __init__(self, path: Path, header: RawHeader) -> None:
        self.path, self.header, self.sensor_size = path, header, header.geometry
        self.assumed_size = header.plugin_geometry()
        self._lock = threading.Lock()  # one reader of the file and of the buffer at a time
        self._file: Optional[BinaryIO] = None
        # Kept between reads: a fresh buffer of several MB a read would fault its pages in again.
        self._buf = np.zeros(0, np.uint8)
        try:
            self._file = open(path, "rb", buffering=0)  # type: ignore[assignment]
        except OSError as exc:
            raise RecordingError(path, f"could not open it: {exc}") from None
        self._index = self._new_index()
        try:
            with self._lock:
                for start in range(0, header.payload_bytes, INDEX_CHUNK):
                    self._extend(self._payload(start, min(INDEX_CHUNK, header.payload_bytes - start)))
            self._buf = np.zeros(0, np.uint8)  # the index's chunk; reads keep a buffer their own size
        except BaseException:
            self.close()
            raise
        self.n_events: Optional[int] = int(self._index.events)

    # What the EVT 3.0 source (:mod:`megaevent.io.evt3`) replaces.
    def _new_index(self):  # type: ignore[no-untyped-def]
        return _core.Evt2Index()

    def _extend(self, chunk: np.ndarray) -> None:
        self._index.extend(chunk)

    _decode = staticmethod(_core.evt2_read)

    def _payload(self, start: int, n: int) -> np.ndarray:
        """The ``n`` payload bytes from ``start``, read into the kept buffer (under the lock); a
        file that ends first was cut since it was opened."""
        if self._file is None:
            raise ValueError(f"{self.path}: the recording is closed")
        if len(self._buf) < n:
            self._buf = np.empty(max(n, min(2 * len(self._buf), INDEX_CHUNK)), np.uint8)
        view, done = memoryview(self._buf)[:n], 0
        at = self.header.header_bytes + start
        while done < n:
            # At an explicit offset: a process forked after opening shares the descriptor's
            # position, which a seek then a read would race for (Windows has no preadv, nor fork).
            if _PREADV:
                got = os.preadv(self._file.fileno(), [view[done:]], at + done)
            else:
                self._file.seek(at + done)
                got = self._file.readinto(view[done:])
            if not got:
                end = self.header.header_bytes + start + done
                raise TruncatedFileError(self.path, f"the file ends at byte {end}, inside the payload it had when opened "
                                                    f"({self.header.header_bytes + self.header.payload_bytes} bytes): "
                                                    "it was cut while open; reopen it")
            done += got
        return self._buf[:n]

    def time_range(self) -> Optional[Tuple[int, int]]:
        if not self.n_events:
            return None
        return int(self._index.first_t), int(self._index.last_t)

    def read(self, t0: int, t1: int) -> np.ndarray:
        # EVT 2.0 and 3.0 times stay far below 2^63 µs, so clamping to int64 loses no event.
        lo, hi = max(int(t0), _START), min(int(t1), _END)
        if hi <= lo or not self.n_events:
            return np.zeros(0, EVENT_DTYPE)
        first, start, stop = self._index.span(lo, hi)
        with self._lock:
            chunk = self._payload(start, stop - start)
            try:
                records = self._decode(chunk, self._index, first, lo, hi)
            except ValueError as exc:  # bytes that no longer match the index: rewritten in place
                raise RecordingError(self.path, f"{exc}; reopen it") from None
        return records.view(EVENT_DTYPE)

    def close(self) -> None:
        with self._lock:
            if self._file is not None:
                self._file.close()
                self._file = None
            self._buf = np.zeros(0, np.uint8)
