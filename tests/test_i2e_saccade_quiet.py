"""The saccade I2E at its firing bound: edges whose contrast is within a grey level of one level
step C, where a pixel fires or not on the last rounding; the events must equal the NumPy
model's at every C and radius (a guard for kernels that skip pixels they prove quiet)."""

from __future__ import annotations

import numpy as np
import pytest

import megaevent.i2e as i2e
from tests._i2e_reference import saccade


def _edges(c: float) -> np.ndarray:
    """Grey images split at a column: dark side `a`, bright side the grey levels around
    `(a + 5) e^C - 5`, the brightest the dark side can see without firing and just past it."""
    out = []
    for a in (0, 3, 40, 101, 180):
        edge = (a + 5) * np.exp(c) - 5
        for b in np.unique(np.clip(np.round(edge) + np.arange(-2, 3), 0, 255)):
            img = np.full((6, 40, 3), a, np.uint8)
            img[:, 19:] = int(b)
            out.append(img)
    return np.stack(out)


@pytest.mark.parametrize("params", [dict(), dict(C=0.05, radius=1.5), dict(C=0.3, radius=4.0, steps=9)], ids=str)
def test_edges_at_one_level_of_contrast_equal_the_numpy_model(params):
    imgs = _edges(params.get("C", 0.15))
    got = i2e.to_events(imgs, i2e.Saccade(**params), seed=2)
    assert any(len(ev) for ev in got) and not all(len(ev) for ev in got), "the cases should straddle the bound"
    for n, ev in enumerate(got):
        np.testing.assert_array_equal(ev, saccade(imgs[n], **params, seed=2, index=n))
