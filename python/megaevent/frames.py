"""Event frames: the representations of brief §3, rendered by the Rust core.

``sensor_size`` is ``(width, height)``; tonic's ``(width, height, polarities)`` is accepted too,
with 1 or 2 polarities (frames always tell ON from OFF). Events are a structured array (or a mapping)
with fields ``x, y, t, p``; ``p > 0`` is ON, so bool, 0/1 and -1/+1 polarities all work.
Events off the sensor raise ``ValueError`` naming the event; nothing is silently dropped.

Windows are half-open ``[t_start, t_end)``. By default they start at the first event and only
complete windows are kept (the trailing partial window is dropped; ``keep_partial=True`` keeps it),
so every frame spans the same time.
"""

from __future__ import annotations

from typing import Literal, Optional, Sequence, Tuple

import numpy as np

from . import _core
from ._columns import EventsLike, event_spec
from ._numbers import integer as _integer
from ._numbers import not_whole

Representation = Literal["accumulate", "countmask", "histogram", "timesurface", "voxel", "exp_timesurface"]
REPRESENTATIONS: Tuple[str, ...] = ("accumulate", "countmask", "histogram", "timesurface", "voxel", "exp_timesurface")
_NEEDS_TIME = {"timesurface", "voxel", "exp_timesurface"}

#: Default parameters of each representation.
DEFAULTS = dict(percentile=99.0, max_window_ms=30.0, bins=5, tau_us=5_000.0)


def _sensor(sensor_size: Sequence[int]) -> Tuple[int, int]:
    try:
        dims = [_integer(v) for v in sensor_size]
    except TypeError:
        dims = []
    if None in dims:
        dims = []
    if len(dims) == 3 and dims[2] in (1, 2):
        dims = dims[:2]  # tonic's (W, H, P)
    if len(dims) != 2:
        raise ValueError(f"sensor_size must be whole numbers (width, height) or tonic's (width, height, 2), got {sensor_size!r}")
    width, height = dims
    if width <= 0 or height <= 0:
        raise ValueError(f"sensor_size must be positive, got {width} x {height}")
    return width, height


def _representation(representation: str, percentile: float, max_window_ms: float, bins: int, tau_us: float) -> Tuple[str, float, float, int, float]:
    """The ``(name, percentile, max_window_ms, bins, tau_us)`` tuple every binding takes."""
    if representation not in REPRESENTATIONS:
        raise ValueError(f"unknown representation {representation!r}; choose one of {REPRESENTATIONS}")
    whole_bins = None if isinstance(bins, bool) else _integer(bins)
    if whole_bins is None or whole_bins < 1:
        raise ValueError(f"bins must be a positive integer, got {bins!r}")
    return representation, float(percentile), float(max_window_ms), whole_bins, float(tau_us)


_INT64 = np.iinfo(np.int64)


def _whole(name: str, value) -> int:
    """`value` as an int64, refusing a fraction rather than truncating it."""
    whole = _integer(value)
    if whole is None or not _INT64.min <= whole <= _INT64.max:
        raise ValueError(f"{name} must be a whole number of microseconds within int64, got {value!r}")
    return whole


def _table(table) -> np.ndarray:
    """A window table as contiguous int64 rows, refusing fractions and values past int64
    rather than truncating or wrapping them."""
    arr = np.asarray(table)
    if arr.ndim != 2 or arr.shape[1] != 4:
        raise ValueError(f"window table must have shape (K, 4), got {arr.shape}")
    if arr.dtype.kind == "i":
        return np.ascontiguousarray(arr, dtype=np.int64)
    if arr.dtype.kind == "f":
        bad = not_whole(arr) | (arr < -(2.0**63)) | (arr >= 2.0**63)
    elif arr.dtype.kind == "u":
        bad = arr > _INT64.max
    else:
        raise ValueError(f"window table must hold integers, got dtype {arr.dtype}")
    if bad.any():
        k, c = np.argwhere(bad)[0]
        raise ValueError(f"window table row {k} column {c} is {arr[k, c].item()!r}, not a whole int64")
    return np.ascontiguousarray(arr, dtype=np.int64)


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
    percentile: float = 99.0,
    max_window_ms: float = 30.0,
    bins: int = 5,
    tau_us: float = 5_000.0,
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
    spec = event_spec(events, need_time=representation in _NEEDS_TIME)
    return _core.render_frame(spec, width, height, rep, None if t_end is None else _whole("t_end", t_end))


