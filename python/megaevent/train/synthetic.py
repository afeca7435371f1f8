"""A generated, geo-tagged place dataset: for tests, benchmarks and a first run without downloads.

Place ``k`` is a wide street scene (:func:`megaevent.samples.scene`) at a point of a route, 50 m
from the next, so neighbouring places never share a 25 m match. A view of it is a square crop
whose position shifts with the viewpoint, re-lit (gain and gamma) and cluttered (a few random
opaque shapes: cars, people, signs), so two views of a place differ the way a reference and a
query do. Views are RGB (JPEG or PNG) named the VPR way, ``@utm_east@utm_north@zone@band@lat@lon@``
plus the place and view, and every pixel is a function of the seed.
"""

from __future__ import annotations

from pathlib import Path
from typing import List, Sequence, Tuple, Union

import numpy as np

from .. import _core
from ..samples import scene

PathLike = Union[str, Path]
SPACING_M = 50.0
ORIGIN = (551_000.0, 4_181_000.0)


def place_position(place: int) -> Tuple[float, float]:
    """UTM ``(east, north)`` of a place: a route of straight 50 m legs turning every 10 places."""
    leg, i = divmod(int(place), 10)
    east = ORIGIN[0] + SPACING_M * (i if leg % 2 == 0 else 9 - i)
    return east, ORIGIN[1] + 3 * SPACING_M * leg


def view(base: np.ndarray, rng: np.random.Generator, size: int, shift: float = 0.25, clutter: int = 3) -> np.ndarray:
    """One view of a place's wide scene: a shifted square crop, re-lit and cluttered."""
    h, w, _ = base.shape
    span = w - h
    centre = span / 2 + rng.uniform(-shift, shift) * span
    left = int(np.clip(round(centre), 0, span))
    crop = base[:, left:left + h].astype(np.float32) / 255.0
    gamma, gain = rng.uniform(0.6, 1.6), rng.uniform(0.6, 1.3)
    img = np.clip(gain * crop ** gamma, 0, 1)
    yy, xx = np.mgrid[0:h, 0:h]
    for _ in range(int(rng.integers(1, clutter + 1))):
        cy, cx = rng.uniform(0.4 * h, h), rng.uniform(0, h)
        ry, rx = rng.uniform(0.04, 0.15) * h, rng.uniform(0.04, 0.2) * h
        mask = (np.abs(yy - cy) < ry) & (np.abs(xx - cx) < rx) if rng.random() < 0.5 else \
            ((yy - cy) / ry) ** 2 + ((xx - cx) / rx) ** 2 < 1
        img[mask] = rng.uniform(0.05, 0.95, 3)
    img = (img * 255 + 0.5).astype(np.uint8)
    return img if h == size else _core.resize_image(img, size, size, "bicubic")


def vpr_name(place: int, view_index: int, jitter: Tuple[float, float], suffix: str) -> str:
    east, north = place_position(place)
    return (f"@{east + jitter[0]:.2f}@{north + jitter[1]:.2f}@10@S@37.77000@-122.42000@"
            f"place{place:05d}@view{view_index:02d}@{suffix}")


def place_views(place: int, views: int, size: int, seed: int, first_view: int = 0) -> List[np.ndarray]:
    """``views`` views of ``place`` (view ``first_view + i``), each from its own generator."""
    base = scene(seed * 1_000_003 + place, size, int(size * 1.6))
    return [view(base, np.random.default_rng([seed, place, first_view + v]), size) for v in range(views)]


def write_places(folder: PathLike, places: Sequence[int], views: int, *, size: int = 128, seed: int = 0,
                 layout: str = "folders", first_view: int = 0, suffix: str = ".png") -> List[Path]:
    """Write ``views`` RGB views of each place into ``folder``: ``layout="folders"`` gives
    ``folder/placeNNNNN/viewNN.png`` (a generic stream), ``"utm"`` flat VPR-named files (a stream
    by UTM cell, or a reference / query set for ``megaevent eval``)."""
    folder = Path(folder)
    written = []
    for p in places:
        for v, img in enumerate(place_views(p, views, size, seed, first_view)):
            vi = first_view + v
            rng = np.random.default_rng([seed, p, vi, 7])
            if layout == "folders":
                path = folder / f"place{p:05d}" / f"view{vi:02d}{suffix}"
            else:
                path = folder / vpr_name(p, vi, tuple(rng.uniform(-4, 4, 2)), suffix)
            path.parent.mkdir(parents=True, exist_ok=True)
            data = _core.encode_jpeg(img, 92) if suffix in (".jpg", ".jpeg") else _core.encode_png(img, "fast")
            path.write_bytes(data)
            written.append(path)
    return written


__all__ = ["place_position", "place_views", "view", "vpr_name", "write_places"]
