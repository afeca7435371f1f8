"""A recording on disk: its sensor, its events by time range, and its windows rendered in batches.

``EventRecording`` wraps a source (see ``sources.py``) and adds what every format needs: the
sensor size (stated by the header, else given, never guessed from the events), a check that
every event lies on that sensor and that timestamps never go backwards, the optional global
hot-pixel mask, and window iteration that renders many windows per call of the Rust kernels
(``megaevent.frames.render_table``) while reading only the events those windows cover.

Windows follow ``megaevent.frames.windows``: half-open ``[t_start, t_end)``, starting at the
first event unless ``start_us`` is given, complete windows only unless ``keep_partial``.
"""

from __future__ import annotations

import concurrent.futures
import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterator, List, NamedTuple, Optional, Sequence, Tuple, Union

import numpy as np

from .. import _core
from .. import frames as _frames
from .._checks import DEFAULTS
from .._checks import representation as _representation
from .._checks import sensor as _sensor
from .._checks import time_windows as _window_table
from .._checks import whole as _whole
from .._columns import event_spec
from .._core import EventOutOfBoundsError
from .._numbers import integer as _integer
from ..events import EVENT_DTYPE
from .arrays import ArraySource
from .base import _END, _START, Source, compact
from .errors import PASS_SENSOR_SIZE, SensorSizeError, UnsortedEventsError
from .headers import SensorSize
from .sources import open_source

PathLike = Union[str, Path]
#: Notes on what was assumed (a RAW plugin's sensor size); with no logging set up they go to stderr.
log = logging.getLogger(__name__)
#: When ``batch_size`` is not given, a batch holds at most MAX_BATCH windows, BATCH_BYTES of
#: frames and, at the recording's mean event rate, BATCH_EVENTS events: memory stays bounded
#: (about 2 x (BATCH_EVENTS x 32 B + BATCH_BYTES) with prefetching) whatever the file's length.
#: 2 M events (26 MB of EVT 2.0 records) rather than 8 M: glibc reuses blocks that size, while
#: every larger one is a fresh mapping whose page faults took half a windowed pass
#: (``benches/NOTES.md``).
BATCH_BYTES = 256 << 20
BATCH_EVENTS = 2_000_000
MAX_BATCH = 32


class EventArray(NamedTuple):
    """What :func:`read_events` returns: the events (``EVENT_DTYPE``) and ``(width, height)``."""

    events: np.ndarray
    sensor_size: SensorSize


@dataclass
class FrameBatch:
    """Frames of consecutive windows: ``frames[i]`` renders window ``index[i]`` of the window list."""

    frames: np.ndarray
    index: np.ndarray  # int64 positions in the window list
    t_start: np.ndarray  # int64 µs
    t_end: np.ndarray  # int64 µs (exclusive)
    n_events: np.ndarray  # int64 events in each window (after hot-pixel filtering)

    def __len__(self) -> int:
        return len(self.index)


def regular_windows(first: Optional[int], last: Optional[int], window_us: int, stride_us: Optional[int] = None,
                    start_us: Optional[int] = None, stop_us: Optional[int] = None, keep_partial: bool = False) -> np.ndarray:
    """``(K, 2)`` int64 rows ``(t_start, t_end)``: the rule of :func:`megaevent.frames.windows`
    (window ``k`` starts at ``start + k * stride``; ``start`` defaults to the first timestamp,
    ``stop`` (exclusive) to the last + 1; a window ending after ``stop`` is kept only with
    ``keep_partial``), from the core that applies it to events. An empty recording has windows
    only when both bounds are given."""
    stride = window_us if stride_us is None else stride_us
    rng = None if first is None else (_whole("first", first), _whole("last", last))
    start, stop = (None if v is None else _whole(name, v) for name, v in (("start_us", start_us), ("stop_us", stop_us)))
    return _core.window_times(rng, _whole("window_us", window_us), _whole("stride_us", stride), start, stop, bool(keep_partial))


def frame_nbytes(representation: str, sensor_size: SensorSize, bins: int = DEFAULTS["bins"]) -> int:
    shape, dtype = _core.frame_layout(_representation(representation, bins=bins), *sensor_size)
    return int(np.prod(shape, dtype=object)) * np.dtype(dtype).itemsize


