"""Bad input gets a clear Python exception, never a panic or a silently wrong frame."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from megaevent import frames, i2e, noise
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


@pytest.mark.parametrize("render", [
    lambda ev, t_end: frames.exp_time_surface(ev, (2, 1), t_end=t_end),
    lambda ev, t_end: frames.time_surface(ev, (2, 1), t_end=t_end),
    lambda ev, t_end: frames.render_table(ev, (2, 1), [[0, 2, 0, t_end]], "exp_timesurface"),
])
def test_time_surfaces_refuse_events_after_t_end(render):
    # Such an event has a negative age: values above 1, infinite for the decay.
    ev = make_events([0, 1], [0, 0], [0, 1_000_000], [1, 1])
    with pytest.raises(ValueError, match=r"t = 1000000 µs comes after t_end = 1000 µs"):
        render(ev, 1000)
    # An event at t_end itself has age 0 (EventCV measures ages from the last event).
    assert render(ev, 1_000_000).max() == 1.0


def test_uint64_times_past_int64_are_refused_not_saturated():
    ev = np.zeros(3, [("x", "u2"), ("y", "u2"), ("t", "<u8"), ("p", "u1")])
    ev["t"] = [2**63 - 10, 2**63 + 5, 2**64 - 1]
    for run in (lambda: frames.voxel_grid(ev, (1, 1), bins=3), lambda: frames.windows(ev, 5)):
        with pytest.raises(ValueError, match=r"t\[1\] = 9223372036854775813 µs does not fit an int64"):
            run()


@pytest.mark.parametrize("columns, message", [
    (([65541], [0], [0], [1]), r"x values span \[65541, 65541\], outside uint16"),
    (([-1], [0], [0], [1]), r"x values span \[-1, -1\]"),
    (([0], [0], [2**63 + 5], [1]), r"t values span .* outside int64"),
    (([1.7], [0], [0], [1]), r"x must hold whole numbers, got 1.7"),
    (([1], [0], [float("nan")], [1]), r"t must hold whole numbers, got nan"),
])
def test_make_events_refuses_values_it_would_wrap_or_truncate(columns, message):
    with pytest.raises(ValueError, match=message):
        make_events(*columns)


def test_make_events_keeps_whole_floats_and_the_full_field_range():
    ev = make_events([0.0, 65535], [3.0, 0], [-(2**63), 2**63 - 1], [1, -1])
    assert ev["x"].tolist() == [0, 65535] and ev["y"].tolist() == [3, 0]
    assert ev["t"].tolist() == [-(2**63), 2**63 - 1] and ev["p"].tolist() == [1, 0]


@pytest.mark.parametrize("table, message", [
    (np.array([[0, 1.9, 0, 10]]), r"row 0 column 1 is 1.9"),
    (np.array([[0, 2, 0, 2**63]], np.uint64), r"row 0 column 3 is 9223372036854775808"),
    (np.array([[0, 2, 0, np.inf]]), r"row 0 column 3 is inf"),
    (np.zeros((1, 4), bool), "must hold integers"),
    (np.zeros((1, 3)), r"shape \(K, 4\)"),
])
def test_render_table_refuses_entries_it_would_truncate_or_wrap(table, message):
    ev = make_events([0, 1], [0, 0], [0, 5], [1, 1])
    with pytest.raises(ValueError, match=message):
        frames.render_table(ev, (2, 1), table, "histogram")
    # Whole floats are the same table.
    whole = frames.render_table(ev, (2, 1), np.array([[0, 2.0, 0, 10]]), "histogram")
    assert whole.sum() == 2


@pytest.mark.parametrize("kwargs", [dict(seed=1.5), dict(seed=None), dict(seed="1"), dict(seed=-1), dict(first_index=0.5), dict(first_index=2**64 - 1)])
def test_noise_and_i2e_refuse_seeds_they_would_truncate_or_wrap(kwargs):
    # A batch of two: first_index 2**64 - 1 would give the second image index 0, the first's of another call.
    batch = np.full((2, 4, 4, 3), 100, np.uint8)
    with pytest.raises(ValueError, match="seed and first_index must be whole numbers"):
        noise.inject_noise(batch, "v8", **kwargs)
    with pytest.raises(ValueError, match="seed and first_index must be whole numbers"):
        i2e.to_events(batch, **kwargs)
    # Whole floats and NumPy integers are the same seed.
    np.testing.assert_array_equal(noise.inject_noise(batch, "v8", seed=2.0), noise.inject_noise(batch, "v8", seed=np.uint64(2)))


@pytest.mark.parametrize("run, name", [
    (lambda ev: frames.windows(ev, float("inf")), "window_us"),
    (lambda ev: frames.windows(ev, 2**63), "window_us"),
    (lambda ev: frames.windows(ev, 2, start_us=5.5), "start_us"),
    (lambda ev: frames.windows(ev, 2, stop_us=float("nan")), "stop_us"),
    (lambda ev: frames.render(ev, (2, 1), "voxel", bins=float("inf")), "bins"),
    (lambda ev: frames.render(ev, (float("inf"), 1)), "sensor_size"),
])
def test_infinite_or_out_of_range_parameters_are_value_errors_naming_them(run, name):
    ev = make_events([0, 1], [0, 0], [0, 5], [1, 1])
    with pytest.raises(ValueError, match=name):
        run(ev)


def test_a_masked_array_is_refused_rather_than_its_mask_ignored():
    ev = make_events([0, 1], [0, 0], [0, 5], [1, 1])
    with pytest.raises(TypeError, match="masked array"):
        frames.accumulate(np.ma.masked_array(ev, mask=[(False,) * 4, (True,) * 4]), (2, 1))
