"""The saccade I2E (docs/i2e.md): equal to an independent NumPy implementation of the written
model, deterministic, and with the documented event statistics."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import megaevent.i2e as i2e
from tests._i2e_reference import natural_images, saccade, saccade_path


@pytest.mark.parametrize(
    "params",
    [dict(), dict(radius=3.5, C=0.1), dict(steps=7, saccade_ms=12.5, radius=1.2, C=0.3), dict(radius=6.0, C=0.05, steps=10)],
    ids=["defaults", "wide", "few-steps", "many-levels"],
)
def test_events_equal_the_numpy_model(params):
    imgs = natural_images(3, 29, 41, seed=11)
    got = i2e.to_events(imgs, i2e.Saccade(**params), seed=4, first_index=10)
    assert sum(len(ev) for ev in got) > 0
    for n, ev in enumerate(got):
        np.testing.assert_array_equal(ev, saccade(imgs[n], **params, seed=4, index=10 + n))


def test_large_images_processed_in_bands_equal_the_numpy_model():
    # Wide images are processed a band of rows at a time; the event order must not show it.
    imgs = np.random.default_rng(2).integers(0, 256, (2, 12, 40, 3), dtype=np.uint8).repeat(5, axis=1).repeat(8, axis=2)
    got = i2e.to_events(imgs, i2e.Saccade(radius=3.0), seed=9)
    for n, ev in enumerate(got):
        assert len(ev) > 1000
        np.testing.assert_array_equal(ev, saccade(imgs[n], radius=3.0, seed=9, index=n))


@settings(max_examples=25, deadline=None)
@given(h=st.integers(1, 9), w=st.integers(1, 9), seed=st.integers(0, 2**64 - 1), data=st.data())
def test_small_and_degenerate_images_equal_the_numpy_model(h, w, seed, data):
    img = np.asarray(data.draw(st.lists(st.integers(0, 255), min_size=h * w * 3, max_size=h * w * 3)), dtype=np.uint8).reshape(h, w, 3)
    np.testing.assert_array_equal(i2e.to_events(img, i2e.Saccade(radius=2.5), seed=seed), saccade(img, radius=2.5, seed=seed))


def test_path_rests_then_moves_half_a_circle_to_the_radius():
    pts = np.array(saccade_path(24, 2.0, seed=1, index=0))
    dist = np.hypot(pts[:, 0], pts[:, 1])
    assert dist[0] < 0.3 and abs(dist[-1] - 2.0) < 1e-12 and np.all(dist <= 2.0 + 1e-12)


@pytest.mark.parametrize("value", [0, 1, 77, 254, 255])
def test_flat_image_gives_no_events(value):
    imgs = np.full((2, 23, 31, 3), value, dtype=np.uint8)
    for params in [i2e.Saccade(), i2e.Saccade(radius=9.0, C=0.01)]:
        assert all(len(ev) == 0 for ev in i2e.to_events(imgs, params))


def test_events_lie_only_within_reach_of_an_edge():
    img = np.full((30, 60, 3), 40, dtype=np.uint8)
    img[:, 30:] = 200  # one vertical edge between x = 29 and 30
    for seed in range(6):
        ev = i2e.to_events(img, i2e.Saccade(radius=3.0), seed=seed)
        assert len(ev) > 0
        # A pixel's samples move at most `radius` px, plus one px of bilinear footprint.
        assert np.all(np.abs(ev["x"].astype(int) - 29.5) <= 3.0 + 1.5)


def test_timestamps_are_the_step_times_within_the_saccade():
    imgs = natural_images(2, 30, 30, seed=3)
    for params in [i2e.Saccade(), i2e.Saccade(saccade_ms=7.3, steps=11)]:
        steps = set(i2e.step_times_us(params).tolist())
        for ev in i2e.to_events(imgs, params, seed=2):
            assert np.all((ev["t"] >= 0) & (ev["t"] < i2e.span_us(params)))
            assert set(np.unique(ev["t"]).tolist()) <= steps
            assert np.all(np.diff(ev["t"]) >= 0)
    # Defaults: 24 steps over 30 ms, the events span about 28.7 ms as the authors' notes say.
    blocks = np.random.default_rng(1).integers(0, 256, (16, 16, 3), dtype=np.uint8)
    ev = i2e.to_events(blocks.repeat(4, axis=0).repeat(4, axis=1), "saccade")
    assert ev["t"].min() == 0 and ev["t"].max() == 28_750


def test_a_change_spanning_several_C_fires_several_events_in_one_step():
    img = np.zeros((8, 40, 3), dtype=np.uint8)
    img[:, 20:] = 255
    ev = i2e.to_events(img, i2e.Saccade(radius=6.0, steps=6, C=0.15), seed=0)
    keys = ev[["x", "y", "t"]]
    _, counts = np.unique(keys, return_counts=True)
    assert counts.max() > 1
    # ln(260 / 5) / 0.15 = 26.3: a pixel crossing the whole edge at once fires up to 26 events.
    assert counts.max() <= 26


@pytest.mark.parametrize("pattern", ["checkerboard", "bars", "disk"])
def test_polarity_is_balanced_on_symmetric_patterns(pattern):
    yy, xx = np.mgrid[0:64, 0:64]
    if pattern == "checkerboard":
        mask = ((yy // 8) + (xx // 8)) % 2 == 0
    elif pattern == "bars":
        mask = (xx // 6) % 2 == 0
    else:
        mask = (yy - 31.5) ** 2 + (xx - 31.5) ** 2 < 20**2
    img = np.where(mask[..., None], 180, 60).astype(np.uint8).repeat(3, axis=2)
    on = off = 0
    for seed in range(8):
        ev = i2e.to_events(img, "saccade", seed=seed)
        on += int((ev["p"] > 0).sum())
        off += int((ev["p"] < 0).sum())
    assert on > 0 and off > 0
    assert 0.4 < on / (on + off) < 0.6, (on, off)


def test_same_seed_same_events_and_seeds_differ():
    imgs = natural_images(3, 40, 40, seed=2)
    a = i2e.to_events(imgs, "saccade", seed=5)
    b = i2e.to_events(imgs, "saccade", seed=5)
    c = i2e.to_events(imgs, "saccade", seed=6)
    assert all(np.array_equal(x, y) for x, y in zip(a, b))
    assert not all(np.array_equal(x, y) for x, y in zip(a, c))


def test_one_batch_or_two_give_the_same_events():
    imgs = natural_images(5, 24, 24, seed=9)
    whole = i2e.to_events(imgs, "saccade", seed=1)
    parts = i2e.to_events(imgs[:2], "saccade", seed=1) + i2e.to_events(imgs[2:], "saccade", seed=1, first_index=2)
    assert all(np.array_equal(x, y) for x, y in zip(whole, parts))


def test_zero_radius_never_moves_and_fires_nothing():
    assert len(i2e.to_events(natural_images(1, 20, 20)[0], i2e.Saccade(radius=0.0))) == 0


@pytest.mark.parametrize(
    "params, match",
    [
        (dict(steps=0), "steps"),
        (dict(steps=2.5), "steps"),
        (dict(C=0.0), "C"),
        (dict(C=float("nan")), "C"),
        (dict(radius=-1.0), "radius"),
        (dict(radius=1000.0), "radius"),
        (dict(saccade_ms=0.0), "saccade_ms"),
        (dict(saccade_ms=float("inf")), "saccade_ms"),
    ],
)
def test_bad_saccade_parameters_are_rejected(params, match):
    img = np.zeros((4, 4, 3), dtype=np.uint8)
    with pytest.raises(ValueError, match=match):
        i2e.to_events(img, i2e.Saccade(**params))
    with pytest.raises(ValueError, match=match):
        i2e.to_frames(img, variant=i2e.Saccade(**params))


def test_unknown_variant_is_rejected():
    with pytest.raises(ValueError, match="variant"):
        i2e.to_events(np.zeros((4, 4, 3), dtype=np.uint8), "v2e")
