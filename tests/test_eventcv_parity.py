"""Where eventcv is installed, accumulate, countmask and the exponential time surface equal its
redblue, countmask and tsurf byte for byte."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from megaevent import frames
from megaevent.events import make_events

eventcv = pytest.importorskip("eventcv", reason="eventcv (test extra) is not installed")


def ecv_stream(x, y, t, p, w, h):
    return eventcv.from_numpy(np.stack([x, y, t, p], 1).astype(np.int64), sensor_size=(w, h), time_unit="us", order="xytp")


@settings(max_examples=80, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(1, 80), st.integers(1, 60), st.integers(1, 6000), st.floats(0, 100))
def test_accumulate_equals_eventcv_redblue(seed, w, h, n, q):
    rng = np.random.default_rng(seed)
    x, y = rng.integers(0, w, n), rng.integers(0, h, n)
    t, p = np.sort(rng.integers(0, 10**6, n)), (rng.random(n) < rng.random()).astype(np.int64)
    s = ecv_stream(x, y, t, p, w, h)
    ev = make_events(x, y, t, p)
    np.testing.assert_array_equal(frames.accumulate(ev, (w, h), q), s.redblue(pct=q).numpy().transpose(1, 2, 0))
    np.testing.assert_array_equal(frames.countmask(ev, (w, h), q), s.countmask(pct=q).numpy().transpose(1, 2, 0))


def test_hd_frame_equals_eventcv_redblue():
    rng = np.random.default_rng(0)
    n, w, h = 2_000_000, 1280, 720
    x, y = rng.integers(0, w, n), rng.integers(0, h, n)
    t, p = np.arange(n), rng.integers(0, 2, n)
    want = ecv_stream(x, y, t, p, w, h).redblue().numpy().transpose(1, 2, 0)
    np.testing.assert_array_equal(frames.accumulate(make_events(x, y, t, p), (w, h)), want)


@pytest.mark.parametrize("w, h, n, tau_us", [(40, 30, 5_000, 5_000.0), (1280, 720, 10_000, 2_000.0), (1280, 720, 2_000_000, 5_000.0)])
def test_exp_time_surface_equals_eventcv_tsurf(w, h, n, tau_us):
    # eventcv measures ages from the last event; ours default to the half-open window's end
    # (last + 1), so t_end is passed. Small, sparse HD and dense HD frames (banded, tabled exp).
    rng = np.random.default_rng(n)
    x, y = rng.integers(0, w, n), rng.integers(0, h, n)
    t, p = np.sort(rng.integers(0, 50_000, n)), rng.integers(0, 2, n)
    want = ecv_stream(x, y, t, p, w, h).tsurf(tau_us=tau_us).numpy()
    got = frames.exp_time_surface(make_events(x, y, t, p), (w, h), tau_us, t_end=int(t.max()))
    np.testing.assert_array_equal(got, want)
