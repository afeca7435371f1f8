"""Windows rendered through the batch path (one render_table call per batch, lazily read)
equal windows rendered one at a time with megaevent.frames.render, t_end = window end."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from megaevent import frames
from megaevent.events import make_events
from megaevent.io import EventRecording, open_recording, regular_windows


def one_at_a_time(ev: np.ndarray, size, table: np.ndarray, rep: str) -> np.ndarray:
    t = ev["t"]
    out = []
    for s, e in table:
        sel = ev[np.searchsorted(t, s):np.searchsorted(t, e)]
        out.append(frames.render(sel, size, rep, t_end=int(e)))
    return np.stack(out)


@pytest.mark.parametrize("rep", frames.REPRESENTATIONS)
def test_batches_of_a_real_recording_equal_single_window_renders(events_dir: Path, rep: str):
    with open_recording(events_dir / "aedat4/aestream_sample_davis346.aedat4") as rec:
        ev = rec.read()
        table = rec.windows(20_000, stride_us=7_000)
        got = np.concatenate([b.frames for b in rec.iter_windows(20_000, rep, stride_us=7_000, batch_size=3)])
        np.testing.assert_array_equal(got, one_at_a_time(ev, rec.sensor_size, table, rep))


def test_batch_frames_report_their_windows_and_event_counts(events_dir: Path):
    with open_recording(events_dir / "prophesee_evt2/expelliarmus_evt2_sample.raw", (640, 480)) as rec:
        ev = rec.read()
        batches = list(rec.iter_windows(5_000, "histogram", batch_size=4))
        t_start = np.concatenate([b.t_start for b in batches])
        counts = np.concatenate([b.n_events for b in batches])
        np.testing.assert_array_equal(t_start, rec.windows(5_000)[:, 0])
        np.testing.assert_array_equal(np.concatenate([b.index for b in batches]), np.arange(len(t_start)))
        per_frame = np.concatenate([b.frames.reshape(len(b), -1).sum(1) for b in batches])
        np.testing.assert_array_equal(counts, per_frame)  # a histogram holds each event of its window once
        assert counts.sum() == len(ev[ev["t"] < t_start[-1] + 5_000])


def test_sparse_and_empty_windows_render_like_single_windows():
    rng = np.random.default_rng(1)
    n = 20_000
    t = np.sort(rng.integers(0, 3_000_000, n))
    t[(t > 1_000_000) & (t < 1_400_000)] = 1_400_000  # a silent stretch: windows there are empty
    t = np.sort(t)
    ev = make_events(rng.integers(0, 64, n), rng.integers(0, 48, n), t, rng.integers(0, 2, n))
    rec = EventRecording(ev, (64, 48))
    table = np.array([[0, 50_000], [10_000, 60_000], [1_100_000, 1_150_000], [1_390_000, 1_440_000], [2_900_000, 2_950_000],
                      [2_990_000, 3_100_000]], np.int64)
    for rep in ("accumulate", "timesurface", "voxel"):
        got = np.concatenate([b.frames for b in rec.iter_windows(representation=rep, windows=table, batch_size=4)])
        np.testing.assert_array_equal(got, one_at_a_time(ev, (64, 48), table, rep))
    empty = next(rec.iter_windows(representation="accumulate", windows=table[2:3]))
    assert empty.n_events[0] == 0 and np.all(empty.frames == 255)  # an empty accumulate frame is all white


def test_prefetching_gives_the_same_frames(events_dir: Path):
    with open_recording(events_dir / "prophesee_evt2/sparklers_evt2.raw", (640, 480)) as rec:
        a = np.concatenate([b.frames for b in rec.iter_windows(5_000, "countmask", batch_size=3, prefetch=True)])
        b = np.concatenate([b.frames for b in rec.iter_windows(5_000, "countmask", batch_size=3, prefetch=False)])
    np.testing.assert_array_equal(a, b)


def test_each_batch_reads_only_the_span_of_its_windows(events_dir: Path):
    """Memory is bounded by the batch: no read covers more than its windows' span."""
    with open_recording(events_dir / "aedat4/tonic_sample_dvxplorer.aedat4") as rec:
        spans = []
        read = rec.source.read

        def recording_read(t0: int, t1: int) -> np.ndarray:
            spans.append(t1 - t0)
            return read(t0, t1)

        rec.source.read = recording_read  # type: ignore[method-assign]
        n = sum(len(b) for b in rec.iter_windows(10_000, batch_size=5, prefetch=False))
    assert n == 58 and max(spans) == 5 * 10_000  # 589,917 µs of events: 58 complete 10 ms windows


