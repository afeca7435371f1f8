"""Independent NumPy implementations of the I2E (``docs/i2e.md``) for the tests.

Written from the documents, not from the Rust code: the published I2E takes the HSV value of
``uint8 / 255`` (divide, then max, as the reference does in PyTorch), and the saccade model
re-derives its path from its own copy of the project's random generator.
"""

from __future__ import annotations

import math

import numpy as np

# Brief §2.1, evaluation mode, output order t = 0..7: (ay, ax) -> (by, bx), D = V(b) - V(a).
EVAL_PAIRS = [
    ((1, 1), (0, -1)),
    ((0, -1), (-1, 1)),
    ((-1, 1), (1, 0)),
    ((1, 0), (-1, -1)),
    ((0, 0), (0, 1)),
    ((0, 0), (-1, 0)),
    ((0, 0), (-1, 1)),
    ((0, 0), (-1, -1)),
]

# The reference's `selectable_directions` (3x3 cells 1..9 row-major, first cell weighted -1),
# reordered by its `shuffle` [4, 5, 6, 7, 0, 1, 2, 3] into output order.
_CELLS = [
    [[9, 4], [6, 1]],
    [[4, 3], [7, 6]],
    [[3, 8], [2, 7]],
    [[8, 1], [9, 2]],
    [[5, 6], [1, 2], [2, 3], [4, 5], [7, 8], [8, 9]],
    [[5, 2], [4, 1], [6, 3], [7, 4], [8, 5], [9, 6]],
    [[5, 3], [4, 2], [7, 5], [8, 6]],
    [[5, 1], [6, 2], [8, 4], [9, 5]],
]


