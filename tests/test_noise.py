"""Noise injection: exact against a pure-Python re-implementation, and the same bytes whatever
the thread count or batch split."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from tests import reference as ref
from megaevent import frames, noise
from megaevent.events import synthetic_stream


def sample_frames(n=3, w=12, h=9):
    ev = synthetic_stream((w, h), duration_us=n * 50_000, rate_hz=2e5, seed=1)
    return frames.render_windows(ev, (w, h), 50_000)


@pytest.mark.parametrize("preset", ["paper", "v8"])
def test_noise_matches_python_reimplementation(preset):
    batch = sample_frames()
    p = noise.PRESETS[preset]
    got = noise.inject_noise(batch, preset, seed=11)
    for i, frame in enumerate(batch):
        np.testing.assert_array_equal(got[i], ref.noise(frame, p.gain, p.dropout, p.spurious, 11, i))


def test_heavy_dropout_and_spurious_are_exact_too():
    batch = sample_frames(2)
    p = noise.NoiseParams(gain=(1.2, 1.2), dropout=(0.3, 0.6), spurious=(0.2, 0.4))
    got = noise.inject_noise(batch, p, seed=5, first_index=7)
    for i, frame in enumerate(batch):
        np.testing.assert_array_equal(got[i], ref.noise(frame, p.gain, p.dropout, p.spurious, 5, 7 + i))


def test_presets_follow_paper_and_released_recipe():
    assert noise.PRESETS["paper"] == noise.NoiseParams((0.7, 1.4), (0.0, 0.05), (0.0, 0.02))
    assert noise.PRESETS["v8"] == noise.NoiseParams((0.7, 1.4), (0.0, 0.8), (0.0, 0.02))


def test_one_batch_equals_two_batches():
    batch = sample_frames(6)
    whole = noise.inject_noise(batch, "v8", seed=3)
    parts = np.concatenate([noise.inject_noise(batch[:2], "v8", seed=3), noise.inject_noise(batch[2:], "v8", seed=3, first_index=2)])
    np.testing.assert_array_equal(whole, parts)
    assert not np.array_equal(whole, noise.inject_noise(batch, "v8", seed=4))


SCRIPT = """
import hashlib, sys, numpy as np
from megaevent import frames, noise
from megaevent.events import synthetic_stream
ev = synthetic_stream((346, 260), duration_us=2_000_000, seed=2)
f = frames.render_windows(ev, (346, 260), 50_000)
h = hashlib.sha256(f.tobytes())
h.update(noise.inject_noise(f, "v8", seed=9).tobytes())
h.update(frames.accumulate(synthetic_stream((1280, 720), 50_000, 2e7, seed=3), (1280, 720)).tobytes())
print(h.hexdigest())
"""


def test_same_bytes_with_one_and_two_threads():
    digests = set()
    for threads in ("1", "2"):
        out = subprocess.run([sys.executable, "-c", SCRIPT], env={"RAYON_NUM_THREADS": threads, "PATH": ""},
                             capture_output=True, text=True, check=True)
        digests.add(out.stdout.strip())
    assert len(digests) == 1


def test_noise_transform_gives_consecutive_indices_across_calls():
    from megaevent.transforms import Compose, Noise, ToFrame

    batch = sample_frames(5)[:4]
    t = Noise("v8", seed=2)
    got = np.concatenate([t(batch[:3]), t(batch[3])[None]])
    np.testing.assert_array_equal(got, noise.inject_noise(batch, "v8", seed=2))
    ev = synthetic_stream((12, 9), duration_us=200_000, rate_hz=2e5, seed=1)
    pipeline = Compose([ToFrame((12, 9), window_us=50_000), Noise("paper", seed=1)])
    np.testing.assert_array_equal(pipeline(ev), noise.inject_noise(frames.render_windows(ev, (12, 9)), "paper", seed=1))


def test_swap_polarity_swaps_red_and_blue_of_a_seeded_share_of_items_whatever_the_batching():
    from megaevent.transforms import SwapPolarity

    rng = np.random.default_rng(0)
    frames = rng.integers(0, 256, (400, 3, 2, 3), dtype=np.uint8)
    whole = SwapPolarity(p=0.5, seed=7)(frames)
    # Each item is either untouched or has channels 0 and 2 exchanged, green kept.
    kept = np.all(whole == frames, axis=(1, 2, 3))
    swapped = np.all(whole == frames[..., ::-1], axis=(1, 2, 3))
    assert np.all(kept | swapped) and np.array_equal(whole[..., 1], frames[..., 1])
    assert 150 < swapped.sum() < 250  # p = 0.5 over 400 items: 200 ± 10 standard deviations of 10
    # The same decisions in batches of 7 and one item at a time (indices advance per item).
    split = SwapPolarity(p=0.5, seed=7)
    assert np.array_equal(np.concatenate([split(frames[i:i + 7]) for i in range(0, 400, 7)]), whole)
    one = SwapPolarity(p=0.5, seed=7)
    assert np.array_equal(np.stack([one(f) for f in frames]), whole)
    assert not np.array_equal(SwapPolarity(p=0.5, seed=8)(frames), whole)
    assert np.array_equal(SwapPolarity(p=0.0)(frames), frames)
    assert np.array_equal(SwapPolarity(p=1.0)(frames), frames[..., ::-1])
    with pytest.raises(ValueError, match="p must lie in"):
        SwapPolarity(p=1.5)
