"""The fused augmentation kernel (``_core.augment_frames``) against torch's antialiased bicubic
``interpolate`` and a plain NumPy version of the same separable filter written here; ``Augment``
against the authors' order built from ``inject_noise`` and torch; the in-memory I2E frames of an
RGB stream (``_core.convert_frames``) against decode + resize + ``i2e.to_frames``."""

from __future__ import annotations

import hashlib
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")
F = torch.nn.functional

import megaevent  # noqa: E402
from megaevent import _core, i2e  # noqa: E402
from megaevent.noise import PRESETS, NoiseParams, inject_noise  # noqa: E402
from megaevent.train import Augment, StreamConfig, crop_box, open_stream, preset  # noqa: E402
from megaevent.train.synthetic import write_places  # noqa: E402

torch.set_num_threads(1)
V8 = PRESETS["v8"]


def torch_crop(x: np.ndarray, box, size: int) -> np.ndarray:
    """(H, W, 3) float32 -> (3, size, size): swap, crop, torch's bicubic with antialias."""
    top, left, h, w, swap = (int(v) for v in box)
    if swap:
        x = x[..., ::-1]
    crop = torch.from_numpy(np.ascontiguousarray(x[top:top + h, left:left + w])).permute(2, 0, 1)[None]
    return F.interpolate(crop, size=(size, size), mode="bicubic", align_corners=False, antialias=True)[0].numpy()


def numpy_weights(n_in: int, n_out: int) -> np.ndarray:
    """(n_out, n_in) matrix of Pillow's separable bicubic (a = -0.5), support scaled when reducing."""
    scale = n_in / n_out
    support, inv = (2.0 * scale, 1.0 / scale) if scale >= 1 else (2.0, 1.0)
    m = np.zeros((n_out, n_in))
    for i in range(n_out):
        center = scale * (i + 0.5)
        lo, hi = max(int(center - support + 0.5), 0), min(int(center + support + 0.5), n_in)
        x = np.abs((np.arange(lo, hi) - center + 0.5) * inv)
        a = -0.5
        w = np.where(x < 1, ((a + 2) * x - (a + 3)) * x * x + 1, np.where(x < 2, ((a * x - 5 * a) * x + 8 * a) * x - 4 * a, 0))
        m[i, lo:hi] = w / w.sum()
    return m


def numpy_crop(x: np.ndarray, box, size: int) -> np.ndarray:
    top, left, h, w, swap = (int(v) for v in box)
    crop = x[top:top + h, left:left + w].astype(np.float64)
    if swap:
        crop = crop[..., ::-1]
    return np.einsum("yi,ijc,xj->cyx", numpy_weights(h, size), crop, numpy_weights(w, size))


def random_boxes(rng, n, height, width):
    """Crops that enlarge, reduce, keep the size, touch each border, some swapped."""
    fixed = [(0, 0, height, width, 0), (0, 0, 17, 23, 1), (height - 9, width - 40, 9, 40, 0), (4, 7, 30, 30, 1)]
    boxes = fixed[:n]
    while len(boxes) < n:
        top, left, h, w = crop_box(rng, height, width, (0.08, 1.0), (0.5, 2.0))
        boxes.append((top, left, h, w, int(rng.random() < 0.5)))
    return np.array(boxes, np.int64)


@pytest.mark.parametrize("size", [32, 57])
def test_crop_and_resize_match_torch_and_numpy(size: int) -> None:
    rng = np.random.default_rng(size)
    n, height, width = 10, 48, 64
    frames = rng.random((n, height, width, 3), dtype=np.float32)
    boxes = random_boxes(rng, n, height, width)
    got = _core.augment_frames(frames, boxes, size, [0.0] * 3, [1.0] * 3)
    assert got.shape == (n, 3, size, size) and got.dtype == np.float32
    for i in range(n):
        np.testing.assert_allclose(got[i], torch_crop(frames[i], boxes[i], size), atol=1e-5, rtol=0)
        np.testing.assert_allclose(got[i], numpy_crop(frames[i], boxes[i], size), atol=1e-5, rtol=0)