def accumulate(events: EventsLike, sensor_size: Sequence[int], percentile: float = 99.0) -> np.ndarray:
    """Red/blue on white, ``(H, W, 3)`` uint8, each polarity normalised by its own percentile
    of non-zero counts (EventCV's ``redblue``). An empty stream gives an all-white frame."""
    return render(events, sensor_size, "accumulate", percentile=percentile)


def countmask(events: EventsLike, sensor_size: Sequence[int], percentile: float = 99.0) -> np.ndarray:
    """Paper Eq. 1 (EventCV's ``countmask``): joint percentile, G marks any event, black background."""
    return render(events, sensor_size, "countmask", percentile=percentile)


def histogram(events: EventsLike, sensor_size: Sequence[int]) -> np.ndarray:
    """Per-pixel counts ``(2, H, W)`` uint32, ``[ON, OFF]``."""
    return render(events, sensor_size, "histogram")


def time_surface(events: EventsLike, sensor_size: Sequence[int], max_window_ms: float = 30.0, t_end: Optional[int] = None) -> np.ndarray:
    """EventGeM's 10-channel linear time surface ``(10, H, W)`` float32."""
    return render(events, sensor_size, "timesurface", max_window_ms=max_window_ms, t_end=t_end)


def voxel_grid(events: EventsLike, sensor_size: Sequence[int], bins: int = 5) -> np.ndarray:
    """Voxel grid ``(bins, H, W)`` float32, bilinear in time between the first and last event."""
    return render(events, sensor_size, "voxel", bins=bins)


def exp_time_surface(events: EventsLike, sensor_size: Sequence[int], tau_us: float = 5_000.0, t_end: Optional[int] = None) -> np.ndarray:
    """Exponential time surface ``(2, H, W)`` float32 ``[ON, OFF]`` of the latest event per pixel."""
    return render(events, sensor_size, "exp_timesurface", tau_us=tau_us, t_end=t_end)


def render_table(
    events: EventsLike,
    sensor_size: Sequence[int],
    table: np.ndarray,
    representation: Representation = "accumulate",
    *,
    percentile: float = 99.0,
    max_window_ms: float = 30.0,
    bins: int = 5,
    tau_us: float = 5_000.0,
) -> np.ndarray:
    """Renders the windows of a ``(K, 4)`` table from :func:`windows` (or any table of
    ``(begin, end, t_start, t_end)`` rows), parallel over windows, stacked as ``(K, *frame)``."""
    rep = _representation(representation, percentile, max_window_ms, bins, tau_us)
    width, height = _sensor(sensor_size)
    spec = event_spec(events, need_time=representation in _NEEDS_TIME)
    return _core.render_table(spec, width, height, _table(table).reshape(-1), rep)


def render_windows(
    events: EventsLike,
    sensor_size: Sequence[int],
    window_us: int = 50_000,
    representation: Representation = "accumulate",
    *,
    stride_us: Optional[int] = None,
    keep_partial: bool = False,
    percentile: float = 99.0,
    max_window_ms: float = 30.0,
    bins: int = 5,
    tau_us: float = 5_000.0,
) -> np.ndarray:
    """One frame per window of ``window_us`` (see :func:`windows`), stacked on a new first axis.
    Frame ``k`` equals :func:`render` of that window's events with ``t_end`` = the window end."""
    table = windows(events, window_us, stride_us, keep_partial=keep_partial)
    return render_table(events, sensor_size, table, representation, percentile=percentile,
                        max_window_ms=max_window_ms, bins=bins, tau_us=tau_us)


__all__ = ["DEFAULTS", "REPRESENTATIONS", "Representation", "accumulate", "countmask", "exp_time_surface", "histogram", "render", "render_table", "render_windows", "time_surface", "voxel_grid", "windows"]
