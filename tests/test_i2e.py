"""The published I2E: bit-exact against independent NumPy and PyTorch implementations of its
definition (``docs/i2e.md``), adversarial shapes, training-mode draws, determinism, and bad input."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

import megaevent.i2e as i2e
from tests._i2e_reference import EVAL_PAIRS, TRAINING_PAIRS, natural_images, published

RATIOS = [0.12, 0.07, 0.10, 0.15]


@pytest.mark.parametrize("ratio", RATIOS)
@pytest.mark.parametrize("size", [(224, 224), (37, 53), (5, 3)])
def test_natural_images_match_numpy_reference_bit_for_bit(ratio, size):
    imgs = natural_images(3, *size, seed=size[0] + int(ratio * 100))
    np.testing.assert_array_equal(i2e.kernel(imgs, ratio=ratio), published(imgs, ratio))


@pytest.mark.parametrize(
    "shape",
    [(1, 1), (1, 17), (17, 1), (2, 2), (3, 64), (64, 3)],
    ids=["one-pixel", "1xN", "Nx1", "2x2", "3x64", "64x3"],
)
def test_adversarial_shapes_match_numpy_reference(shape):
    rng = np.random.default_rng(sum(shape))
    imgs = rng.integers(0, 256, (4, *shape, 3), dtype=np.uint8)
    for ratio in [0.0, 0.12, 1.0, 1.5]:
        np.testing.assert_array_equal(i2e.kernel(imgs, ratio=ratio), published(imgs, ratio))


def test_constant_image_fires_every_cell_on_both_polarities():
    imgs = np.full((2, 9, 11, 3), 137, dtype=np.uint8)
    out = i2e.kernel(imgs)
    assert out.shape == (8, 2, 2, 9, 11) and out.all()


def test_one_pixel_image_is_constant_and_fires_everything():
    assert i2e.kernel(np.array([[[[3, 200, 9]]]], dtype=np.uint8)).all()


def test_threshold_on_a_grey_level_step_matches_reference():
    # Range 250 with ratio 0.1 puts thr within rounding of 25 grey levels: pairs with the same
    # difference fall on both sides, so no integer threshold exists (the kernel's float path).
    rng = np.random.default_rng(5)
    imgs = rng.integers(0, 251, (3, 40, 40, 3), dtype=np.uint8)
    imgs[:, 0, 0] = 0
    imgs[:, 0, 1] = 250
    for ratio in [0.1, 0.12, 0.2, 0.04]:
        np.testing.assert_array_equal(i2e.kernel(imgs, ratio=ratio), published(imgs, ratio))


@settings(max_examples=150, deadline=None)
@given(
    imgs=arrays(np.uint8, st.tuples(st.integers(1, 3), st.integers(1, 12), st.integers(1, 12), st.just(3))),
    ratio=st.sampled_from([0.0, 0.05, 0.07, 0.1, 0.12, 0.15, 0.2, 0.5, 1.0]),
)
def test_any_image_matches_numpy_reference(imgs, ratio):
    np.testing.assert_array_equal(i2e.kernel(imgs, ratio=ratio), published(imgs, ratio))


def _torch_i2e(images: np.ndarray, ratio: float) -> np.ndarray:
    """Brief §2.1 the way the reference computes it: a ±1 3x3 convolution in PyTorch."""
    import torch
    import torch.nn.functional as F

    x = torch.from_numpy(images).permute(0, 3, 1, 2).float().div(255)
    v, _ = torch.max(x, 1, keepdim=True)
    v = F.pad(v, (1, 1, 1, 1), mode="replicate")
    weight = torch.zeros(8, 1, 3, 3)
    for t, ((ay, ax), (by, bx)) in enumerate(EVAL_PAIRS):
        weight[t, 0, ay + 1, ax + 1] = -1
        weight[t, 0, by + 1, bx + 1] = 1
    rng_ = (v.amax(dim=(2, 3), keepdim=True) - v.amin(dim=(2, 3), keepdim=True)).unsqueeze(0)
    d = F.conv2d(v, weight).permute(1, 0, 2, 3)
    out = torch.stack([d * d.ge(0).float(), -d * d.lt(0).float()], dim=2)
    return out.ge(rng_ * ratio).numpy()


def test_matches_a_pytorch_implementation():
    pytest.importorskip("torch")
    imgs = np.concatenate([natural_images(4, 64, 48, seed=9), np.full((1, 64, 48, 3), 77, np.uint8)])
    for ratio in RATIOS:
        np.testing.assert_array_equal(i2e.kernel(imgs, ratio=ratio), _torch_i2e(imgs, ratio))


def test_layout_is_step_image_polarity_row_column():
    # A single bright pixel: step 4 compares (0, 0) -> (0, +1), so the pixel left of it sees D > 0.
    img = np.zeros((1, 5, 6, 3), dtype=np.uint8)
    img[0, 2, 3] = 255
    out = i2e.kernel(img)
    assert out[4, 0, 0, 2, 2] and not out[4, 0, 1, 2, 2]
    assert out[4, 0, 1, 2, 3] and not out[4, 0, 0, 2, 3]


def test_training_mode_picks_one_reference_pair_per_step_and_image():
    imgs = natural_images(6, 20, 24, seed=3)
    candidates = [[published(imgs, 0.12, [pair] * 8)[0] for pair in step] for step in TRAINING_PAIRS]
    seen = [set() for _ in range(8)]
    for seed in range(12):
        out = i2e.kernel(imgs, training=True, seed=seed)
        for t in range(8):
            for n in range(len(imgs)):
                hits = [j for j, c in enumerate(candidates[t]) if np.array_equal(out[t, n], c[n])]
                assert hits, f"step {t} of image {n} matches no reference pair"
                seen[t].update(hits)
    assert all(len(s) >= 2 for s in seen), f"training draws stay on few pairs: {seen}"


def test_evaluation_mode_ignores_the_seed():
    imgs = natural_images(2, 16, 16, seed=1)
    np.testing.assert_array_equal(i2e.kernel(imgs, seed=1), i2e.kernel(imgs, seed=99))


def test_training_mode_is_the_same_in_one_batch_or_two():
    imgs = natural_images(7, 18, 22, seed=4)
    whole = i2e.kernel(imgs, training=True, seed=7)
    first = i2e.kernel(imgs[:3], training=True, seed=7)
    rest = i2e.kernel(imgs[3:], training=True, seed=7, first_index=3)
    np.testing.assert_array_equal(whole, np.concatenate([first, rest], axis=1))
    assert not np.array_equal(whole, i2e.kernel(imgs, training=True, seed=8))


_DIGEST = textwrap.dedent(
    """
    import hashlib, numpy as np, megaevent.i2e as i2e
    rng = np.random.default_rng(0)
    imgs = rng.integers(0, 256, (9, 33, 41, 3), dtype=np.uint8)
    h = hashlib.sha256(i2e.kernel(imgs, training=True, seed=3).tobytes())
    for ev in i2e.to_events(imgs, "saccade", seed=3):
        h.update(ev.tobytes())
    h.update(i2e.to_frames(imgs, "accumulate", i2e.Saccade(radius=3.0), seed=3).tobytes())
    print(h.hexdigest())
    """
)


def _digest(env_extra: dict) -> str:
    env = {**os.environ, **env_extra}
    return subprocess.run([sys.executable, "-c", _DIGEST], env=env, capture_output=True, text=True, check=True).stdout.strip()


def test_outputs_do_not_depend_on_thread_count_or_instruction_set():
    one = _digest({"RAYON_NUM_THREADS": "1"})
    assert _digest({"RAYON_NUM_THREADS": "2"}) == one
    assert _digest({"RAYON_NUM_THREADS": "3", "MEGAEVENT_SIMD": "scalar"}) == one
    assert _digest({"RAYON_NUM_THREADS": "2", "MEGAEVENT_SIMD": "avx2"}) == one


def test_out_buffer_is_filled_in_place_and_reused():
    imgs = natural_images(2, 10, 12, seed=2)
    out = np.ones((8, 2, 2, 10, 12), dtype=np.uint8)
    got = i2e.kernel(imgs, out=out)
    assert got.dtype == np.bool_ and np.shares_memory(got, out)
    np.testing.assert_array_equal(got, published(imgs, 0.12))


def test_single_image_is_a_batch_of_one_and_views_are_accepted():
    imgs = natural_images(2, 12, 30, seed=6)
    np.testing.assert_array_equal(i2e.kernel(imgs[0]), published(imgs[:1], 0.12))
    strided = imgs[:, ::2, ::3]  # not contiguous
    np.testing.assert_array_equal(i2e.kernel(strided), published(np.ascontiguousarray(strided), 0.12))


def test_empty_batch_gives_an_empty_array():
    out = i2e.kernel(np.zeros((0, 4, 5, 3), dtype=np.uint8))
    assert out.shape == (8, 0, 2, 4, 5) and out.dtype == np.bool_


@pytest.mark.parametrize(
    "images, error",
    [
        (np.zeros((1, 4, 4, 3), dtype=np.float32), TypeError),
        (np.zeros((1, 4, 4, 3), dtype=np.int64), TypeError),
        (np.zeros((1, 4, 4, 4), dtype=np.uint8), ValueError),
        (np.zeros((4, 4), dtype=np.uint8), ValueError),
        (np.zeros((1, 0, 4, 3), dtype=np.uint8), ValueError),
        (np.zeros((1, 4, 0, 3), dtype=np.uint8), ValueError),
        (np.zeros((2, 1, 4, 4, 3), dtype=np.uint8), ValueError),
    ],
    ids=["float", "int64", "four-channels", "2-d", "zero-height", "zero-width", "5-d"],
)
def test_bad_images_raise_clear_errors(images, error):
    for call in (i2e.kernel, i2e.to_events, i2e.to_frames):
        with pytest.raises(error):
            call(images)


def test_the_binding_refuses_images_it_cannot_read_in_place():
    # The Python layer hands over C-contiguous (N, H, W, 3) arrays; the binding still checks,
    # so a direct caller gets an error, never a read past the buffer or a wrong stride.
    from megaevent import _core

    variant = i2e.Published()  # read by attribute name
    with pytest.raises(ValueError, match="3 channels|RGB"):
        _core.i2e_events(np.zeros((1, 4, 4, 4), dtype=np.uint8), variant, 0, 0)
    with pytest.raises(ValueError, match="contiguous"):
        _core.i2e_events(np.zeros((1, 4, 6, 3), dtype=np.uint8)[:, :, ::2], variant, 0, 0)
    with pytest.raises(ValueError, match="contiguous"):
        _core.i2e_events(np.asfortranarray(np.zeros((2, 4, 4, 3), dtype=np.uint8)), variant, 0, 0)


@pytest.mark.parametrize("ratio", [-0.1, float("nan"), float("inf")])
def test_bad_ratio_is_rejected(ratio):
    with pytest.raises(ValueError, match="ratio"):
        i2e.kernel(np.zeros((1, 3, 3, 3), dtype=np.uint8), ratio=ratio)


def test_bad_out_and_seed_are_rejected():
    imgs = np.zeros((1, 3, 3, 3), dtype=np.uint8)
    with pytest.raises(ValueError, match="out"):
        i2e.kernel(imgs, out=np.zeros((8, 1, 2, 3, 4), dtype=bool))
    with pytest.raises(ValueError, match="out"):
        i2e.kernel(imgs, out=np.zeros((8, 1, 2, 3, 3), dtype=np.float32))
    with pytest.raises(ValueError, match="seed"):
        i2e.kernel(imgs, seed=-1)


def test_published_events_are_the_bool_array_in_time_order():
    imgs = natural_images(2, 14, 19, seed=8)
    cells = i2e.kernel(imgs, training=True, seed=5)
    for n, ev in enumerate(i2e.to_events(imgs, i2e.Published(training=True), seed=5)):
        assert np.all(np.diff(ev["t"]) >= 0)
        step = ev["t"] // 3750
        assert np.array_equal(np.unique(ev["t"]) % 3750, np.zeros(len(np.unique(ev["t"]))))
        rebuilt = np.zeros((8, 2, 14, 19), dtype=bool)
        rebuilt[step, (ev["p"] < 0).astype(int), ev["y"], ev["x"]] = True
        np.testing.assert_array_equal(rebuilt, cells[:, n])
        assert len(ev) == cells[:, n].sum()
    unsigned = i2e.to_events(imgs[0], signed=False)
    assert set(np.unique(unsigned["p"])) <= {0, 1}


def test_step_times_are_spread_over_the_span():
    assert i2e.step_times_us("published").tolist() == [0, 3750, 7500, 11250, 15000, 18750, 22500, 26250]
    assert i2e.span_us("published") == 30_000
    t = i2e.step_times_us(i2e.Saccade(saccade_ms=30, steps=24))
    assert t[0] == 0 and t[-1] == 28_750 and np.all(np.diff(t) == 1250)