def test_bytes_and_normalisation_match_torch() -> None:
    rng = np.random.default_rng(3)
    frames = rng.integers(0, 256, (6, 40, 50, 3), dtype=np.uint8)
    boxes = random_boxes(rng, 6, 40, 50)
    mean, std = [0.97, 0.95, 0.9], [0.12, 0.16, 0.3]
    got = _core.augment_frames(frames, boxes, 24, mean, std)
    m, s = np.array(mean, np.float32)[:, None, None], np.array(std, np.float32)[:, None, None]
    for i in range(6):
        expect = (torch_crop(frames[i].astype(np.float32) / 255.0, boxes[i], 24) - m) / s
        np.testing.assert_allclose(got[i], expect, atol=1e-5 / 0.12, rtol=0)


def test_fused_noise_is_megaevent_noise_then_the_crop() -> None:
    rng = np.random.default_rng(4)
    frames = i2e.to_frames(rng.integers(0, 256, (5, 36, 44, 3), dtype=np.uint8), "accumulate", "saccade", seed=1)
    boxes = random_boxes(rng, 5, 36, 44)
    fused = _core.augment_frames(frames, boxes, 20, [0.5] * 3, [0.25] * 3, V8, 9, 30)
    noised = inject_noise(frames, "v8", 9, first_index=30)
    assert np.array_equal(fused, _core.augment_frames(noised, boxes, 20, [0.5] * 3, [0.25] * 3))
    for i in range(5):
        np.testing.assert_allclose(fused[i], (torch_crop(noised[i], boxes[i], 20) - 0.5) / 0.25, atol=4e-5, rtol=0)


def authors_order(aug: Augment, frames, first_sample: int) -> torch.Tensor:
    """Noise, swap, RandomResizedCrop, Normalize, one sample at a time, in torch (the order and
    draws ``Augment`` documents)."""
    out = []
    for i, f in enumerate(frames):
        x = inject_noise(f, aug.cfg.noise, aug.seed, first_index=first_sample + i)
        rng = np.random.default_rng([aug.seed, first_sample + i, 0xA06])
        swap = rng.random() < aug.cfg.swap_p
        box = crop_box(rng, x.shape[0], x.shape[1], aug.cfg.crop_scale, aug.cfg.crop_ratio)
        out.append(torch.from_numpy(torch_crop(x, (*box, swap), aug.size)))
    return (torch.stack(out) - aug.mean) / aug.std


def test_augment_equals_the_authors_order_and_splits_freely() -> None:
    rng = np.random.default_rng(5)
    frames = list(i2e.to_frames(rng.integers(0, 256, (8, 60, 60, 3), dtype=np.uint8), "accumulate", "saccade", seed=2))
    aug = Augment(preset("vits14").augment, 42, (0.97, 0.95, 0.97), (0.12, 0.16, 0.12), seed=6)
    got = aug(frames, 200)
    torch.testing.assert_close(got, authors_order(aug, frames, 200), atol=3e-4, rtol=0)  # 1e-5 / std 0.12 x noise
    assert torch.equal(got, torch.cat([aug(frames[:3], 200), aug(frames[3:], 203)]))
    mixed = frames[:2] + [frames[2][:50, :56].copy()]
    torch.testing.assert_close(aug(mixed, 7), authors_order(aug, mixed, 7), atol=3e-4, rtol=0)


THREADS = """
import hashlib, numpy as np
from megaevent import _core
from megaevent.noise import PRESETS
rng = np.random.default_rng(0)
f = rng.integers(0, 256, (16, 64, 80, 3), dtype=np.uint8)
b = np.array([[rng.integers(0, 20), rng.integers(0, 20), 40, 50, i % 2] for i in range(16)], np.int64)
print(hashlib.sha256(_core.augment_frames(f, b, 36, [0.9] * 3, [0.2] * 3, NOISE, 3, 0).tobytes()).hexdigest())
""".replace("NOISE", 'PRESETS["v8"]')


def test_same_bytes_with_one_and_two_threads() -> None:
    # the folder holding the megaevent this process imported (the source tree with its built _core, or site-packages)
    root = str(Path(megaevent.__file__).resolve().parents[1])
    digests = {subprocess.run([sys.executable, "-c", THREADS], env={"RAYON_NUM_THREADS": t, "PATH": "", "PYTHONPATH": root},
                              capture_output=True, text=True, check=True).stdout.strip() for t in ("1", "2")}
    assert len(digests) == 1


