"""Parquet event files (columns ``t, x, y, p``), read with pyarrow row group by row group."""

from __future__ import annotations

from pathlib import Path
from typing import Dict, Optional, Sequence, Tuple

import numpy as np

from ..events import EVENT_DTYPE
from .base import _END, _START, Source, checked_unit, structured, to_us
from .errors import RecordingError, TruncatedFileError, UnsortedEventsError, UnsupportedFormatError


class ParquetSource(Source):
    """Columns ``t, x, y, p`` of a Parquet file (the Brisbane-Event-VPR release on HuggingFace:
    a pandas frame of tonic's DAVIS reading written by fastparquet, ``t`` in absolute µs), read
    with pyarrow row group by row group. The first and last timestamp of every row group (its
    statistics, else read once from the ``t`` column alone) index the file, so a read decodes
    only the row groups that overlap ``[t0, t1)``, and the last two decoded are kept for the
    windows that follow: memory is bounded by the row groups, not the file. Timestamps must be sorted (checked across row groups here, within them by the
    recording)."""

    _COLUMNS = ("x", "y", "t", "p")

    def __init__(self, path: Path, time_unit: Optional[str] = None) -> None:
        try:
            import pyarrow.parquet as pq
        except ImportError:
            raise RecordingError(path, "reading Parquet needs the pyarrow package: pip install 'megaevent[io]'") from None
        self.path, self.format = path, "parquet"
        try:
            self._file = pq.ParquetFile(path)
        except Exception as exc:  # pyarrow raises ArrowInvalid / OSError for a damaged file
            raise TruncatedFileError(path, f"pyarrow cannot open it as Parquet ({exc}); the file is truncated or not Parquet") from None
        names = list(self._file.schema_arrow.names)
        missing = [c for c in self._COLUMNS if c not in names]
        if missing:
            raise UnsupportedFormatError(path, f"no column(s) {missing}; event Parquet files need columns t, x, y, p, and this one "
                                               f"has {names}")
        t_type = self._file.schema_arrow.field("t").type
        if not (str(t_type).startswith(("int", "uint"))):
            raise UnsupportedFormatError(path, f"column t is {t_type}; events need integer timestamps (µs)")
        self.time_unit = checked_unit(time_unit or "us")
        md = self._file.metadata
        self.n_events = int(md.num_rows)
        self._groups = [g for g in range(md.num_row_groups) if md.row_group(g).num_rows > 0]
        t_col = names.index("t")
        firsts, lasts = [], []
        for g in self._groups:
            stats = md.row_group(g).column(t_col).statistics
            if stats is not None and stats.has_min_max:
                lo, hi = int(stats.min), int(stats.max)
            else:  # no statistics written: one pass over the t column alone
                t = self._read_groups([g], ["t"])["t"]
                lo, hi = int(t.min()), int(t.max())
            firsts.append(lo)
            lasts.append(hi)
        self._first = np.array(firsts, np.int64)
        self._last = np.array(lasts, np.int64)
        if len(self._first) > 1 and np.any(self._first[1:] < self._last[:-1]):
            g = int(np.flatnonzero(self._first[1:] < self._last[:-1])[0])
            raise UnsortedEventsError(path, f"row group {self._groups[g + 1]} starts at t={self._first[g + 1]} before row group "
                                            f"{self._groups[g]} ends (t={self._last[g]}); events must be sorted by t")
        self.sensor_size = None  # the columns say nothing of the sensor
        self._decoded: Dict[int, Dict[str, np.ndarray]] = {}  # row group -> columns, the last two decoded

    #: Row groups kept decoded: fastparquet writes up to 50 M rows a group, so windows read one
    #: after another must not decode their group again each time; two cover a window across a boundary.
    KEEP_GROUPS = 2

    def _group(self, g: int) -> Dict[str, np.ndarray]:
        cols = self._decoded.pop(g, None)
        if cols is None:
            cols = self._read_groups([self._groups[g]], self._COLUMNS)
            cols["t"] = self._to_us(cols["t"])
        self._decoded[g] = cols
        while len(self._decoded) > self.KEEP_GROUPS:
            self._decoded.pop(next(iter(self._decoded)))
        return cols

    def _read_groups(self, groups: Sequence[int], columns: Sequence[str]) -> Dict[str, np.ndarray]:
        try:
            table = self._file.read_row_groups(list(groups), columns=list(columns))
        except Exception as exc:
            raise TruncatedFileError(self.path, f"reading row groups {list(groups)} failed ({exc}); the file is damaged") from None
        return {c: table.column(c).to_numpy() for c in columns}

    def _to_us(self, t: np.ndarray) -> np.ndarray:
        return to_us(t, self.time_unit)

    def time_range(self) -> Optional[Tuple[int, int]]:
        if not self.n_events:
            return None
        return int(self._to_us(self._first[:1])[0]), int(self._to_us(self._last[-1:])[0])

    def read(self, t0: int, t1: int) -> np.ndarray:
        if t1 <= t0 or not self.n_events:
            return np.zeros(0, EVENT_DTYPE)
        first, last = self._to_us(self._first), self._to_us(self._last)
        g0 = 0 if t0 <= _START else int(np.searchsorted(last, t0, side="left"))
        g1 = len(first) if t1 >= _END else int(np.searchsorted(first, t1, side="left"))
        if g0 >= g1:
            return np.zeros(0, EVENT_DTYPE)
        if g1 - g0 <= self.KEEP_GROUPS:
            parts = [self._group(g) for g in range(g0, g1)]
            cols = {k: np.concatenate([c[k] for c in parts]) if len(parts) > 1 else parts[0][k] for k in self._COLUMNS}
        else:  # a long read: decoded once, not kept
            cols = self._read_groups(self._groups[g0:g1], self._COLUMNS)
            cols["t"] = self._to_us(cols["t"])
        t = cols["t"]
        i0 = 0 if t0 <= _START else int(np.searchsorted(t, t0, side="left"))
        i1 = len(t) if t1 >= _END else int(np.searchsorted(t, t1, side="left"))
        return structured({k: v[i0:max(i0, i1)] for k, v in cols.items()})

    def close(self) -> None:
        self._decoded.clear()
        getattr(self._file, "close", lambda: None)()  # ParquetFile.close arrived in pyarrow 12

