"""Plain NumPy implementations of ``docs/representations.md`` and ``docs/noise.md``, written independently of the Rust core, to
compare the kernels against."""

from __future__ import annotations

import numpy as np

F32_255 = np.float32(255)


def counts(ev, width, height):
    """ON and OFF count planes (H, W) int64."""
    x, y, p = (np.asarray(ev[k]).astype(np.int64) for k in "xyp")
    on = np.zeros((height, width), np.int64)
    off = np.zeros((height, width), np.int64)
    np.add.at(on, (y[p > 0], x[p > 0]), 1)
    np.add.at(off, (y[p <= 0], x[p <= 0]), 1)
    return on, off


def _threshold(nonzero, q):
    thr = np.percentile(nonzero, q)
    return thr if thr > 0 else nonzero.max()


def _norm(plane, thr):
    t = np.float32(thr)
    return np.minimum(plane.astype(np.float32), t) / t


def accumulate(ev, width, height, q=99.0):
    on, off = counts(ev, width, height)
    v = []
    for plane in (on, off):
        nz = plane[plane > 0]
        v.append(_norm(plane, _threshold(nz, q)) if nz.size else np.zeros(plane.shape, np.float32))
    von, voff = v
    wins = von >= voff
    one = np.float32(1)
    img = np.ones((height, width, 3), np.float32)
    img[..., 0] = np.where(wins, one, one - voff)
    img[..., 1] = np.where(wins, one - von, one - voff)
    img[..., 2] = np.where(wins, one - von, one)
    return (np.clip(img, 0, 1) * F32_255).astype(np.uint8)


def countmask(ev, width, height, q=99.0):
    on, off = counts(ev, width, height)
    nz = np.concatenate([on[on > 0], off[off > 0]])
    img = np.zeros((height, width, 3), np.float32)
    if nz.size:
        a = _threshold(nz, q)
        img[..., 0] = _norm(on, a)
        img[..., 2] = _norm(off, a)
    img[..., 1] = (on + off) > 0
    return (np.clip(img, 0, 1) * F32_255).astype(np.uint8)


def latest(ev, width, height):
    """Latest timestamp per (polarity ON/OFF, y, x), or None-mask."""
    x, y, t, p = (np.asarray(ev[k]).astype(np.int64) for k in "xytp")
    out = np.full((2, height, width), np.iinfo(np.int64).min, np.int64)
    pol = (p <= 0).astype(np.int64)
    np.maximum.at(out, (pol, y, x), t)
    return out


def time_surface(ev, width, height, t_end, max_window_ms=30.0):
    last = latest(ev, width, height)
    seen = last != np.iinfo(np.int64).min
    age = (t_end - last).astype(np.float64)
    out = np.zeros((10, height, width), np.float64)
    for i in range(5):
        w = max_window_ms ** (i / 4) * 1000.0
        for block, pol in ((0, 1), (5, 0)):  # OFF first, then ON
            ok = seen[pol] & (age[pol] <= w)
            out[block + i][ok] = 1.0 - age[pol][ok] / w
    return out.astype(np.float32)


def exp_time_surface(ev, width, height, t_end, tau_us):
    last = latest(ev, width, height)
    seen = last != np.iinfo(np.int64).min
    out = np.zeros(last.shape, np.float64)
    out[seen] = np.exp(-(t_end - last[seen]).astype(np.float64) / tau_us)
    return out.astype(np.float32)


def voxel(ev, width, height, bins):
    x, y, t, p = (np.asarray(ev[k]).astype(np.int64) for k in "xytp")
    out = np.zeros((bins, height, width), np.float64)
    if len(t) == 0:
        return out.astype(np.float32)
    span = max(t.max() - t.min(), 1)
    tn = (t - t.min()) * ((bins - 1) / span)
    lo = np.floor(tn).astype(np.int64)
    frac = tn - lo
    pol = np.where(p > 0, 1.0, -1.0)
    np.add.at(out, (lo, y, x), pol * (1 - frac))
    nxt = lo + 1 < bins
    np.add.at(out, (lo[nxt] + 1, y[nxt], x[nxt]), (pol * frac)[nxt])
    return out.astype(np.float32)


def windows(t, window_us, stride_us, keep_partial=False):
    t = np.asarray(t).astype(np.int64)
    if len(t) == 0:
        return np.zeros((0, 4), np.int64)
    start, stop = t[0], t[-1] + 1
    rows = []
    k = 0
    while True:
        a = start + k * stride_us
        b = a + window_us
        if a >= stop or (not keep_partial and b > stop):
            break
        rows.append((np.searchsorted(t, a, "left"), np.searchsorted(t, min(b, stop), "left"), a, b))
        k += 1
    return np.array(rows, np.int64).reshape(-1, 4)


# --- the noise generator, re-implemented in pure Python to check the Rust bytes exactly ---
M64 = (1 << 64) - 1


def splitmix64(z):
    z = (z + 0x9E3779B97F4A7C15) & M64
    z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) & M64
    z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & M64
    return z ^ (z >> 31)


class Xoshiro:
    def __init__(self, seed, index):
        z = splitmix64(seed ^ splitmix64((index + 0x5851F42D4C957F2D) & M64))
        self.s = []
        for _ in range(4):
            z = splitmix64(z)
            self.s.append(z)

    def next(self):
        s = self.s
        rotl = lambda v, k: ((v << k) | (v >> (64 - k))) & M64
        result = (rotl((s[0] + s[3]) & M64, 23) + s[0]) & M64
        t = (s[1] << 17) & M64
        s[2] ^= s[0]
        s[3] ^= s[1]
        s[1] ^= s[2]
        s[0] ^= s[3]
        s[2] ^= t
        s[3] = rotl(s[3], 45)
        return result

    def uniform(self):
        return (self.next() >> 11) * (1.0 / (1 << 53))


def noise(frame, gain, dropout, spurious, seed, index):
    """Brief §4 on one (H, W, 3) uint8 frame, drawing exactly as documented in megaevent.noise."""
    rng = Xoshiro(seed, index)
    g = gain[0] + (gain[1] - gain[0]) * rng.uniform()
    d = dropout[0] + (dropout[1] - dropout[0]) * rng.uniform()
    s = spurious[0] + (spurious[1] - spurious[0]) * rng.uniform()
    intensity = 255 - frame[..., 1].astype(np.int64)
    v = min(g * (intensity[intensity > 0].min() if (intensity > 0).any() else 1) / 255.0, 1.0)
    out = np.empty(frame.shape, np.float64)
    for idx in np.ndindex(frame.shape[:2]):
        drop = rng.uniform() < d
        spur = rng.next()
        if (spur >> 11) * (1.0 / (1 << 53)) < s:
            out[idx] = (1.0, 1 - v, 1 - v) if spur & 1 else (1 - v, 1 - v, 1.0)
        elif drop:
            out[idx] = 1.0
        else:
            out[idx] = 1.0 - g * (1.0 - frame[idx] / 255.0)
    return np.clip(out, 0, 1).astype(np.float32)