def test_out_is_written_in_place() -> None:
    frames = np.full((2, 10, 12, 3), 128, np.uint8)
    boxes = np.array([[0, 0, 10, 12, 0], [1, 1, 5, 5, 1]], np.int64)
    out = np.zeros((2, 3, 8, 8), np.float32)
    assert _core.augment_frames(frames, boxes, 8, [0.0] * 3, [1.0] * 3, out=out) is out
    np.testing.assert_allclose(out, 128 / 255, atol=1e-6)


@pytest.mark.parametrize("change, message", [
    (dict(boxes=np.array([[0, 0, 11, 12, 0]], np.int64)), "crop box 0"),
    (dict(boxes=np.array([[0, 0, 0, 12, 0]], np.int64)), "crop box 0"),
    (dict(boxes=np.array([[-1, 0, 5, 5, 0]], np.int64)), "non-negative"),
    (dict(boxes=np.array([[0, 0, 5, 5, 2]], np.int64)), "swap 0 or 1"),
    (dict(boxes=np.zeros((2, 5), np.int64)), "boxes must be (1, 5)"),
    (dict(frames=np.zeros((1, 10, 12, 4), np.uint8)), "(N, H, W, 3)"),
    (dict(frames=np.zeros((1, 10, 12, 3), np.float32), noise=V8), "uint8"),
    (dict(frames=np.zeros((1, 12, 10, 3), np.uint8)[:, ::-1]), "C-contiguous"),
    (dict(std=[1.0, 0.0, 1.0]), "std non-zero"),
    (dict(size=0), "output size 0"),
    (dict(out=np.zeros((1, 3, 8, 7), np.float32)), "out must be"),
    (dict(noise=NoiseParams(gain=(1.0, 0.5))), "noise ranges"),
])
def test_bad_arguments_are_value_errors_naming_them(change, message) -> None:
    args = dict(frames=np.zeros((1, 10, 12, 3), np.uint8), boxes=np.array([[0, 0, 10, 12, 0]], np.int64), size=8,
                mean=[0.0] * 3, std=[1.0] * 3, noise=None, out=None)
    args.update(change)
    with pytest.raises(ValueError, match=message.replace("(", r"\(").replace(")", r"\)")):
        _core.augment_frames(args["frames"], args["boxes"], args["size"], args["mean"], args["std"], args["noise"],
                             0, 0, args["out"])


def test_frames_of_another_dtype_are_a_type_error() -> None:
    with pytest.raises(TypeError, match="int16"):
        _core.augment_frames(np.zeros((1, 10, 12, 3), np.int16), np.array([[0, 0, 10, 12, 0]], np.int64), 8,
                             [0.0] * 3, [1.0] * 3)


@pytest.mark.parametrize("variant", ["saccade", "published"])
def test_rgb_stream_frames_in_one_call_equal_decode_resize_and_i2e(tmp_path: Path, variant: str) -> None:
    write_places(tmp_path, range(4), 4, size=80)
    s = open_stream(StreamConfig(path=str(tmp_path), input="rgb", frame_size=56, variant=variant), 0, min_images=4)
    (tmp_path / s.files[3]).write_bytes(b"not an image")
    idx = list(range(len(s.files)))
    got, why = s.rgb_frames(idx, range(500, 500 + len(idx)), 3)
    assert why[3] is not None and s.files[3] in why[3] and not got[3].any()
    assert all(w is None for j, w in enumerate(why) if j != 3)
    for j in (0, 5, len(idx) - 1):
        img = _core.resize_image(_core.decode_image(s.path(j).read_bytes()), 56, 56, "bicubic")
        assert np.array_equal(got[j], i2e.to_frames(img, "accumulate", variant, seed=3, first_index=500 + j))
    with pytest.raises(ValueError, match="exact output size"):
        _core.convert_frames([s.path(0)], [0], _core.ConvertOptions(short_side=56))
    digest = hashlib.sha256(got.tobytes()).hexdigest()
    assert digest == hashlib.sha256(s.rgb_frames(idx, range(500, 500 + len(idx)), 3)[0].tobytes()).hexdigest()
