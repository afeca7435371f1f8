"""Event frames: the representations of ``docs/representations.md``, rendered by the Rust core.

``sensor_size`` is ``(width, height)``; tonic's ``(width, height, polarities)`` is accepted too,
with 1 or 2 polarities (frames always tell ON from OFF). Events are a structured array (or a mapping)
with fields ``x, y, t, p``; ``p > 0`` is ON, so bool, 0/1 and -1/+1 polarities all work.
Events off the sensor raise ``ValueError`` naming the event; nothing is silently dropped.

Windows are half-open ``[t_start, t_end)``. By default they start at the first event and only
complete windows are kept (the trailing partial window is dropped; ``keep_partial=True`` keeps it),
so every frame spans the same time.
"""

from __future__ import annotations

from typing import Literal, Optional, Sequence

import numpy as np

from . import _core
from ._checks import DEFAULTS, NEEDS_TIME, REPRESENTATIONS
from ._checks import render_table as _table
from ._checks import representation as _representation
from ._checks import sensor as _sensor
from ._checks import whole as _whole
from ._columns import EventsLike, event_spec

# For type checkers, which need the names written out; a test holds them equal to REPRESENTATIONS.
Representation = Literal["accumulate", "countmask", "histogram", "timesurface", "voxel", "exp_timesurface"]
_P, _MS, _BINS, _TAU = DEFAULTS["percentile"], DEFAULTS["max_window_ms"], DEFAULTS["bins"], DEFAULTS["tau_us"]


def windows(
    events: EventsLike,
    window_us: int = 50_000,
    stride_us: Optional[int] = None,
    start_us: Optional[int] = None,
    stop_us: Optional[int] = None,
    keep_partial: bool = False,
) -> np.ndarray:
    """Fixed windows of a time-sorted stream as ``(K, 4)`` int64 rows ``(begin, end, t_start, t_end)``.

    ``events[begin:end]`` are the events with ``t_start <= t < t_end``. ``start_us`` defaults to
    the first timestamp and ``stop_us`` (exclusive) to the last + 1; both are needed for an empty
    stream to have windows. Unsorted timestamps raise ``ValueError`` naming the first offender.
    """
    t = event_spec(events, need_time=True)[2]
    stride = window_us if stride_us is None else stride_us
    start, stop = (None if v is None else _whole(name, v) for name, v in (("start_us", start_us), ("stop_us", stop_us)))
    return _core.window_table(t, _whole("window_us", window_us), _whole("stride_us", stride), start, stop, bool(keep_partial))


def render(
    events: EventsLike,
    sensor_size: Sequence[int],
    representation: Representation = "accumulate",
    *,
    percentile: float = _P,
    max_window_ms: float = _MS,
    bins: int = _BINS,
    tau_us: float = _TAU,
    t_end: Optional[int] = None,
) -> np.ndarray:
    """One frame from all ``events``. ``t_end`` (exclusive end of the window, from which the time
    surfaces measure ages) defaults to the largest timestamp + 1.

    Shapes and types: accumulate, countmask ``(H, W, 3)`` uint8; histogram ``(2, H, W)`` uint32
    ``[ON, OFF]``; timesurface ``(10, H, W)`` float32 (OFF channels first); voxel
    ``(bins, H, W)`` float32; exp_timesurface ``(2, H, W)`` float32 ``[ON, OFF]``.
    """
    rep = _representation(representation, percentile, max_window_ms, bins, tau_us)
    width, height = _sensor(sensor_size)
    spec = event_spec(events, need_time=representation in NEEDS_TIME)
    return _core.render_frame(spec, width, height, rep, None if t_end is None else _whole("t_end", t_end))


def accumulate(events: EventsLike, sensor_size: Sequence[int], percentile: float = _P) -> np.ndarray:
    """Red/blue on white, ``(H, W, 3)`` uint8, each polarity normalised by its own percentile
    of non-zero counts (EventCV's ``redblue``). An empty stream gives an all-white frame."""
    return render(events, sensor_size, "accumulate", percentile=percentile)


def countmask(events: EventsLike, sensor_size: Sequence[int], percentile: float = _P) -> np.ndarray:
    """Paper Eq. 1 (EventCV's ``countmask``): joint percentile, G marks any event, black background."""
    return render(events, sensor_size, "countmask", percentile=percentile)


def histogram(events: EventsLike, sensor_size: Sequence[int]) -> np.ndarray:
    """Per-pixel counts ``(2, H, W)`` uint32, ``[ON, OFF]``."""
    return render(events, sensor_size, "histogram")


def time_surface(events: EventsLike, sensor_size: Sequence[int], max_window_ms: float = _MS, t_end: Optional[int] = None) -> np.ndarray:
    """EventGeM's 10-channel linear time surface ``(10, H, W)`` float32."""
    return render(events, sensor_size, "timesurface", max_window_ms=max_window_ms, t_end=t_end)


def voxel_grid(events: EventsLike, sensor_size: Sequence[int], bins: int = _BINS) -> np.ndarray:
    """Voxel grid ``(bins, H, W)`` float32, bilinear in time between the first and last event."""
    return render(events, sensor_size, "voxel", bins=bins)


def exp_time_surface(events: EventsLike, sensor_size: Sequence[int], tau_us: float = _TAU, t_end: Optional[int] = None) -> np.ndarray:
    """Exponential time surface ``(2, H, W)`` float32 ``[ON, OFF]`` of the latest event per pixel."""
    return render(events, sensor_size, "exp_timesurface", tau_us=tau_us, t_end=t_end)


def render_table(
    events: EventsLike,
    sensor_size: Sequence[int],
    table: np.ndarray,
    representation: Representation = "accumulate",
    *,
    percentile: float = _P,
    max_window_ms: float = _MS,
    bins: int = _BINS,
    tau_us: float = _TAU,
) -> np.ndarray:
    """Renders the windows of a ``(K, 4)`` table from :func:`windows` (or any table of
    ``(begin, end, t_start, t_end)`` rows), parallel over windows, stacked as ``(K, *frame)``."""
    rep = _representation(representation, percentile, max_window_ms, bins, tau_us)
    width, height = _sensor(sensor_size)
    spec = event_spec(events, need_time=representation in NEEDS_TIME)
    return _core.render_table(spec, width, height, _table(table).reshape(-1), rep)


def render_windows(
    events: EventsLike,
    sensor_size: Sequence[int],
    window_us: int = 50_000,
    representation: Representation = "accumulate",
    *,
    stride_us: Optional[int] = None,
    keep_partial: bool = False,
    percentile: float = _P,
    max_window_ms: float = _MS,
    bins: int = _BINS,
    tau_us: float = _TAU,
) -> np.ndarray:
    """One frame per window of ``window_us`` (see :func:`windows`), stacked on a new first axis.
    Frame ``k`` equals :func:`render` of that window's events with ``t_end`` = the window end."""
    table = windows(events, window_us, stride_us, keep_partial=keep_partial)
    return render_table(events, sensor_size, table, representation, percentile=percentile,
                        max_window_ms=max_window_ms, bins=bins, tau_us=tau_us)


__all__ = ["DEFAULTS", "REPRESENTATIONS", "Representation", "accumulate", "countmask", "exp_time_surface", "histogram", "render", "render_table", "render_windows", "time_surface", "voxel_grid", "windows"]
