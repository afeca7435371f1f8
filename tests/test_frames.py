"""Event-frame kernels against the plain NumPy implementations in ``reference.py``."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tests import reference as ref
from megaevent import frames
from megaevent.events import make_events

COORD_TYPES = ["u2", "i2", "u4", "i4", "i8", "u8"]
TIME_TYPES = ["i8", "u8", "i4", "u4"]
POLARITY = {"bool": "?", "01": "u1", "pm1": "i1", "int64": "i8"}


def stream(rng, width, height, n, coord="u2", time="i8", polarity="01", span=100_000):
    """A random sorted stream in a structured array of the requested field types."""
    dtype = np.dtype([("t", time), ("x", coord), ("y", coord), ("p", POLARITY[polarity])])
    ev = np.empty(n, dtype)
    ev["x"] = rng.integers(0, width, n)
    ev["y"] = rng.integers(0, height, n)
    ev["t"] = np.sort(rng.integers(0, span, n))
    on = rng.random(n) < rng.uniform(0.1, 0.9)
    ev["p"] = on if polarity in ("bool", "01") else np.where(on, 1, -1)
    return ev


streams = st.builds(
    lambda seed, w, h, n, c, t, p: (stream(np.random.default_rng(seed), w, h, n, c, t, p), w, h),
    st.integers(0, 2**32 - 1), st.integers(1, 40), st.integers(1, 30), st.integers(0, 3000),
    st.sampled_from(COORD_TYPES), st.sampled_from(TIME_TYPES), st.sampled_from(list(POLARITY)),
)
SETTINGS = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])


@SETTINGS
@given(streams, st.floats(0, 100))
def test_accumulate_is_bit_exact_with_numpy(s, q):
    ev, w, h = s
    np.testing.assert_array_equal(frames.accumulate(ev, (w, h), q), ref.accumulate(ev, w, h, q))


@SETTINGS
@given(streams, st.floats(0, 100))
def test_countmask_is_bit_exact_with_numpy(s, q):
    ev, w, h = s
    np.testing.assert_array_equal(frames.countmask(ev, (w, h), q), ref.countmask(ev, w, h, q))


@SETTINGS
@given(streams)
def test_histogram_counts_on_then_off(s):
    ev, w, h = s
    np.testing.assert_array_equal(frames.histogram(ev, (w, h)), np.stack(ref.counts(ev, w, h)))


@SETTINGS
@given(streams, st.floats(1.5, 100))
def test_linear_time_surface_matches_numpy(s, max_window_ms):
    ev, w, h = s
    t_end = int(ev["t"].max()) + 1 if len(ev) else 0
    got = frames.time_surface(ev, (w, h), max_window_ms)
    np.testing.assert_allclose(got, ref.time_surface(ev, w, h, t_end, max_window_ms), atol=1e-6)


@SETTINGS
@given(streams, st.integers(1, 9))
def test_voxel_grid_matches_numpy(s, bins):
    ev, w, h = s
    np.testing.assert_allclose(frames.voxel_grid(ev, (w, h), bins), ref.voxel(ev, w, h, bins), rtol=1e-6, atol=1e-6)


@SETTINGS
@given(streams, st.floats(10, 1e6))
def test_exponential_time_surface_matches_numpy(s, tau):
    ev, w, h = s
    t_end = int(ev["t"].max()) + 1 if len(ev) else 0
    np.testing.assert_allclose(frames.exp_time_surface(ev, (w, h), tau), ref.exp_time_surface(ev, w, h, t_end, tau), rtol=1e-6, atol=1e-7)


def test_large_stream_parallel_path_is_bit_exact():
    # Above 2^18 events one frame is counted by several threads.
    ev = stream(np.random.default_rng(3), 1280, 720, 2_000_000)
    np.testing.assert_array_equal(frames.accumulate(ev, (1280, 720)), ref.accumulate(ev, 1280, 720))


@pytest.mark.parametrize("coord, time, n", [("u2", "i8", 40_000), ("i4", "u4", 40_000), ("u2", "i8", 300_000), ("i2", "i4", 300_000)])
def test_time_frames_split_over_pixel_blocks_match_numpy(coord, time, n):
    # 400 x 331 pixels make several blocks of the parallel time-frame writers, the last one
    # partial, and take the exponential from tables (short, long and very long tau). 40k
    # events leave most pixels unseen; 300k events scatter band by band.
    w, h = 400, 331
    ev = stream(np.random.default_rng(8), w, h, n, coord=coord, time=time)
    t_end = int(ev["t"].max()) + 1
    np.testing.assert_allclose(frames.time_surface(ev, (w, h), 80.0), ref.time_surface(ev, w, h, t_end, 80.0), atol=1e-6)
    for tau in (30.0, 2e4, 1e9):
        np.testing.assert_allclose(frames.exp_time_surface(ev, (w, h), tau), ref.exp_time_surface(ev, w, h, t_end, tau), rtol=1e-6, atol=1e-7)
    late = t_end + 10**8  # ages past the tables of the shorter tau
    np.testing.assert_allclose(frames.exp_time_surface(ev, (w, h), 2e6, t_end=late), ref.exp_time_surface(ev, w, h, late, 2e6), rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(frames.voxel_grid(ev, (w, h), 4), ref.voxel(ev, w, h, 4), rtol=1e-6, atol=1e-6)


@pytest.mark.parametrize("n", [500, 40_000, 300_000])
def test_surfaces_measure_ages_from_the_largest_timestamp_by_default(n):
    # The default window end is found while the events are scattered (sparse, direct and
    # banded paths); shuffled, the stream's largest timestamp is not its last one.
    w, h = 400, 331
    ev = stream(np.random.default_rng(12), w, h, n)
    ev = ev[np.random.default_rng(13).permutation(n)]
    assert ev["t"][-1] != ev["t"].max()
    t_end = int(ev["t"].max()) + 1
    np.testing.assert_allclose(frames.time_surface(ev, (w, h), 80.0), ref.time_surface(ev, w, h, t_end, 80.0), atol=1e-6)
    np.testing.assert_allclose(frames.exp_time_surface(ev, (w, h), 2e4), ref.exp_time_surface(ev, w, h, t_end, 2e4), rtol=1e-6, atol=1e-7)


def test_sparse_and_dense_time_surfaces_in_turn_match_numpy():
    # A quiet window resets and lists only the keys it touches; each frame must still equal
    # NumPy whatever came before it on this thread: a dense frame, a sparse one, or one that an
    # event off the sensor stopped half-way.
    w, h = 400, 331
    rng = np.random.default_rng(11)
    quiet, busy, empty = stream(rng, w, h, 500), stream(rng, w, h, 40_000), stream(rng, w, h, 0)
    bad = stream(rng, w, h, 900)
    bad["x"][600] = 5000
    for ev in (quiet, busy, stream(rng, w, h, 800), bad, quiet, empty, stream(rng, w, h, 1_500), busy, quiet):
        if ev is bad:
            for render in (frames.time_surface, frames.exp_time_surface):
                with pytest.raises(ValueError, match="event 600 at x=5000"):
                    render(ev, (w, h))
            continue
        t_end = int(ev["t"].max()) + 1 if len(ev) else 0
        np.testing.assert_allclose(frames.time_surface(ev, (w, h), 80.0), ref.time_surface(ev, w, h, t_end, 80.0), atol=1e-6)
        np.testing.assert_allclose(frames.exp_time_surface(ev, (w, h), 2e4), ref.exp_time_surface(ev, w, h, t_end, 2e4), rtol=1e-6, atol=1e-7)
        np.testing.assert_allclose(frames.voxel_grid(ev, (w, h), 5), ref.voxel(ev, w, h, 5), rtol=1e-6, atol=1e-6)


def test_sparse_voxel_grid_equals_the_dense_sum_bit_for_bit():
    # Many events on few pixels of a large sensor: the sparse path sums each pixel's events in
    # stream order, as the dense path does, so the two agree to the bit, not just to NumPy.
    rng = np.random.default_rng(12)
    ev = stream(rng, 7, 5, 3_000)
    big = (2000, 1000)  # 3,000 events on 4 M keys: sparse
    dense = frames.voxel_grid(ev, (7, 5), 6)
    sparse = frames.voxel_grid(ev, big, 6)
    np.testing.assert_array_equal(sparse[:, :5, :7], dense)
    assert not sparse[:, 5:, :].any() and not sparse[:, :, 7:].any()


def test_banded_time_frames_of_a_batch_equal_single_frames():
    # Windows of over 2^18 events scatter band by band on one thread each (the batch path);
    # each frame must equal the same window rendered on its own.
    ev = stream(np.random.default_rng(9), 333, 301, 900_000, span=90_000)
    for rep in ("timesurface", "exp_timesurface", "voxel"):
        stack = frames.render_windows(ev, (333, 301), 30_000, representation=rep)
        table = frames.windows(ev, 30_000)
        assert len(stack) == 3 and all(e - b > 2**18 for b, e, _, _ in table)
        for frame, (b, e, _, t1) in zip(stack, table):
            np.testing.assert_array_equal(frame, frames.render(ev[b:e], (333, 301), rep, t_end=int(t1)))


@pytest.mark.parametrize("coord, polarity", [("i4", "bool"), ("u8", "pm1"), ("i2", "int64")])
def test_partitioned_count_is_bit_exact_for_other_field_types(coord, polarity):
    # 300k events on a sensor whose last band is partial: the band-partitioned count, through
    # the gather (4-byte fields), the typed (8-byte) and the mixed-width record layouts.
    ev = stream(np.random.default_rng(5), 333, 301, 300_000, coord=coord, polarity=polarity)
    np.testing.assert_array_equal(frames.histogram(ev, (333, 301)), np.stack(ref.counts(ev, 333, 301)))
    np.testing.assert_array_equal(frames.countmask(ev, (333, 301)), ref.countmask(ev, 333, 301))


@pytest.mark.parametrize("n_other", [5_000, 300_000])
def test_pixels_past_65535_events_keep_their_true_count(n_other):
    # Counts are kept modulo 2^16 with wrapped pixels aside; a pixel with 3 * 65536 + 7 ON and
    # 70,000 OFF events must still normalise, paint and histogram exactly, on the direct
    # (small stream) and the partitioned (large stream) count.
    rng = np.random.default_rng(6)
    ev = stream(rng, 260, 200, n_other)
    n_on, n_off = 3 * 65536 + 7, 70_000
    hot = make_events(np.full(n_on + n_off, 5), np.full(n_on + n_off, 9), np.arange(n_on + n_off), np.r_[np.ones(n_on), np.zeros(n_off)])
    both = np.concatenate([make_events(ev["x"], ev["y"], ev["t"], ev["p"]), hot])
    hist = frames.histogram(both, (260, 200))
    assert hist[0, 9, 5] > 3 * 65536 and hist[1, 9, 5] > 65536
    np.testing.assert_array_equal(hist, np.stack(ref.counts(both, 260, 200)))
    for q in (99.0, 100.0):
        np.testing.assert_array_equal(frames.accumulate(both, (260, 200), q), ref.accumulate(both, 260, 200, q))
        np.testing.assert_array_equal(frames.countmask(both, (260, 200), q), ref.countmask(both, 260, 200, q))


COUNT_FRAMES = {
    "accumulate": lambda ev, w, h: ref.accumulate(ev, w, h),
    "countmask": lambda ev, w, h: ref.countmask(ev, w, h),
    "histogram": lambda ev, w, h: np.stack(ref.counts(ev, w, h)),
}


@pytest.mark.parametrize("rep", list(COUNT_FRAMES))
def test_sparse_and_dense_frames_in_turn_leave_no_counts_behind(rep):
    # A stream with fewer events than 1/128 of the sensor's 2 * W * H counts touches and resets
    # only its own pixels; dense and sparse frames in turn (one thread's planes reused), with a
    # hot pixel wrapping past 2^16 inside a sparse one, must each match NumPy.
    rng = np.random.default_rng(12)
    w, h = 2100, 2000
    hot = make_events(np.full(65_540, 7), np.full(65_540, 3), np.arange(65_540), np.ones(65_540))
    for n in [0, 70_000, 30, 700_000, 3_000, 65_000, 1]:
        ev = stream(rng, w, h, n)
        if n == 30:
            ev = np.concatenate([make_events(ev["x"], ev["y"], ev["t"], ev["p"]), hot])
        np.testing.assert_array_equal(frames.render(ev, (w, h), rep), COUNT_FRAMES[rep](ev, w, h), err_msg=f"{n} events")


def test_windows_of_uneven_density_match_numpy():
    # Bursts and lulls: batched windows, some counted sparsely and some densely, on reused planes.
    rng = np.random.default_rng(13)
    w, h = 640, 480
    parts = [stream(rng, w, h, n, span=50_000) for n in (20_000, 100, 30, 0, 50, 5_000, 40_000, 10, 20, 4_000, 70, 90)]
    ev = np.concatenate([make_events(p["x"], p["y"], p["t"] + 50_000 * k, p["p"]) for k, p in enumerate(parts)])
    out = frames.render_windows(ev, (w, h), 50_000, keep_partial=True)
    for k, (b, e, _, _) in enumerate(frames.windows(ev, 50_000, keep_partial=True)):
        np.testing.assert_array_equal(out[k], ref.accumulate(ev[b:e], w, h), err_msg=f"window {k}")


def test_hot_pixel_beyond_histogram_range_is_normalised_exactly():
    rng = np.random.default_rng(4)
    ev = stream(rng, 20, 10, 5000)
    hot = make_events(np.full(20000, 3), np.full(20000, 4), np.arange(20000), np.ones(20000))
    both = np.concatenate([make_events(ev["x"], ev["y"], ev["t"], ev["p"]), hot])
    for q in (99.0, 99.99, 100.0):
        np.testing.assert_array_equal(frames.accumulate(both, (20, 10), q), ref.accumulate(both, 20, 10, q))


@SETTINGS
@given(streams, st.integers(1, 40_000), st.integers(1, 40_000), st.booleans())
def test_windows_match_searchsorted(s, window, stride, keep):
    ev = s[0]
    np.testing.assert_array_equal(frames.windows(ev, window, stride, keep_partial=keep), ref.windows(ev["t"], window, stride, keep))


@pytest.mark.parametrize("rep", frames.REPRESENTATIONS)
def test_batch_of_windows_equals_frames_rendered_one_by_one(rep):
    ev = stream(np.random.default_rng(5), 64, 48, 20_000, span=1_000_000)
    table = frames.windows(ev, 50_000, 30_000, keep_partial=True)
    batch = frames.render_windows(ev, (64, 48), 50_000, rep, stride_us=30_000, keep_partial=True)
    assert batch.shape[0] == len(table) > 10
    for k, (b, e, _, t_end) in enumerate(table):
        np.testing.assert_array_equal(batch[k], frames.render(ev[b:e], (64, 48), rep, t_end=t_end))


def test_strided_views_and_column_dicts_render_like_contiguous_copies():
    ev = stream(np.random.default_rng(6), 30, 20, 4000, coord="i4")
    view = ev[::3]
    want = frames.accumulate(np.ascontiguousarray(view), (30, 20))
    np.testing.assert_array_equal(frames.accumulate(view, (30, 20)), want)
    cols = {k: np.ascontiguousarray(view[k]) for k in "xytp"}
    np.testing.assert_array_equal(frames.accumulate(cols, (30, 20)), want)


def test_empty_stream_and_empty_windows_are_white():
    empty = make_events([], [], [], [])
    assert (frames.accumulate(empty, (5, 4)) == 255).all()
    ev = make_events([1, 2], [1, 1], [0, 200_000], [1, 0])
    out = frames.render_windows(ev, (5, 4), 50_000)
    assert out.shape == (4, 4, 5, 3)
    assert (out[1:3] == 255).all() and not (out[0] == 255).all()
    assert frames.render_windows(empty, (5, 4)).shape == (0, 4, 5, 3)


def test_partial_last_window_is_dropped_unless_kept():
    ev = make_events([0, 0, 0], [0, 0, 0], [0, 49_999, 60_000], [1, 1, 1])
    assert frames.windows(ev, 50_000).tolist() == [[0, 2, 0, 50_000]]
    assert frames.windows(ev, 50_000, keep_partial=True).tolist() == [[0, 2, 0, 50_000], [2, 3, 50_000, 100_000]]
    assert frames.windows(ev, 20, start_us=-10, stop_us=10).tolist() == [[0, 1, -10, 10]]
