"""A learning-free baseline: each frame's thumbnail as its descriptor (NumPy only).

The frame is averaged over blocks down to ``size x size`` (per channel), centred, and
L2-normalised: the classic "tiny image" place descriptor. It tells whether a learnt model beats
plain appearance matching on the same frames, through the same search and scoring.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from .sets import FrameSet

THUMBNAIL = 16


def thumbnail(frame: np.ndarray, size: int = THUMBNAIL) -> np.ndarray:
    """``(size * size * 3,)`` float32 unit vector of one uint8 ``H x W x 3`` frame."""
    h, w = frame.shape[:2]
    ys = (np.arange(size + 1) * h) // size
    xs = (np.arange(size + 1) * w) // size
    f = frame.astype(np.float32)
    # block means via cumulative sums: exact area averages whatever H and W
    c = np.zeros((h + 1, w + 1, 3), np.float64)
    c[1:, 1:] = f.cumsum(0).cumsum(1)
    area = np.outer(np.diff(ys), np.diff(xs))[..., None]
    t = (c[ys[1:]][:, xs[1:]] - c[ys[:-1]][:, xs[1:]] - c[ys[1:]][:, xs[:-1]] + c[ys[:-1]][:, xs[:-1]]) / np.maximum(area, 1)
    v = (t - t.mean()).ravel().astype(np.float32)
    n = float(np.linalg.norm(v))
    if n == 0.0:  # a uniform frame: any unit vector is as good; a fixed one keeps the search deterministic
        v = np.full_like(v, 1.0 / np.sqrt(v.size))
        n = 1.0
    return v / n


def describe_thumbnails(frames: FrameSet, *, size: int = THUMBNAIL, batch_size: int = 64) -> np.ndarray:
    """``(len(frames), size * size * 3)`` float32 unit descriptors of a frame set."""
    out = np.empty((len(frames), size * size * 3), np.float32)
    for s in range(0, len(frames), batch_size):
        rows: Sequence[int] = range(s, min(s + batch_size, len(frames)))
        for r, f in zip(rows, frames.load(rows)):
            out[r] = thumbnail(f, size)
    return out
