"""Fused image-to-frame equals rendering the event list with ``megaevent.frames``."""

from __future__ import annotations

import numpy as np
import pytest

import megaevent.frames as frames
import megaevent.i2e as i2e
from tests._i2e_reference import natural_images

VARIANTS = {
    "published": i2e.Published(),
    "published-training": i2e.Published(ratio=0.07, training=True),
    "saccade": i2e.Saccade(),
    "saccade-fine": i2e.Saccade(radius=3.0, C=0.05, steps=12, saccade_ms=20.0),
}


def _images():
    textured = np.random.default_rng(3).integers(0, 256, (1, 9, 13, 3), dtype=np.uint8).repeat(3, axis=1).repeat(3, axis=2)
    return np.concatenate([natural_images(2, 27, 39, seed=5), textured, np.full((1, 27, 39, 3), 90, np.uint8)])


@pytest.mark.parametrize("variant", VARIANTS, ids=list(VARIANTS))
@pytest.mark.parametrize("representation", frames.REPRESENTATIONS)
def test_fused_frame_equals_render_of_the_events(variant, representation):
    v = VARIANTS[variant]
    imgs = _images()
    kw = dict(percentile=95.0, max_window_ms=30.0, bins=4, tau_us=4_000.0)
    fused = i2e.to_frames(imgs, representation, v, seed=2, first_index=7, **kw)
    events = i2e.to_events(imgs, v, seed=2, first_index=7)
    assert fused.shape[0] == len(imgs)
    for n, ev in enumerate(events):
        want = frames.render(ev, (imgs.shape[2], imgs.shape[1]), representation, t_end=i2e.span_us(v), **kw)
        np.testing.assert_array_equal(fused[n], want, err_msg=f"image {n}")


@pytest.mark.parametrize("percentile", [0.0, 50.0, 90.0, 99.0, 100.0])
def test_accumulate_percentiles_equal_render(percentile):
    imgs = natural_images(3, 64, 64, seed=12)
    for v in ("published", "saccade"):
        fused = i2e.to_frames(imgs, "accumulate", v, percentile=percentile)
        for n, ev in enumerate(i2e.to_events(imgs, v)):
            np.testing.assert_array_equal(fused[n], frames.accumulate(ev, (64, 64), percentile))


def test_constant_image_accumulates_to_red_and_flat_saccade_to_white():
    flat = np.full((5, 6, 3), 200, dtype=np.uint8)
    # Published: every cell fires, ON and OFF tie at every pixel and ties go to ON (red).
    assert np.array_equal(i2e.to_frames(flat), np.broadcast_to(np.array([255, 0, 0], np.uint8), (5, 6, 3)))
    assert np.all(i2e.to_frames(flat, variant="saccade") == 255)


def test_single_image_gives_one_frame_and_batches_split_freely():
    imgs = natural_images(4, 20, 20, seed=4)
    whole = i2e.to_frames(imgs, "countmask", i2e.Published(training=True), seed=3)
    np.testing.assert_array_equal(i2e.to_frames(imgs[1], "countmask", i2e.Published(training=True), seed=3, first_index=1), whole[1])
    halves = np.concatenate(
        [
            i2e.to_frames(imgs[:2], "countmask", i2e.Published(training=True), seed=3),
            i2e.to_frames(imgs[2:], "countmask", i2e.Published(training=True), seed=3, first_index=2),
        ]
    )
    np.testing.assert_array_equal(whole, halves)


def test_bad_representation_arguments_are_rejected():
    img = np.zeros((4, 4, 3), dtype=np.uint8)
    with pytest.raises(ValueError, match="representation"):
        i2e.to_frames(img, "rgb")
    with pytest.raises(ValueError, match="percentile"):
        i2e.to_frames(img, "accumulate", percentile=120.0)
    with pytest.raises(ValueError, match="bins"):
        i2e.to_frames(img, "voxel", bins=0)