def _cell(c: int):
    return ((c - 1) // 3 - 1, (c - 1) % 3 - 1)


#: Every pair each step may use in training mode, as ((ay, ax), (by, bx)).
TRAINING_PAIRS = [[(_cell(a), _cell(b)) for a, b in step] for step in _CELLS]


def published(images: np.ndarray, ratio: float, pairs=EVAL_PAIRS) -> np.ndarray:
    """(N, H, W, 3) uint8 -> (8, N, 2, H, W) bool, exactly as §2.1 in float32."""
    x = images.astype(np.float32) / np.float32(255)
    v = x.max(axis=-1)
    n, h, w = v.shape
    thr = (v.reshape(n, -1).max(axis=1) - v.reshape(n, -1).min(axis=1)) * np.float32(ratio)
    thr = thr[:, None, None]
    vp = np.pad(v, ((0, 0), (1, 1), (1, 1)), mode="edge")
    out = np.zeros((8, n, 2, h, w), dtype=bool)
    for t, ((ay, ax), (by, bx)) in enumerate(pairs):
        a = vp[:, 1 + ay : 1 + ay + h, 1 + ax : 1 + ax + w]
        b = vp[:, 1 + by : 1 + by + h, 1 + bx : 1 + bx + w]
        d = b - a
        out[t, :, 0] = np.maximum(d, np.float32(0)) >= thr
        out[t, :, 1] = np.maximum(-d, np.float32(0)) >= thr
    return out


def natural_images(n: int, h: int, w: int, seed: int = 0) -> np.ndarray:
    """Smooth gradients, soft shapes and fine texture, like a resized photograph."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float64)
    out = np.empty((n, h, w, 3), dtype=np.uint8)
    for i in range(n):
        base = rng.uniform(40, 200, 3)
        grad = rng.uniform(-1, 1, 2) * 80
        img = base + (grad[0] * yy / max(h, 1) + grad[1] * xx / max(w, 1))[..., None]
        for _ in range(3):
            cy, cx, r = rng.uniform(0, h), rng.uniform(0, w), rng.uniform(2, max(h, w) / 2 + 2)
            blob = np.exp(-((yy - cy) ** 2 + (xx - cx) ** 2) / (2 * r * r))
            img = img + blob[..., None] * rng.uniform(-90, 90, 3)
        img = img + rng.normal(0, 6, (h, w, 3)) + 25 * np.sin(xx / rng.uniform(2, 6))[..., None]
        out[i] = np.clip(np.round(img), 0, 255).astype(np.uint8)
    return out


# --- the saccade model of docs/i2e.md -------------------------------------------------------

# The same generator as the noise reference (``Rng::for_item(seed, index)`` in the core).
from tests.reference import Xoshiro as Rng  # noqa: E402


EPS = np.float32(5.0)


def saccade_path(steps: int, radius: float, seed: int, index: int):
    rng = Rng(seed, index)
    theta = 2 * math.pi * rng.uniform()
    sense = 1.0 if rng.next() & 1 else -1.0
    half = radius / 2.0
    pts = []
    for k in range(steps):
        a = theta + sense * (math.pi * (k + 1) / steps)
        pts.append((half * (math.cos(theta) - math.cos(a)), half * (math.sin(theta) - math.sin(a))))
    return pts


def saccade(image: np.ndarray, saccade_ms=30.0, steps=24, radius=2.0, C=0.15, seed=0, index=0) -> np.ndarray:
    """One (H, W, 3) uint8 image -> structured events (x, y, t, p) in the documented order."""
    h, w, _ = image.shape
    f = image.astype(np.float32)
    luma = (np.float32(0.299) * f[..., 0] + np.float32(0.587) * f[..., 1]) + np.float32(0.114) * f[..., 2]
    base = luma + EPS
    span = math.log((255.0 + 5.0) / 5.0)
    M = int(math.ceil(span / C)) + 2
    table = np.array([np.float32(math.exp(j * C)) for j in range(-M, M + 1)], dtype=np.float32)

    def E(j, beyond):
        """E[j]; levels past the table are out of reach (`beyond`: +inf up, 0 down)."""
        inside = (j >= -M) & (j <= M)
        return np.where(inside, table[np.clip(j, -M, M) + M], np.float32(beyond)).astype(np.float32)

    m = np.zeros((h, w), dtype=np.int64)
    yy, xx = np.mgrid[0:h, 0:w]
    out_x, out_y, out_t, out_p = [], [], [], []
    for k, (dx, dy) in enumerate(saccade_path(steps, radius, seed, index)):
        ox, oy = math.floor(dx), math.floor(dy)
        fx, fy = np.float32(dx - ox), np.float32(dy - oy)
        gx, gy = np.float32(1) - fx, np.float32(1) - fy
        cx0, cx1 = np.clip(xx + ox, 0, w - 1), np.clip(xx + ox + 1, 0, w - 1)
        cy0, cy1 = np.clip(yy + oy, 0, h - 1), np.clip(yy + oy + 1, 0, h - 1)
        top = gx * luma[cy0, cx0] + fx * luma[cy0, cx1]
        bottom = gx * luma[cy1, cx0] + fx * luma[cy1, cx1]
        s = (gy * top + fy * bottom) + EPS
        up = s >= base * E(m + 1, np.inf)
        down = ~up & (s <= base * E(m - 1, 0.0))
        n_up = np.zeros((h, w), dtype=np.int64)
        n_down = np.zeros((h, w), dtype=np.int64)
        j = 1
        while True:
            more_up = up & (s >= base * E(m + j, np.inf))
            more_down = down & (s <= base * E(m - j, 0.0))
            if not (more_up.any() or more_down.any()):
                break
            n_up[more_up] = j
            n_down[more_down] = j
            j += 1
        m = m + n_up - n_down
        t = int(math.floor(k * (saccade_ms * 1000.0) / steps + 0.5))
        n = n_up + n_down
        ys, xs = np.nonzero(n)
        reps = n[ys, xs]
        out_x.append(np.repeat(xs, reps))
        out_y.append(np.repeat(ys, reps))
        out_t.append(np.full(reps.sum(), t))
        out_p.append(np.repeat(np.where(n_up[ys, xs] > 0, 1, -1), reps))
    ev = np.empty(sum(len(a) for a in out_x), dtype=[("x", "<u2"), ("y", "<u2"), ("t", "<i8"), ("p", "i1")])
    for name, parts in zip("xytp", (out_x, out_y, out_t, out_p)):
        ev[name] = np.concatenate(parts) if parts else []
    return ev
