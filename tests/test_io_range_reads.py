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


# No bound means every event, whatever its timestamp -------------------------------------------

I64 = np.iinfo(np.int64)
#: Timestamps at and past 2^62 µs (the old "to the end" sentinel), up to the int64 extremes.
FAR = [I64.min, -(1 << 62) - 1, -5, 0, 7, (1 << 62) - 1, 1 << 62, (1 << 62) + 3, I64.max - 1, I64.max]


def far_events() -> np.ndarray:
    from megaevent.events import EVENT_DTYPE

    ev = np.zeros(len(FAR), EVENT_DTYPE)
    ev["x"], ev["y"], ev["t"], ev["p"] = np.arange(len(FAR)) % 8, 1, FAR, 1
    return ev


@pytest.mark.parametrize("kind", ["array", "npz", "npy"])
def test_read_without_bounds_keeps_events_at_and_past_2_62_us(tmp_path: Path, kind: str):
    from megaevent.io import read_events

    ev = far_events()
    if kind == "npz":
        np.savez(tmp_path / "far.npz", x=ev["x"], y=ev["y"], t=ev["t"], p=ev["p"], sensor_size=np.array([8, 8]))
        src = tmp_path / "far.npz"
    elif kind == "npy":
        np.save(tmp_path / "far.npy", ev)
        src = tmp_path / "far.npy"
    else:
        src = ev
    with open_recording(src, (8, 8)) as rec:
        np.testing.assert_array_equal(rec.read()["t"], FAR)
        np.testing.assert_array_equal(rec.read_raw()["t"], FAR)
        np.testing.assert_array_equal(rec.read(t_start=1 << 62)["t"], FAR[6:])  # a start, no end
        np.testing.assert_array_equal(rec.read(t_end=1 << 62)["t"], FAR[:6])  # an end, no start
        np.testing.assert_array_equal(rec.read(-(1 << 70), 1 << 70)["t"], FAR)  # bounds past int64 are clamped
        assert rec.pixel_counts().sum() == len(FAR)
    np.testing.assert_array_equal(read_events(src, (8, 8))[0]["t"], FAR)
    shuffled = ev[::-1].copy() if kind == "array" else src
    np.testing.assert_array_equal(read_events(shuffled, (8, 8), sort=True)[0]["t"], FAR)
    np.testing.assert_array_equal(read_events(shuffled, (8, 8), sort=True, t_start=0)[0]["t"], FAR[3:])


def test_hdf5_read_without_bounds_keeps_events_before_minus_2_62_us(tmp_path: Path):
    import h5py

    ev = far_events()
    with h5py.File(tmp_path / "far.h5", "w") as f:
        for k in "xytp":
            f[k] = ev[k]
        f.attrs["width"], f.attrs["height"] = 8, 8
    with open_recording(tmp_path / "far.h5") as rec:
        np.testing.assert_array_equal(rec.read()["t"], FAR)
        np.testing.assert_array_equal(rec.read(t_end=0)["t"], FAR[:3])
        assert rec.pixel_counts().sum() == len(FAR)  # read in time chunks whose last end lies past int64


def test_eventcv_read_without_end_keeps_events_at_2_62_us(tmp_path: Path):
    # eventcv's text reader: t in µs with time_unit="us" (parsed through a double, so powers of two).
    far = [10, 20, 1 << 62, (1 << 62) + (1 << 12)]
    (tmp_path / "far.txt").write_text("".join(f"{t} {i} 1 1\n" for i, t in enumerate(far)))
    with open_recording(tmp_path / "far.txt", (8, 8), time_unit="us") as rec:
        assert rec.format == "text"
        np.testing.assert_array_equal(rec.read()["t"], far)
        np.testing.assert_array_equal(rec.read_raw()["t"], far)
        np.testing.assert_array_equal(rec.read(t_start=1 << 62)["t"], far[2:])
        np.testing.assert_array_equal(rec.read(11, (1 << 62) + 1)["t"], far[1:3])
        assert rec.pixel_counts().sum() == len(far)
