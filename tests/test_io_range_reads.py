"""A range read equals the full read filtered by time, and windows hold every event of their span,
whatever the batch size: eventcv's own EVT 3.0 slice stops early after a TIME_LOW that steps back."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from megaevent.io import open_recording

EVT3 = "prophesee_evt3/expelliarmus_evt3_sample.raw"


def test_evt3_range_read_ending_after_a_backwards_time_low_keeps_every_event(events_dir: Path):
    with open_recording(events_dir / EVT3, (1280, 720)) as rec:
        full = rec.read()
        t = full["t"]
        part = rec.read(int(t[0]), 11719467)  # eventcv's slice alone gives 20121 of these 20521 events
        np.testing.assert_array_equal(part, full[t < 11719467])


@pytest.mark.parametrize("name, size", [(EVT3, (1280, 720)), ("prophesee_evt2/sparklers_evt2.raw", (640, 480)),
                                        ("rosbag_event_camera_msgs/event_camera_py_test_events_1.bag", None),
                                        ("aedat4/tonic_sample_dvxplorer.aedat4", None)])
def test_many_range_reads_equal_the_full_read_filtered_by_time(events_dir: Path, name, size):
    with open_recording(events_dir / name, size) as rec:
        full = rec.read()
        t = full["t"]
        first, last = int(t[0]), int(t[-1])
        rng = np.random.default_rng(0)
        ends = list(rng.integers(first, last + 2, 150)) + [int(v) + d for v in t[:: max(1, len(t) // 40)] for d in (0, 1)]
        for t1 in ends:
            t0 = int(rng.integers(first - 10, int(t1) + 1))
            lo, hi = np.searchsorted(t, [t0, int(t1)])
            got = rec.read(t0, int(t1))
            assert len(got) == hi - lo, (t0, int(t1))
            np.testing.assert_array_equal(got, full[lo:hi])


@pytest.mark.parametrize("window_us, batch_size", [(37, 1), (37, 7), (113, 3), (1000, None)])
def test_evt3_windows_hold_every_event_of_their_span_whatever_the_batch_size(events_dir: Path, window_us, batch_size):
    with open_recording(events_dir / EVT3, (1280, 720)) as rec:
        t = rec.read()["t"]
        table = rec.windows(window_us)
        want = np.searchsorted(t, table[:, 1]) - np.searchsorted(t, table[:, 0])
        got, per_frame = [], []
        for b in rec.iter_windows(window_us, "histogram", batch_size=batch_size, prefetch=False):
            got.append(b.n_events)
            per_frame.append(b.frames.reshape(len(b), -1).sum(1))  # a histogram holds each event of its window once
        np.testing.assert_array_equal(np.concatenate(got), want)
        np.testing.assert_array_equal(np.concatenate(per_frame), want)
