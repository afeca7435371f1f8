"""What every event source shares: the ``Source`` interface, the read bounds, the time units and
the conversions to :data:`megaevent.events.EVENT_DTYPE`.

A source answers ``time_range()`` (first and last timestamp, µs) and ``read(t0, t1)``: the
events with ``t0 <= t < t1`` as a structured array with fields ``x, y, t, p`` (``t`` in µs,
``p > 0`` ON), in file order. Field types and layout vary by source so that no copy is made
that the renderer does not need (eventcv hands over ``(N, 4)`` uint64 rows, which are viewed,
not converted). ``megaevent.io.EventRecording`` adds validation, hot-pixel filtering and windows.
The sources of each format family are in their own module; :mod:`megaevent.io.sources` picks one
by extension.
"""

from __future__ import annotations

from pathlib import Path
from typing import Dict, Optional, Tuple

import numpy as np

from ..events import EVENT_DTYPE
from .headers import SensorSize

#: ``read(t0, t1)`` bounds meaning "from the start" / "to the end of the recording": the int64
#: extremes. A source reads every event for them, whatever its timestamp, those bounds included
#: (``t1 == _END`` is not an exclusive bound that would drop an event at the int64 maximum), but
#: for eventcv's formats: its slice end is exclusive, so there only an event at exactly the int64
#: maximum is not read.
_START = -(1 << 63)
_END = (1 << 63) - 1

#: Nanoseconds in each time unit a file or a caller may name.
NS_PER_UNIT = {"ns": 1, "us": 1_000, "ms": 1_000_000, "s": 1_000_000_000}


def checked_unit(unit: str) -> str:
    """``unit`` if it is one of :data:`NS_PER_UNIT`, else a ValueError."""
    if unit not in NS_PER_UNIT:
        raise ValueError(f"time_unit must be one of {sorted(NS_PER_UNIT)}, got {unit!r}")
    return unit


def to_us(t: np.ndarray, unit: str) -> np.ndarray:
    """Timestamps in ``unit`` as int64 µs, floored."""
    k = NS_PER_UNIT[unit]
    t = t.astype(np.int64, copy=False)
    return t if k == 1_000 else (t // (1_000 // k) if k < 1_000 else t * (k // 1_000))


def compact(events: np.ndarray) -> np.ndarray:
    """Any structured ``x, y, t, p`` array as :data:`megaevent.events.EVENT_DTYPE` (p 0/1)."""
    if events.dtype == EVENT_DTYPE:
        return events
    out = np.empty(len(events), EVENT_DTYPE)
    out["x"], out["y"], out["t"] = events["x"], events["y"], events["t"]
    out["p"] = events["p"] > 0
    return out


def structured(columns: Dict[str, np.ndarray]) -> np.ndarray:
    """Columns ``x, y, t, p`` of one length as :data:`megaevent.events.EVENT_DTYPE` (p 0/1)."""
    n = {len(v) for v in columns.values()}
    if len(n) != 1:
        raise ValueError(f"x, y, t, p have different lengths: { {k: len(v) for k, v in columns.items()} }")
    out = np.empty(n.pop(), EVENT_DTYPE)
    for k in ("x", "y", "t"):
        out[k] = columns[k]
    out["p"] = np.asarray(columns["p"]) > 0
    return out


class Source:
    """Base of the sources; subclasses set the attributes and implement ``read``."""

    path: Optional[Path] = None
    format: str = ""
    sensor_size: Optional[SensorSize] = None  # stated by the file, or None
    #: ``(size, why)`` taken where neither the file states a size nor one is given (a RAW file's plugin)
    assumed_size: Optional[Tuple[SensorSize, str]] = None
    n_events: Optional[int] = None

    def time_range(self) -> Optional[Tuple[int, int]]:
        raise NotImplementedError

    def read(self, t0: int, t1: int) -> np.ndarray:
        raise NotImplementedError

    def close(self) -> None:
        pass

