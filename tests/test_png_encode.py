"""The core's PNG encoder (``_core.encode_png``, which ``megaevent demo`` and ``megaevent frames``
write their frames with) against Pillow's decoder: the pixels come back as they went in, grey and
RGB, odd sizes, every compression level, views as well as contiguous arrays."""

from __future__ import annotations

import io

import numpy as np
import pytest

from megaevent import _core

Image = pytest.importorskip("PIL.Image")

SIZES = [(1, 1), (1, 7), (5, 1), (3, 5), (17, 31), (97, 223)]


def decoded(data: bytes) -> "tuple[str, np.ndarray]":
    img = Image.open(io.BytesIO(data))
    return img.mode, np.asarray(img)


def frame_like(rng: np.random.Generator, shape: tuple) -> np.ndarray:
    """Random pixels below a flat white band, as in an event frame (runs and noise both)."""
    img = rng.integers(0, 256, shape, dtype=np.uint8)
    img[: shape[0] // 2] = 255
    return img


@pytest.mark.parametrize("level", ["fast", "default", "best"])
@pytest.mark.parametrize("h,w", SIZES)
@pytest.mark.parametrize("rgb", [False, True], ids=["grey", "rgb"])
def test_pillow_decodes_the_pixels_encoded(h: int, w: int, rgb: bool, level: str) -> None:
    img = frame_like(np.random.default_rng(h * 1000 + w), (h, w, 3) if rgb else (h, w))
    mode, pixels = decoded(_core.encode_png(img, level))
    assert mode == ("RGB" if rgb else "L")
    np.testing.assert_array_equal(pixels, img)


def test_views_are_encoded_as_their_pixels() -> None:
    base = frame_like(np.random.default_rng(1), (41, 63, 3))
    for view in (base[::3, 1::2], base[:, ::-1], base[..., 1], base[5:30, 7:50, :]):
        assert not view.flags.c_contiguous
        np.testing.assert_array_equal(decoded(_core.encode_png(view))[1], view)


def test_what_a_png_cannot_hold_is_refused() -> None:
    with pytest.raises(TypeError):
        _core.encode_png(np.zeros((4, 4, 3), np.float32))
    for bad in (np.zeros((0, 4, 3), np.uint8), np.zeros((4, 4, 5), np.uint8), np.zeros((2, 2, 2, 3), np.uint8)):
        with pytest.raises(ValueError):
            _core.encode_png(bad)
    with pytest.raises(ValueError, match="compression"):
        _core.encode_png(np.zeros((4, 4), np.uint8), "quick")