@settings(max_examples=60, deadline=None)
@given(st.lists(st.integers(0, 400), min_size=0, max_size=30), st.integers(1, 90), st.integers(1, 90),
       st.one_of(st.none(), st.integers(-50, 100)), st.one_of(st.none(), st.integers(0, 500)), st.booleans())
def test_regular_windows_follow_frames_windows(ts, window, stride, start, stop, keep_partial):
    t = np.sort(np.array(ts, np.int64))
    ev = make_events(np.zeros(len(t)), np.zeros(len(t)), t, np.ones(len(t)))
    want = frames.windows(ev, window, stride, start, stop, keep_partial)[:, 2:]
    first, last = (int(t[0]), int(t[-1])) if len(t) else (None, None)
    got = regular_windows(first, last, window, stride, start, stop, keep_partial)
    np.testing.assert_array_equal(got, want.reshape(-1, 2))


def test_hot_pixel_filter_equals_eventcvs_global_filter(events_dir: Path):
    import eventcv

    path = events_dir / "prophesee_evt2/sparklers_evt2.raw"
    stream = eventcv.load(str(path), sensor_size=(640, 480))
    theirs = stream.hot_pixel_filter(1.0).numpy().astype(np.int64)
    with open_recording(path, (640, 480), hot_pixel_filter=True, hot_pixel_std=1.0) as rec:
        ours = rec.read()
        assert rec.hot_pixel_mask().sum() > 0
    np.testing.assert_array_equal(np.stack([ours["x"], ours["y"], ours["t"], ours["p"]], 1).astype(np.int64), theirs)


def test_fixed_hot_pixel_list_drops_those_pixels(tmp_path: Path, events_dir: Path):
    path = events_dir / "aedat4/tonic_sample_dvxplorer.aedat4"
    ev, _ = open_recording(path).read(), None
    top = np.argsort(np.bincount(ev["y"].astype(int) * 320 + ev["x"], minlength=320 * 240))[-3:]
    (tmp_path / "hot.txt").write_text("".join(f"{p % 320},{p // 320}\n" for p in top))
    with open_recording(path, hot_pixels=tmp_path / "hot.txt") as rec:
        kept = rec.read()
        frames_ = np.concatenate([b.frames for b in rec.iter_windows(50_000, "histogram")])
    assert len(kept) == len(ev) - np.isin(ev["y"].astype(int) * 320 + ev["x"], top).sum()
    assert frames_.sum(axis=(0, 1)).reshape(-1)[top].sum() == 0


@pytest.mark.parametrize("kwargs, message", [
    (dict(batch_size=0), "batch_size must be a positive whole number"),
    (dict(batch_size=-1), "batch_size must be a positive whole number"),
    (dict(batch_size=2.5), "batch_size must be a positive whole number"),
    (dict(representation="voxel", bins=0), "bins must be a positive integer"),
])
def test_bad_batch_sizes_and_bin_counts_are_refused_before_reading(kwargs, message):
    # A batch size of -1 rendered nothing without a word; bins=0 divided by zero sizing batches.
    ev = make_events([0, 1, 2], [0, 0, 0], [0, 60_000, 120_000], [1, 0, 1])
    with pytest.raises(ValueError, match=message):
        next(EventRecording(ev, (4, 4)).iter_windows(50_000, **kwargs))
