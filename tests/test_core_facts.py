"""The facts Python reads from the core (representation table, defaults, I2E timing, noise presets,
window rule, event record) agree with what the core does, and its typed errors carry the truth."""

from __future__ import annotations

import types
import typing

import numpy as np
import pytest

import megaevent
from megaevent import _checks, _core, frames, i2e, noise
from megaevent._columns import event_spec
from megaevent.io import regular_windows
from megaevent.io.recording import frame_nbytes

W, H = 7, 5


def stream(n=400, seed=0):
    rng = np.random.default_rng(seed)
    return megaevent.make_events(rng.integers(0, W, n), rng.integers(0, H, n), np.sort(rng.integers(0, 10_000, n)), rng.random(n) < 0.5)


def test_the_literal_type_names_the_core_representations():
    assert typing.get_args(frames.Representation) == frames.REPRESENTATIONS


@pytest.mark.parametrize("name", frames.REPRESENTATIONS)
def test_each_representation_renders_as_its_layout_says(name):
    bins = 3
    shape, dtype = _core.frame_layout(_checks.representation(name, bins=bins), W, H)
    frame = frames.render(stream(), (W, H), name, bins=bins)
    assert frame.shape == tuple(shape) and frame.dtype == np.dtype(dtype)
    assert frame_nbytes(name, (W, H), bins) == frame.nbytes
    # The channel count the docstring of frames.render states, by hand.
    channels = {"accumulate": (H, W, 3), "countmask": (H, W, 3), "histogram": (2, H, W), "timesurface": (10, H, W),
                "voxel": (bins, H, W), "exp_timesurface": (2, H, W)}
    assert frame.shape == channels[name]


@pytest.mark.parametrize("name", frames.REPRESENTATIONS)
def test_needs_time_is_what_rendering_without_timestamps_shows(name):
    ev = stream()
    spec = event_spec({k: ev[k] for k in "xyp"}, need_time=False)
    rep = _checks.representation(name)
    if name in frames.NEEDS_TIME:
        with pytest.raises(ValueError):
            _core.render_frame(spec, W, H, rep, None)
    else:
        np.testing.assert_array_equal(_core.render_frame(spec, W, H, rep, None), frames.render(ev, (W, H), name))


def test_the_defaults_are_those_the_renderers_use():
    ev = stream()
    d = frames.DEFAULTS
    assert set(d) == {"percentile", "max_window_ms", "bins", "tau_us"}
    for name in frames.REPRESENTATIONS:
        np.testing.assert_array_equal(frames.render(ev, (W, H), name), frames.render(ev, (W, H), name, **d))
    assert frames.render(ev, (W, H), "voxel").shape[0] == d["bins"]


def test_options_are_read_by_name_whatever_their_order():
    ev = stream(seed=3)
    spec = event_spec(ev, need_time=True)
    for name in frames.REPRESENTATIONS:
        # Attributes in another order than RepresentationOptions declares, and a plain object.
        rep = types.SimpleNamespace(tau_us=700.0, bins=4, max_window_ms=2.0, percentile=90.0, name=name)
        want = frames.render(ev, (W, H), name, percentile=90.0, max_window_ms=2.0, bins=4, tau_us=700.0)
        np.testing.assert_array_equal(_core.render_frame(spec, W, H, rep, None), want)
    img = np.random.default_rng(1).integers(0, 256, (2, 9, 11, 3), dtype=np.uint8)
    rep = _checks.representation("histogram")
    for v in (i2e.Published(ratio=0.2), i2e.Saccade(steps=5, C=0.3)):
        fields = vars(v)
        plain = types.SimpleNamespace(**dict(reversed(list(fields.items()))))
        np.testing.assert_array_equal(_core.i2e_frames(img, plain, rep, 4, 0), i2e.to_frames(img, "histogram", v, seed=4))


