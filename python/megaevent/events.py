"""Event arrays in the tonic vocabulary: structured arrays with fields ``x, y, t, p``."""

from __future__ import annotations

from typing import Tuple

import numpy as np

from ._checks import sensor as _sensor
from ._numbers import not_whole

#: The dtype megaevent produces: tonic's field names, ``t`` in microseconds, ``p`` 1 = ON, 0 = OFF.
EVENT_DTYPE = np.dtype([("x", "<u2"), ("y", "<u2"), ("t", "<i8"), ("p", "i1")])

SensorSize = Tuple[int, int]


def _checked(name: str, col: np.ndarray, field: np.dtype) -> np.ndarray:
    """`col` when its values are whole and fit `field`: an assignment would wrap 65541 to 5 (a
    pixel on the sensor) or truncate 1.7 to 1 without a word."""
    if col.dtype.kind == "f":
        bad = not_whole(col)
        if bad.any():
            raise ValueError(f"{name} must hold whole numbers, got {col[bad][0].item()!r}")
    elif col.dtype.kind not in "biu":
        raise TypeError(f"{name} must hold numbers, got dtype {col.dtype}")
    if col.size and field.kind in "iu":
        info = np.iinfo(field)
        lo, hi = col.min().item(), col.max().item()
        if lo < info.min or hi > info.max:
            raise ValueError(f"{name} values span [{lo}, {hi}], outside {field} [{info.min}, {info.max}]")
    return col


def make_events(x, y, t, p, dtype: np.dtype = EVENT_DTYPE) -> np.ndarray:
    """A structured event array from four equally long columns (``p > 0`` is ON). Values that
    are fractional or do not fit the dtype's fields are an error, never wrapped or truncated."""
    cols = [np.asarray(c) for c in (x, y, t, p)]
    lengths = {len(c) for c in cols}
    if len(lengths) != 1:
        raise ValueError(f"x, y, t, p have different lengths: {[len(c) for c in cols]}")
    dtype = np.dtype(dtype)
    out = np.empty(len(cols[0]), dtype=dtype)
    for name, col in zip("xytp", cols):
        out[name] = (col > 0).astype(dtype["p"]) if name == "p" else _checked(name, col, dtype[name])
    return out


def synthetic_stream(
    sensor_size: SensorSize = (346, 260),
    duration_us: int = 1_000_000,
    rate_hz: float = 1e6,
    seed: int = 0,
) -> np.ndarray:
    """A moving bright bar on a textured background: a built-in stream for demos and benchmarks.

    Events follow the bar's two edges (ON on the leading edge, OFF on the trailing one) plus
    5 % uniform background noise, time-sorted, deterministic for a seed.
    """
    width, height = _sensor(sensor_size)
    rng = np.random.default_rng(seed)
    n = int(duration_us * rate_hz / 1e6)
    t = np.sort(rng.integers(0, duration_us, n, dtype=np.int64))
    speed = width / duration_us * 2.0  # two sweeps across the sensor
    lead = (t * speed) % width
    on = rng.random(n) < 0.5
    x = np.where(on, lead, lead - width / 8) + rng.normal(0, 1.5, n)
    y = rng.integers(0, height, n)
    noise = rng.random(n) < 0.05
    x = np.where(noise, rng.integers(0, width, n), x)
    p = np.where(noise, rng.random(n) < 0.5, on)
    x = np.mod(np.round(x), width).astype(np.int64)
    return make_events(x, y, t, p)


__all__ = ["EVENT_DTYPE", "make_events", "synthetic_stream"]
