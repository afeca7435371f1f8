"""Bad input gets a clear Python exception, never a panic or a silently wrong frame."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from megaevent import frames, noise
from megaevent.events import make_events

EV = make_events([0, 1, 2], [0, 1, 1], [0, 10, 20], [1, 0, 1])


def test_event_outside_sensor_names_index_and_position():
    with pytest.raises(ValueError, match=r"event 2 at x=2, y=1 lies outside the 2 x 2 sensor"):
        frames.accumulate(EV, (2, 2))


def test_negative_coordinates_are_outside():
    ev = np.array([(-1, 0, 0, 1)], dtype=[("x", "i2"), ("y", "i2"), ("t", "i8"), ("p", "i1")])
    with pytest.raises(ValueError, match="outside"):
        frames.histogram(ev, (4, 4))


def test_outside_error_in_batch_names_global_event_index():
    ev = make_events([0] * 10 + [99], [0] * 11, np.arange(11) * 10_000, [1] * 11)
    with pytest.raises(ValueError, match="event 10 at x=99"):
        frames.render_windows(ev, (4, 4), 20_000, keep_partial=True)


@pytest.mark.parametrize("n", [1_000, 300_000])
@pytest.mark.parametrize("render", [frames.time_surface, frames.exp_time_surface, frames.voxel_grid])
def test_time_frames_name_the_event_outside_the_sensor(render, n):
    # 300k events scatter band by band from four slices of the stream: the index must still be
    # the event's own, not its place in a slice.
    x = np.arange(n) % 333
    x[n - 7] = 5000
    ev = make_events(x, np.arange(n) % 301, np.arange(n), np.arange(n) % 2)
    with pytest.raises(ValueError, match=rf"event {n - 7} at x=5000, y=\d+ lies outside the 333 x 301 sensor"):
        render(ev, (333, 301))


def test_unsorted_timestamps_are_rejected_for_windowing():
    ev = make_events([0, 0, 0], [0, 0, 0], [0, 20, 10], [1, 1, 1])
    with pytest.raises(ValueError, match=r"sorted: t\[2\] = 10 comes after t\[1\] = 20"):
        frames.windows(ev)


@pytest.mark.parametrize("size", [(0, 4), (4, 0), (-1, 3), (3,), "ab", (4.5, 4), (4, 4, 3), (4, 4, 2, 1), (4, 4, 0), None])
def test_bad_sensor_size(size):
    with pytest.raises(ValueError, match="sensor"):
        frames.accumulate(EV, size)


@pytest.mark.parametrize("polarities", [1, 2])
def test_tonic_sensor_size_with_polarities_renders_like_width_and_height(polarities):
    for rep in frames.REPRESENTATIONS:
        np.testing.assert_array_equal(frames.render(EV, (4, 4, polarities), rep), frames.render(EV, (4, 4), rep))
    np.testing.assert_array_equal(frames.render_windows(EV, (4, 4, polarities), 10), frames.render_windows(EV, (4, 4), 10))


def test_missing_field_and_mismatched_lengths():
    no_p = np.zeros(3, dtype=[("x", "u2"), ("y", "u2"), ("t", "i8")])
    with pytest.raises(ValueError, match=r"lack field\(s\) \['p'\]"):
        frames.accumulate(no_p, (4, 4))
    with pytest.raises(ValueError, match="different lengths"):
        frames.accumulate({"x": np.zeros(3, "u2"), "y": np.zeros(2, "u2"), "p": np.zeros(3, "u1")}, (4, 4))


def test_timesurface_without_time_field():
    no_t = np.zeros(3, dtype=[("x", "u2"), ("y", "u2"), ("p", "u1")])
    assert frames.accumulate(no_t, (4, 4)).shape == (4, 4, 3)
    with pytest.raises(ValueError, match="lack field"):
        frames.time_surface(no_t, (4, 4))


def test_float_and_byte_swapped_fields_are_type_errors():
    ev = np.zeros(3, dtype=[("x", "f4"), ("y", "u2"), ("t", "i8"), ("p", "u1")])
    with pytest.raises(TypeError, match="'x' is float32"):
        frames.accumulate(ev, (4, 4))
    ev = np.zeros(3, dtype=[("x", ">u2"), ("y", "u2"), ("t", "i8"), ("p", "u1")])
    with pytest.raises(TypeError, match="byte order"):
        frames.accumulate(ev, (4, 4))


def test_not_an_event_array():
    with pytest.raises(TypeError, match="structured array"):
        frames.accumulate(np.zeros((3, 4)), (4, 4))


@pytest.mark.parametrize("kwargs", [dict(percentile=101), dict(percentile=-1), dict(percentile=float("nan"))])
def test_percentile_out_of_range(kwargs):
    with pytest.raises(ValueError, match="percentile"):
        frames.render(EV, (4, 4), **kwargs)


def test_unknown_representation_and_bad_window():
    with pytest.raises(ValueError, match="unknown representation"):
        frames.render(EV, (4, 4), "rgb")
    with pytest.raises(ValueError, match="positive"):
        frames.windows(EV, 0)
    with pytest.raises(ValueError, match="bins"):
        frames.voxel_grid(EV, (4, 4), bins=0)


def test_noise_rejects_bad_frames_and_params():
    with pytest.raises(ValueError, match="uint8"):
        noise.inject_noise(np.zeros((4, 4, 3), np.float32))
    with pytest.raises(ValueError, match="preset"):
        noise.inject_noise(np.zeros((4, 4, 3), np.uint8), "loud")
    with pytest.raises(ValueError, match="ordered"):
        noise.inject_noise(np.zeros((4, 4, 3), np.uint8), noise.NoiseParams(dropout=(0.5, 0.1)))


@pytest.mark.parametrize("bad", [{"window_us": 50.5}, {"window_us": float("nan")}, {"stride_us": 2.5}])
def test_fractional_window_lengths_are_refused_not_truncated(bad):
    kwargs = {"window_us": 10, **bad}
    with pytest.raises(ValueError, match="whole number of microseconds"):
        frames.windows(EV, **kwargs)


def test_a_fractional_t_end_or_bin_count_is_refused():
    with pytest.raises(ValueError, match="t_end must be a whole number"):
        frames.render(EV, (4, 4), "timesurface", t_end=10.5)
    with pytest.raises(ValueError, match="bins must be a positive integer"):
        frames.render(EV, (4, 4), "voxel", bins=float("nan"))


def test_a_corrupt_timestamp_that_stretches_the_stream_is_an_error_not_an_abort():
    # One timestamp 2^62 µs out: 9e13 windows of 50 ms, which used to grow a table until the
    # allocation failed and the process aborted.
    ev = make_events([0, 1], [0, 0], [0, 1 << 62], [1, 0])
    with pytest.raises(ValueError, match=r"windows of 50000 µs .* do not fit in memory"):
        frames.windows(ev, 50_000)
    with pytest.raises(ValueError, match="do not fit in memory"):
        frames.render_windows(ev, (4, 4), 50_000)


def test_windows_at_the_end_of_the_int64_range_do_not_wrap():
    top = np.iinfo(np.int64).max
    ev = make_events([0, 1], [0, 0], [top - 10, top - 1], [1, 0])
    np.testing.assert_array_equal(frames.windows(ev, 10), [[0, 2, top - 10, top]])
    assert len(frames.windows(ev, 50_000)) == 0
    np.testing.assert_array_equal(frames.windows(ev, 50_000, keep_partial=True), [[0, 2, top - 10, top]])


# 10^13 bins of float32 on 12 pixels is 480 TB: more than any machine's address space, so the
# allocation fails everywhere, whatever the overcommit policy.
HUGE_BINS = 10**13


def test_a_frame_too_large_to_allocate_is_a_memory_error_not_a_panic():
    one = make_events([1], [2], [5], [1])
    with pytest.raises(MemoryError, match="Unable to allocate"):
        frames.voxel_grid(one, (4, 3), bins=HUGE_BINS)
    # A shape whose element count overflows is refused before any allocation.
    with pytest.raises(MemoryError, match="does not fit in memory"):
        frames.voxel_grid(one, (4, 1), bins=2**62)


def test_a_stack_of_frames_too_large_to_allocate_is_a_memory_error_not_an_abort():
    # Run apart: the build before this check aborted the interpreter, which would take the test
    # session down with it.
    code = (
        "from megaevent import frames, make_events\n"
        "ev = make_events([1, 2], [1, 2], [0, 10], [1, 0])\n"
        "for run in (lambda: frames.render_windows(ev, (4, 3), 5, 'voxel', bins=%d),\n"
        "            lambda: frames.render_table(ev, (4, 3), frames.windows(ev, 5), 'voxel', bins=%d)):\n"
        "    try:\n"
        "        run()\n"
        "    except MemoryError as e:\n"
        "        print('MemoryError:', e)\n" % (HUGE_BINS, HUGE_BINS)
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr[-2000:]
    assert done.stdout.count("MemoryError: cannot allocate") == 2, done.stdout
