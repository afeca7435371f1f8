"""The saccade I2E against a plain formulation of its definition (docs/i2e.md).

``_i2e_reference.saccade`` mirrors the kernel's float32 level table, its bound and sentinels, so
a mistake in that machinery would be copied into both. Here each pixel simply compares, in
float64, its log luma change ``ln(S + 5) - ln(Y_rest + 5)`` against the integer multiples of
``C`` around its level ``m C``: ON while it lies a whole ``C`` or more above, OFF likewise below,
one event per level crossed. No table, no linear-domain products. The two must agree on every
event except where the plain log change lies within float rounding of a threshold (then float32
and float64 may fairly disagree, and the pixel's later steps with it); those cases are counted
and must stay rare, or the comparison would prove little.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

import megaevent.i2e as i2e
from tests._i2e_reference import natural_images, saccade_path

# The kernel's float32 luma, bilinear sample and products differ from float64 by a few parts in
# 1e7 of the intensity, i.e. a few 1e-7 in log units; 1e-5 leaves a wide margin.
NEAR = 1e-5


def plain_saccade_counts(image: np.ndarray, saccade_ms: float, steps: int, radius: float, C: float, seed: int, index: int):
    """Per step ``(on, off)`` event counts ``(steps, H, W)`` and the (step, pixel) whose log
    change lies within ``NEAR`` of a threshold."""
    h, w, _ = image.shape
    f = image.astype(np.float64)
    luma = 0.299 * f[..., 0] + 0.587 * f[..., 1] + 0.114 * f[..., 2]
    rest = np.log(luma + 5.0)
    yy, xx = np.mgrid[0:h, 0:w]
    m = np.zeros((h, w), np.int64)
    on = np.zeros((steps, h, w), np.int64)
    off = np.zeros((steps, h, w), np.int64)
    near = np.zeros((steps, h, w), bool)
    for k, (dx, dy) in enumerate(saccade_path(steps, radius, seed, index)):
        ox, oy = math.floor(dx), math.floor(dy)
        fx, fy = dx - ox, dy - oy

        def at(ry, rx):
            return luma[np.clip(ry, 0, h - 1), np.clip(rx, 0, w - 1)]

        sample = ((1 - fy) * ((1 - fx) * at(yy + oy, xx + ox) + fx * at(yy + oy, xx + ox + 1))
                  + fy * ((1 - fx) * at(yy + oy + 1, xx + ox) + fx * at(yy + oy + 1, xx + ox + 1)))
        q = (np.log(sample + 5.0) - rest) / C  # the change in units of C
        nearest = np.round(q).astype(np.int64)
        near[k] = (nearest != m) & (np.abs(q - nearest) * C < NEAR)  # a threshold is any level but m's own
        up = np.where(q >= m + 1, np.floor(q).astype(np.int64) - m, 0)
        down = np.where(q <= m - 1, m - np.ceil(q).astype(np.int64), 0)
        on[k], off[k] = up, down
        m = m + up - down
    return on, off, near


def kernel_counts(ev: np.ndarray, steps: int, saccade_ms: float, h: int, w: int):
    times = np.floor(np.arange(steps) * (saccade_ms * 1000.0) / steps + 0.5).astype(np.int64)
    k = np.searchsorted(times, ev["t"])
    assert np.array_equal(times[k], ev["t"]), "an event off the step times"
    on = np.zeros((steps, h, w), np.int64)
    off = np.zeros((steps, h, w), np.int64)
    pos = ev["p"] > 0
    np.add.at(on, (k[pos], ev["y"][pos], ev["x"][pos]), 1)
    np.add.at(off, (k[~pos], ev["y"][~pos], ev["x"][~pos]), 1)
    return on, off


def _edges(n: int, h: int, w: int, seed: int) -> np.ndarray:
    """Hard edges of random contrast (several levels crossed in one step), with a little noise:
    on a piecewise-constant image a sample that lands back on its rest value sits exactly on the
    threshold of level 0, a rounding coin-toss that would flood the near-threshold count."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:h, 0:w]
    out = np.empty((n, h, w, 3), np.uint8)
    for i in range(n):
        period = rng.integers(3, 9)
        lo, hi = sorted(rng.integers(0, 256, 2))
        edge = np.where((((yy + xx * rng.integers(1, 3)) // period) % 2)[..., None] == 1, hi, lo)
        out[i] = np.clip(edge + rng.normal(0, 2, (h, w, 3)), 0, 255).round().astype(np.uint8)
    return out


CASES = {
    "defaults": dict(saccade_ms=30.0, steps=24, radius=2.0, C=0.15),
    "wide-fine": dict(saccade_ms=30.0, steps=10, radius=6.0, C=0.05),
    "few-coarse": dict(saccade_ms=12.5, steps=7, radius=1.3, C=0.4),
}


@pytest.mark.parametrize("case", list(CASES))
def test_saccade_events_match_the_plain_log_luma_definition_away_from_thresholds(case: str) -> None:
    p = CASES[case]
    images = np.concatenate([natural_images(4, 48, 64, seed=3), _edges(2, 48, 64, seed=5)])
    got = i2e.to_events(images, i2e.Saccade(**p), seed=9, first_index=100)
    compared = events = near = skipped = 0
    for n, image in enumerate(images):
        on, off, near_here = plain_saccade_counts(image, **p, seed=9, index=100 + n)
        unsure = np.logical_or.accumulate(near_here, axis=0)  # a pixel near once may hold another level after
        k_on, k_off = kernel_counts(got[n], p["steps"], p["saccade_ms"], *image.shape[:2])
        sure = ~unsure
        bad = sure & ((on != k_on) | (off != k_off))
        assert not bad.any(), (f"image {n}: {bad.sum()} (step, pixel) differ, first at {np.argwhere(bad)[0]}: "
                               f"plain ON/OFF {on[bad][0]}/{off[bad][0]}, kernel {k_on[bad][0]}/{k_off[bad][0]}")
        compared += sure.sum()
        events += (on + off)[sure].sum()
        near += near_here.sum()
        skipped += (unsure & ~near_here).sum()
    assert events > 1000, "too few events for the comparison to mean anything"
    # Near-threshold cases, and the later steps of their pixels, must stay rare, else most of
    # the comparison would be skipped.
    assert near + skipped <= 0.01 * (compared + near + skipped), f"{near} (step, pixel) near a threshold, {skipped} after them"
