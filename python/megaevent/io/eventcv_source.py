"""The source that decodes through eventcv: Prophesee EVT 3.0 and DAT, AEDAT 4.0, text, and the
EVT payloads of ROS bags (spooled to a file first, see :mod:`megaevent.io.rosbag`).

EVT 3.0 is read lazily through eventcv's sparse byte/time index; eventcv reads AEDAT 4.0 and DAT
files whole when they are opened.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, List, Optional, Tuple

import numpy as np

from .base import _END, _START, Source
from .errors import RecordingError
from .headers import SensorSize

#: eventcv's ``(N, 4)`` uint64 rows ``x, y, t, p`` seen as records, without a copy.
ECV_DTYPE = np.dtype({"names": ["x", "y", "t", "p"], "formats": ["<u8", "<u8", "<i8", "<u8"],
                      "offsets": [0, 8, 16, 24], "itemsize": 32})


class EventcvSource(Source):
    """Decoding through eventcv. The sensor size handed to eventcv is the format's coordinate
    range, never the assumed sensor: eventcv drops events outside a given size without a word,
    so the check against the real sensor is made on the decoded events instead."""

    # The largest coordinates each encoding can carry.
    _BOUNDS = {"evt2": (2048, 2048), "evt3": (2048, 2048), "dat": (16384, 16384), "aedat4": (32768, 32768), "text": (65536, 65536)}

    def __init__(self, path: Path, fmt: str, stated: Optional[SensorSize], *, bound: Optional[SensorSize] = None,
                 n_events: Optional[int] = None, open_as: Optional[Path] = None, **options: Any) -> None:
        import eventcv

        self.path, self.format, self.sensor_size = path, fmt, stated
        bound = bound or self._BOUNDS.get(fmt)
        try:
            self._reader = eventcv.open(str(open_as or path), sensor_size=bound, **options)
        except (ValueError, OSError, RuntimeError) as exc:
            raise RecordingError(path, f"eventcv could not open it as {fmt}: {exc}") from None
        self.n_events = int(self._reader.n_events) if n_events is None else n_events
        self._last: Optional[int] = None
        self._cleanup: Optional[Any] = None  # removes what was made for eventcv to open (see open_aedat4)

    def time_range(self) -> Optional[Tuple[int, int]]:
        if not self.n_events:
            return None
        first, last = self._reader.time_span("us")
        return int(first), int(last)

    #: How far past ``t1`` a range read first asks eventcv for (µs); doubled until the read is proven whole.
    _MARGIN_US = 256

    def _slice(self, t0: int, t1: int) -> np.ndarray:
        """eventcv's ``[t0, t1)``, the bounds clamped to int64 (eventcv's type). They are always
        given: eventcv's omitted end is not the end of the file (it drops the events of the last
        TIME words of an EVT 3.0 file), while ``t1_us`` = the int64 maximum reads them all."""
        try:
            rows = self._reader.slice(t0_us=int(max(t0, _START)), t1_us=int(min(t1, _END))).numpy()
        except (ValueError, RuntimeError, OSError) as exc:  # eventcv's words for a damaged packet
            raise RecordingError(self.path, f"eventcv could not decode events {t0}..{t1} µs: {exc}; the file is damaged") from None
        if rows.ndim != 2 or rows.shape[1] != 4 or rows.dtype != np.uint64:
            raise RecordingError(self.path, f"eventcv returned {rows.dtype} {rows.shape}, not (N, 4) uint64 rows")
        return np.ascontiguousarray(rows).view(ECV_DTYPE).reshape(-1)

    def read(self, t0: int, t1: int) -> np.ndarray:
        if t1 <= t0 or not self.n_events:
            return np.zeros(0, ECV_DTYPE)
        # eventcv's slice stops at the first TIME word >= its end, and EVT 3.0 TIME_LOW may step
        # back after it, so events just before the end can be lost. Ask for more and keep the read
        # only once it holds an event at or past t1: in a time-sorted stream (checked on every read)
        # nothing after that event is earlier than t1. A read reaching past the last event asks to
        # the end of the file, where eventcv has nothing to stop at.
        if self._last is None:
            self._last = self.time_range()[1]  # type: ignore[index]
        margin = self._MARGIN_US
        while True:
            # Python integers: t1 + margin cannot overflow; past the last event (or past int64) the
            # read goes to the end of the file (_END), as it does for t1 == _END itself.
            stop = _END if t1 + margin > min(self._last, _END) else t1 + margin
            ev = self._slice(t0, stop)
            t = ev["t"]
            if stop >= _END or (len(t) and t[-1] >= t1):
                break
            margin *= 2
        if t1 >= _END:
            return ev
        i = int(np.searchsorted(t, t1, side="left"))
        if i < len(t) and bool((t[i:] < t1).any()):  # unsorted: keep through the last early event, so the order check sees it
            i = int(np.flatnonzero(t < t1)[-1]) + 1
        return ev[:i]

    def read_frames(self, t0: int, t1: int) -> List[Tuple[int, Any]]:
        """eventcv's ``[(t_us, EventFrame), ...]`` of the intensity frames in ``[t0, t1)`` (AEDAT 4.0 carries them)."""
        return list(self._reader.read_frames(t0_us=int(max(t0, 0)), t1_us=int(min(t1, _END))))

    def close(self) -> None:
        if self._cleanup is not None:
            self._cleanup()