class EventRecording:
    """An event recording, read lazily by time.

    ``sensor_size`` is needed only when the file states none (DAT, text, bare NumPy, DSEC-style
    HDF5); given for a file that states one, it must agree. A Prophesee RAW file without a geometry
    line takes the sensor of its ``plugin_name`` (``headers.PLUGIN_GEOMETRY``, logged as a warning
    of ``megaevent.io.recording``) unless ``sensor_size`` is given.
    ``hot_pixel_filter`` drops the pixels whose event count over the *whole* recording exceeds
    mean + ``hot_pixel_std`` x std of the active pixels (eventcv's rule, counted exactly in one
    pass over the file on first use); ``hot_pixels`` adds a fixed list of ``(x, y)`` pixels to drop
    (the Brisbane re-release ships such lists), as an array or a text file of ``x,y`` lines.
    """

    def __init__(self, path: Union[PathLike, np.ndarray], sensor_size: Optional[Sequence[int]] = None, *,
                 hot_pixel_filter: bool = False, hot_pixel_std: float = 3.0,
                 hot_pixels: Union[None, PathLike, np.ndarray, Sequence[Tuple[int, int]]] = None,
                 time_unit: Optional[str] = None, topic: Optional[str] = None, hdf5_layout: Optional[str] = None,
                 name: Optional[str] = None, _check_array_order: bool = True, _source: Optional[Any] = None) -> None:
        given = None if sensor_size is None else _sensor(sensor_size)
        if _source is not None:  # a source opened elsewhere (a zip member's, see zipped.open_zip_member)
            self.source = _source
        elif isinstance(path, np.ndarray):
            self.source: Source = ArraySource(path)
        else:
            self.source = open_source(Path(path), given, time_unit=time_unit, topic=topic, hdf5_layout=hdf5_layout)
        self.path = self.source.path
        self.name = name or (self.path.name if self.path is not None else "array")
        stated = self.source.sensor_size
        try:
            if stated is not None and given is not None and tuple(stated) != given:
                raise SensorSizeError(self.path, f"the file states a {stated[0]} x {stated[1]} sensor but sensor_size={given} was given")
            size = stated if stated is not None else given
            if size is None and self.source.assumed_size is not None:
                size, why = self.source.assumed_size
                log.warning("%s: %s; %s to use another", self.path, why, PASS_SENSOR_SIZE)
            if size is None:
                raise SensorSizeError(self.path, f"the file states no sensor size; {PASS_SENSOR_SIZE}. "
                                                 "It is not taken from the events: they only bound what fired.")
            try:
                self.sensor_size: SensorSize = _sensor(size)
            except ValueError as exc:  # `given` passed this check above: the size is the file's, damaged
                raise SensorSizeError(self.path, f"the sensor size the file states is unusable ({exc}): the file is damaged") from None
        except BaseException:
            self.source.close()
            raise
        self.hot_pixel_filter = bool(hot_pixel_filter)
        self.hot_pixel_std = float(hot_pixel_std)
        self._fixed_hot = _hot_list(hot_pixels)
        self._mask: Optional[np.ndarray] = None
        self._range: Optional[Tuple[int, int]] = None
        self._range_known = False
        if isinstance(self.source, ArraySource) and _check_array_order:
            _check_sorted(self.path, self.source.events)

    # ------------------------------------------------------------------------------------
    @property
    def format(self) -> str:
        return self.source.format

    @property
    def n_events(self) -> Optional[int]:
        """Events in the file (before hot-pixel filtering), where the format says without a scan."""
        return self.source.n_events

    def time_range(self) -> Optional[Tuple[int, int]]:
        """``(first, last)`` timestamp in µs, or ``None`` for a recording without events."""
        if not self._range_known:
            self._range = self.source.time_range()
            self._range_known = True
        return self._range

    def __enter__(self) -> "EventRecording":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def close(self) -> None:
        self.source.close()

    def __repr__(self) -> str:
        return f"EventRecording({self.name!r}, format={self.format}, sensor_size={self.sensor_size}, n_events={self.n_events})"

    # ------------------------------------------------------------------------------------
    def hot_pixel_mask(self) -> np.ndarray:
        """``(H, W)`` bool: the pixels dropped from every read (the fixed list plus, with
        ``hot_pixel_filter``, the global statistical mask)."""
        if self._mask is None:
            w, h = self.sensor_size
            mask = np.zeros(h * w, bool)
            if self.hot_pixel_filter:
                counts = self.pixel_counts().reshape(-1)
                active = counts[counts > 0].astype(np.float64)
                if len(active):
                    mask |= counts > active.mean() + self.hot_pixel_std * active.std()
            if self._fixed_hot is not None and len(self._fixed_hot):
                xs, ys = self._fixed_hot[:, 0], self._fixed_hot[:, 1]
                bad = (xs < 0) | (xs >= w) | (ys < 0) | (ys >= h)
                if bad.any():
                    i = int(np.flatnonzero(bad)[0])
                    raise SensorSizeError(self.path, f"hot pixel ({xs[i]}, {ys[i]}) lies outside the {w} x {h} sensor")
                mask[ys * w + xs] = True
            self._mask = mask.reshape(h, w)
        return self._mask

    def pixel_counts(self, chunk_events: int = 4_000_000) -> np.ndarray:
        """``(H, W)`` int64 events per pixel over the whole recording (one pass, bounded memory)."""
        w, h = self.sensor_size
        counts = np.zeros(h * w, np.int64)
        for ev in self._iter_chunks(chunk_events):
            self._check_bounds(ev)
            counts += np.bincount(ev["y"].astype(np.int64) * w + ev["x"].astype(np.int64), minlength=h * w)
        return counts.reshape(h, w)

    def _iter_chunks(self, chunk_events: int) -> Iterator[np.ndarray]:
        src = self.source
        if isinstance(src, ArraySource):
            for i in range(0, src.n_events or 0, chunk_events):
                yield src.events[i:i + chunk_events]
            return
        rng = self.time_range()
        if rng is None:
            return
        # By time, in spans sized from the mean rate, so a chunk holds about chunk_events.
        first, last = rng
        n = max(1, src.n_events or 1)
        step = max(1, int((last - first + 1) * chunk_events / n))
        t = first
        while t <= last:
            yield src.read(t, min(t + step, _END))  # the last chunk may reach past int64: it reads to the end
            t += step

    # ------------------------------------------------------------------------------------
    def _check_bounds(self, ev: np.ndarray) -> None:
        if not len(ev):
            return
        w, h = self.sensor_size
        if int(ev["x"].max()) >= w or int(ev["y"].max()) >= h:
            i = int(np.flatnonzero((ev["x"] >= w) | (ev["y"] >= h))[0])
            raise SensorSizeError(self.path, f"an event at t={int(ev['t'][i])} µs (x={int(ev['x'][i])}, y={int(ev['y'][i])}) lies outside "
                                             f"the {w} x {h} sensor; the sensor size is wrong for this file")

    def _filtered(self, ev: np.ndarray, check_bounds: bool = True) -> np.ndarray:
        filtering = self.hot_pixel_filter or self._fixed_hot is not None
        if check_bounds or filtering:  # the mask lookup needs coordinates on the sensor
            self._check_bounds(ev)
        if filtering:
            mask = self.hot_pixel_mask()
            if mask.any() and len(ev):
                w = self.sensor_size[0]
                ev = ev[~mask.reshape(-1)[ev["y"].astype(np.int64) * w + ev["x"].astype(np.int64)]]
        return ev

    def read_raw(self, t_start: Optional[int] = None, t_end: Optional[int] = None, *, check_bounds: bool = True) -> np.ndarray:
        """Events with ``t_start <= t < t_end`` in the source's own record layout (no copy where
        the source allows), checked and hot-pixel filtered. ``check_bounds=False`` leaves the
        sensor check to the renderer, which makes it anyway."""
        # No bound reads every event, whatever its timestamp (the sources read the int64 extremes
        # as "from the start" / "to the end"); given bounds past them are clamped to them.
        t0 = _START if t_start is None else max(int(t_start), _START)
        t1 = _END if t_end is None else min(int(t_end), _END)
        ev = self.source.read(t0, t1)
        _check_sorted(self.path, ev)
        return self._filtered(ev, check_bounds)

    def read(self, t_start: Optional[int] = None, t_end: Optional[int] = None) -> np.ndarray:
        """Events with ``t_start <= t < t_end`` (default: all) as ``EVENT_DTYPE``."""
        return compact(self.read_raw(t_start, t_end))

    # ------------------------------------------------------------------------------------
    def windows(self, window_us: int = 50_000, stride_us: Optional[int] = None, start_us: Optional[int] = None,
                stop_us: Optional[int] = None, keep_partial: bool = False) -> np.ndarray:
        """``(K, 2)`` int64 rows ``(t_start, t_end)`` of this recording (see :func:`regular_windows`)."""
        rng = self.time_range()
        first, last = (None, None) if rng is None else rng
        return regular_windows(first, last, window_us, stride_us, start_us, stop_us, keep_partial)

    def iter_windows(self, window_us: int = 50_000, representation: str = "accumulate", *,
                     windows: Optional[np.ndarray] = None, stride_us: Optional[int] = None, start_us: Optional[int] = None,
                     stop_us: Optional[int] = None, keep_partial: bool = False, batch_size: Optional[int] = None,
                     prefetch: bool = True, percentile: float = DEFAULTS["percentile"],
                     max_window_ms: float = DEFAULTS["max_window_ms"], bins: int = DEFAULTS["bins"],
                     tau_us: float = DEFAULTS["tau_us"]) -> Iterator[FrameBatch]:
        """Renders windows in batches. ``windows`` is any ``(K, 2)`` ``(t_start, t_end)`` table
        sorted by start (overlapping or sparse); without it, the regular windows of ``window_us``.
        Each batch reads only the events its windows cover (merged into contiguous spans) and
        renders them with one ``render_table`` call; frame ``k`` equals
        ``megaevent.frames.render(events of window k, ..., t_end=window end)``. With
        ``prefetch`` the next batch is read while the current one renders (the kernels release
        the GIL). An empty window renders as the representation's empty frame."""
        # Checked before any reading: a zero bin count would divide by zero sizing the batches.
        _representation(representation, percentile, max_window_ms, bins, tau_us)
        if batch_size is not None and not (_integer(batch_size) or 0) >= 1:
            raise ValueError(f"batch_size must be a positive whole number, got {batch_size!r}")
        cut = None
        if windows is None:
            windows = self.windows(window_us, stride_us, start_us, stop_us, keep_partial)
            cut = stop_us if keep_partial else None
        windows = _window_table(windows)
        batch_size = self._default_batch(windows, representation, bins) if batch_size is None else int(batch_size)
        params = dict(percentile=percentile, max_window_ms=max_window_ms, bins=bins, tau_us=tau_us)
        bounds = list(range(0, len(windows), batch_size))

        def load(b: int) -> Tuple[np.ndarray, np.ndarray]:
            return self._batch_events(windows[b:b + batch_size], cut)

        if not prefetch or len(bounds) < 2:
            for b in bounds:
                yield self._render(windows, b, batch_size, load(b), representation, params)
            return
        with concurrent.futures.ThreadPoolExecutor(max_workers=1) as pool:
            pending = pool.submit(load, bounds[0])
            for k, b in enumerate(bounds):
                loaded = pending.result()
                if k + 1 < len(bounds):
                    pending = pool.submit(load, bounds[k + 1])
                yield self._render(windows, b, batch_size, loaded, representation, params)

    def _default_batch(self, windows: np.ndarray, representation: str, bins: int) -> int:
        size = min(MAX_BATCH, BATCH_BYTES // frame_nbytes(representation, self.sensor_size, bins))
        rng, n = self.time_range(), self.n_events
        if rng is not None and n and len(windows):
            rate = n / max(1, rng[1] - rng[0] + 1)  # events per µs
            per_window = rate * float(np.mean(windows[:, 1] - windows[:, 0]))
            size = min(size, int(BATCH_EVENTS // max(per_window, 1.0)))
        return int(max(1, size))

    def _batch_events(self, wins: np.ndarray, cut: Optional[int]) -> Tuple[np.ndarray, np.ndarray]:
        """Events covering a batch of windows, and its ``(B, 4)`` render table."""
        ends = wins[:, 1] if cut is None else np.minimum(wins[:, 1], cut)
        # Merge the windows into contiguous spans; each span is read once.
        spans: List[Tuple[int, int, int, int]] = []  # (t0, t1, first window, last window + 1)
        for i in range(len(wins)):
            s, e = int(wins[i, 0]), int(ends[i])
            if spans and s <= spans[-1][1]:
                t0, t1, a, _ = spans[-1]
                spans[-1] = (t0, max(t1, e), a, i + 1)
            else:
                spans.append((s, e, i, i + 1))
        parts, table = [], np.empty((len(wins), 4), np.int64)
        offset = 0
        for t0, t1, a, b in spans:
            ev = self.read_raw(t0, t1, check_bounds=False)
            table[a:b, 0] = offset + _search_sorted(ev, wins[a:b, 0])
            table[a:b, 1] = offset + _search_sorted(ev, ends[a:b])
            parts.append(ev)
            offset += len(ev)
        table[:, 2:] = wins
        events = parts[0] if len(parts) == 1 else (np.concatenate(parts) if parts else np.zeros(0, EVENT_DTYPE))
        return events, table

    def _render(self, windows: np.ndarray, b: int, batch_size: int, loaded: Tuple[np.ndarray, np.ndarray],
                representation: str, params: dict) -> FrameBatch:
        events, table = loaded
        try:
            frames = _frames.render_table(events, self.sensor_size, table, representation, **params)  # type: ignore[arg-type]
        except EventOutOfBoundsError as exc:  # the renderer's sensor check; say which file and when
            raise SensorSizeError(self.path, f"an event at t={int(events['t'][exc.index])} µs (x={exc.x}, y={exc.y}) lies outside the "
                                             f"{exc.width} x {exc.height} sensor; the sensor size is wrong for this file") from None
        idx = np.arange(b, b + len(table), dtype=np.int64)
        return FrameBatch(frames, idx, table[:, 2].copy(), table[:, 3].copy(), table[:, 1] - table[:, 0])

    def render_windows(self, window_us: int = 50_000, representation: str = "accumulate", **kwargs: Any) -> np.ndarray:
        """All frames of :meth:`iter_windows` stacked (for recordings whose frames fit in memory)."""
        batches = [fb.frames for fb in self.iter_windows(window_us, representation, **kwargs)]
        if batches:
            return np.concatenate(batches)
        empty = _frames.render_table(np.zeros(0, EVENT_DTYPE), self.sensor_size, np.zeros((0, 4), np.int64), representation)  # type: ignore[arg-type]
        return empty


def _hot_list(hot: Union[None, PathLike, np.ndarray, Sequence[Tuple[int, int]]]) -> Optional[np.ndarray]:
    if hot is None:
        return None
    if isinstance(hot, (str, Path)):
        path = Path(hot)
        if not path.is_file():
            raise FileNotFoundError(f"{path}: hot-pixel list not found")
        rows = [ln.replace(",", " ").split() for ln in path.read_text().splitlines()]
        arr = np.array([[int(float(r[0])), int(float(r[1]))] for r in rows if len(r) >= 2 and not r[0].startswith("#")], np.int64)
        return arr.reshape(-1, 2)
    arr = np.asarray(hot, dtype=np.int64)
    if arr.size == 0:
        return arr.reshape(0, 2)
    if arr.ndim != 2 or arr.shape[1] != 2:
        raise ValueError(f"hot_pixels must be (K, 2) rows of (x, y), got shape {arr.shape}")
    return arr


def _time_spec(events: np.ndarray) -> Optional[Any]:
    """The core's view of a structured array's ``t`` (no copy), or None where only NumPy compares
    it exactly: uint64 times that end at or past 2^63 - 1, which the core saturates (were they
    sorted as saturated, a last time below it bounds them all)."""
    t = events["t"]
    if t.dtype == np.uint64 and len(t) and int(t[-1]) >= _END:
        return None
    return event_spec(events, need_time=True)[2]


def _check_sorted(path: Optional[Path], events: np.ndarray) -> None:
    """An error at the first timestamp that goes backwards. The core reads the field in place:
    NumPy's ``t[1:] < t[:-1]`` on a strided field made two temporaries a read."""
    t = events["t"]
    if len(t) < 2:
        return
    spec = _time_spec(events)
    if spec is not None:
        first = _core.first_unsorted(spec)
    else:
        back = np.flatnonzero(t[1:] < t[:-1])
        first = int(back[0]) + 1 if len(back) else None
    if first is not None:
        i = int(first)
        raise UnsortedEventsError(path, f"timestamps go backwards at event {i} of the read (t={int(t[i])} µs after "
                                        f"{int(t[i - 1])} µs); windows need time-sorted events. read_events(..., sort=True) "
                                        "sorts a recording that fits in memory")


def _search_sorted(events: np.ndarray, values: np.ndarray) -> np.ndarray:
    """``np.searchsorted(events["t"], values, side="left")`` of sorted events, found in place
    (NumPy copies a strided field first: most of a windowed pass over a recording)."""
    spec = _time_spec(events)
    if spec is None:
        return np.searchsorted(events["t"], values, side="left")
    return _core.search_sorted(spec, np.ascontiguousarray(values, dtype=np.int64))


def open_recording(path: Union[PathLike, np.ndarray], sensor_size: Optional[Sequence[int]] = None, **kwargs: Any) -> EventRecording:
    """:class:`EventRecording` of a file (format chosen by extension) or of an event array."""
    return EventRecording(path, sensor_size, **kwargs)


def read_events(path: Union[PathLike, np.ndarray], sensor_size: Optional[Sequence[int]] = None, *,
                t_start: Optional[int] = None, t_end: Optional[int] = None, sort: bool = False, **kwargs: Any) -> EventArray:
    """Reads a recording (or the part ``t_start <= t < t_end``) into memory.

    Returns ``(events, sensor_size)``: a structured array with fields ``x, y, t, p``
    (:data:`megaevent.events.EVENT_DTYPE`: ``t`` in µs, ``p`` 1 = ON) and ``(width, height)``,
    from the header where the file states it, else from ``sensor_size``, else from a RAW file's
    plugin (an error when none says). ``sort=True`` stable-sorts events whose timestamps go
    backwards instead of raising.
    Keyword arguments go to :class:`EventRecording` (``hot_pixel_filter``, ``time_unit``, ...)."""
    with EventRecording(path, sensor_size, _check_array_order=not sort, **kwargs) as rec:
        if not sort:
            return EventArray(rec.read(t_start, t_end), rec.sensor_size)
        src = rec.source
        ev = compact(rec._filtered(src.events if isinstance(src, ArraySource) else src.read(_START, _END)))
        ev = ev[np.argsort(ev["t"], kind="stable")]
        t = ev["t"]
        lo = 0 if t_start is None or int(t_start) <= _START else int(np.searchsorted(t, int(t_start)))
        hi = len(ev) if t_end is None or int(t_end) >= _END else int(np.searchsorted(t, int(t_end)))
        return EventArray(ev[lo:max(lo, hi)], rec.sensor_size)


def iter_windows(path: Union[PathLike, np.ndarray, EventRecording], window_us: int = 50_000, representation: str = "accumulate",
                 *, sensor_size: Optional[Sequence[int]] = None, **kwargs: Any) -> Iterator[FrameBatch]:
    """:meth:`EventRecording.iter_windows` of a path, array or open recording. Recording options
    (``hot_pixel_filter``, ``time_unit``, ...) and window options may be mixed in ``kwargs``."""
    rec_keys = {"hot_pixel_filter", "hot_pixel_std", "hot_pixels", "time_unit", "topic", "hdf5_layout", "name"}
    rec_kw = {k: kwargs.pop(k) for k in list(kwargs) if k in rec_keys}
    if isinstance(path, EventRecording):
        yield from path.iter_windows(window_us, representation, **kwargs)
        return
    with EventRecording(path, sensor_size, **rec_kw) as rec:
        yield from rec.iter_windows(window_us, representation, **kwargs)
