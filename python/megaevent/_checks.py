"""The argument checks every public function shares: sensor sizes, representations, whole
numbers of microseconds and window tables. Each raises ``ValueError`` naming the argument."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence, Tuple

import numpy as np

from . import _core
from ._numbers import integer, not_whole

_TABLE = _core.representations()  # (name, dtype, needs_time) of each, from the core
#: The names of the representations, in the core's order.
REPRESENTATIONS: Tuple[str, ...] = tuple(name for name, _, _ in _TABLE)
#: The representations whose frames are RGB images (uint8), which PNG files hold as they are.
RGB_REPRESENTATIONS: Tuple[str, ...] = tuple(name for name, dtype, _ in _TABLE if dtype == "uint8")
#: The representations that read timestamps.
NEEDS_TIME = frozenset(name for name, _, needs_time in _TABLE if needs_time)
#: Default parameters of the representations, from the core.
DEFAULTS = _core.representation_defaults()
#: The default normalisation percentile of the RGB representations.
PERCENTILE: float = DEFAULTS["percentile"]

_INT64 = np.iinfo(np.int64)


@dataclass(frozen=True)
class RepresentationOptions:
    """A checked representation and its parameters, as the bindings read them (by attribute)."""

    name: str
    percentile: float
    max_window_ms: float
    bins: int
    tau_us: float


def sensor(sensor_size: Sequence[int]) -> Tuple[int, int]:
    """``(width, height)`` of a sensor size, or tonic's ``(width, height, polarities)``."""
    try:
        dims = [integer(v) for v in sensor_size]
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


def representation(name: str, percentile: float = DEFAULTS["percentile"], max_window_ms: float = DEFAULTS["max_window_ms"],
                   bins: int = DEFAULTS["bins"], tau_us: float = DEFAULTS["tau_us"]) -> RepresentationOptions:
    """The options every binding that renders takes; the core checks the ranges of the values."""
    if name not in REPRESENTATIONS:
        raise ValueError(f"unknown representation {name!r}; choose one of {REPRESENTATIONS}")
    whole_bins = None if isinstance(bins, bool) else integer(bins)
    if whole_bins is None or whole_bins < 1:
        raise ValueError(f"bins must be a positive integer, got {bins!r}")
    return RepresentationOptions(name, float(percentile), float(max_window_ms), whole_bins, float(tau_us))


def whole(name: str, value) -> int:
    """`value` as an int64, refusing a fraction rather than truncating it."""
    w = integer(value)
    if w is None or not _INT64.min <= w <= _INT64.max:
        raise ValueError(f"{name} must be a whole number of microseconds within int64, got {value!r}")
    return w


def render_table(table) -> np.ndarray:
    """A ``(K, 4)`` render table as contiguous int64 rows, refusing fractions and values past
    int64 rather than truncating or wrapping them."""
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


def time_windows(windows) -> np.ndarray:
    """A ``(K, 2)`` table of ``(t_start, t_end)`` rows, each ending at or after its start,
    sorted by start, as contiguous int64."""
    w = np.asarray(windows)
    if w.ndim != 2 or w.shape[1] != 2:
        raise ValueError(f"windows must be (K, 2) rows of (t_start, t_end), got shape {w.shape}")
    w = w.astype(np.int64)
    if len(w) and np.any(w[:, 1] < w[:, 0]):
        i = int(np.flatnonzero(w[:, 1] < w[:, 0])[0])
        raise ValueError(f"window {i} ends before it starts: {w[i].tolist()}")
    if len(w) > 1 and np.any(w[1:, 0] < w[:-1, 0]):
        i = int(np.flatnonzero(w[1:, 0] < w[:-1, 0])[0]) + 1
        raise ValueError(f"windows must be sorted by start; window {i} starts at {w[i, 0]} after {w[i - 1, 0]}")
    return np.ascontiguousarray(w)