@pytest.mark.parametrize("variant", [i2e.Published(), i2e.Saccade(saccade_ms=7.5, steps=6), i2e.Saccade(saccade_ms=0.0125, steps=3)])
def test_step_times_are_the_stamps_of_the_events(variant):
    img = np.random.default_rng(2).integers(0, 256, (16, 16, 3), dtype=np.uint8)
    ev = i2e.to_events(img, variant)
    steps = i2e.step_times_us(variant)
    assert set(np.unique(ev["t"]).tolist()) <= set(steps.tolist())
    assert ev["t"].max() < i2e.span_us(variant)
    # round(k * T / steps), half away from zero, in NumPy.
    span = i2e.PUBLISHED_SPAN_US if isinstance(variant, i2e.Published) else variant.saccade_ms * 1000.0
    n = i2e.PUBLISHED_STEPS if isinstance(variant, i2e.Published) else variant.steps
    t = np.arange(n) * span / n
    np.testing.assert_array_equal(steps, np.sign(t) * np.floor(np.abs(t) + 0.5))
    assert i2e.span_us(variant) == int(np.floor(span + 0.5))


def test_the_published_step_count_is_the_kernel_axis():
    out = i2e.kernel(np.zeros((1, 4, 4, 3), np.uint8))
    assert out.shape[0] == i2e.PUBLISHED_STEPS == len(i2e.step_times_us("published"))


def test_event_records_are_event_dtype_sized():
    img = np.random.default_rng(4).integers(0, 256, (3, 8, 8, 3), dtype=np.uint8)
    records, offsets = _core.i2e_events(img, i2e.Published(), 0, 0)
    assert len(records) == offsets[-1] * megaevent.EVENT_DTYPE.itemsize


def test_noise_presets_are_the_core_ranges_and_the_default_is_paper():
    assert noise.NoiseParams() == noise.PRESETS["paper"]
    for name, p in noise.PRESETS.items():
        frames_ = np.random.default_rng(5).integers(0, 256, (3, 6, 6, 3), dtype=np.uint8)
        np.testing.assert_array_equal(noise.inject_noise(frames_, name, seed=2), noise.inject_noise(frames_, p, seed=2))


@pytest.mark.parametrize("keep_partial", [False, True])
def test_regular_windows_are_the_core_windows_of_the_same_range(keep_partial):
    t = np.sort(np.random.default_rng(6).integers(-500, 5000, 300))
    ev = megaevent.make_events(np.zeros_like(t), np.zeros_like(t), t, np.ones_like(t))
    for window, stride in ((400, None), (400, 150), (1, 7)):
        got = regular_windows(int(t[0]), int(t[-1]), window, stride, keep_partial=keep_partial)
        want = frames.windows(ev, window, stride, keep_partial=keep_partial)[:, 2:]
        np.testing.assert_array_equal(got, want)
    assert regular_windows(None, None, 10).shape == (0, 2)
    with pytest.raises(ValueError, match="whole number"):
        regular_windows(0, 100, 10.5)


def _bad_stream(seed: int, n: int = 5000):
    rng = np.random.default_rng(seed)
    x, y = rng.integers(0, W, n), rng.integers(0, H, n)
    bad = rng.choice(n, 4, replace=False)
    x[bad[:2]] = W + rng.integers(0, 50, 2)
    y[bad[2:]] = H + rng.integers(0, 50, 2)
    ev = megaevent.make_events(x, y, np.arange(n), rng.random(n) < 0.5)
    first = int(np.flatnonzero((ev["x"] >= W) | (ev["y"] >= H))[0])
    return ev, first


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("name", frames.REPRESENTATIONS)
def test_the_out_of_bounds_error_names_the_first_bad_event(seed, name):
    ev, first = _bad_stream(seed)
    for call in (lambda: frames.render(ev, (W, H), name),
                 lambda: frames.render_windows(ev, (W, H), 700, name, keep_partial=True),
                 lambda: frames.render_table(ev, (W, H), frames.windows(ev, 1500, 500), name)):
        with pytest.raises(megaevent.EventOutOfBoundsError) as info:
            call()
        e = info.value
        assert isinstance(e, ValueError)
        assert (e.index, e.x, e.y, e.width, e.height) == (first, int(ev["x"][first]), int(ev["y"][first]), W, H)
        assert f"event {first} " in str(e)


def test_a_recording_names_the_time_and_place_of_its_first_bad_event():
    from megaevent.io import EventRecording, SensorSizeError

    ev, first = _bad_stream(7)
    rec = EventRecording(ev, (W, H))
    with pytest.raises(SensorSizeError, match=rf"an event at t={int(ev['t'][first])} µs \(x={int(ev['x'][first])}, "
                                              rf"y={int(ev['y'][first])}\) lies outside the {W} x {H} sensor"):
        list(rec.iter_windows(300, "histogram", batch_size=4))
