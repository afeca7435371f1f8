"""I2E: RGB images to events (brief §2), in the Rust core, parallel over images, without the GIL.

Two variants:

* :class:`Published` — the published I2E (Ma et al., ``Ruichen0424/I2E``): eight signed
  differences of ``V = max(R, G, B) / 255`` inside a 3x3 neighbourhood (replicate padding),
  ``ON = max(D, 0) >= thr``, ``OFF = max(-D, 0) >= thr``, ``thr = ratio * (max V - min V)``.
  Evaluation mode (``training=False``) is bit-identical to the reference, constant images
  included (thr = 0 fires every cell). Training mode draws, per image and per step, one of the
  reference's offset pairs with the same displacement; the reference draws once per batch, we
  draw per image so the output does not depend on how a dataset is cut into batches.
* :class:`Saccade` — the I2E MegaEvent trained on (the fork is not public; megaevent defines
  it, ``docs/i2e.md``): log luma seen by an ideal event pixel while the image moves along a
  seeded half-circle micro-saccade of ``radius`` px, sampled bilinearly at ``steps`` positions
  over ``saccade_ms``; per-pixel reference levels ``ln(Y + 5) + m C``, several events per step
  when the change spans several ``C``.

Time: the events of step ``k`` (0-based) of ``steps`` are stamped ``round(k * T / steps)`` µs,
``T`` = ``saccade_ms`` (Saccade) or :data:`PUBLISHED_SPAN_US` = 30 ms over 8 steps (Published,
so steps land at 0, 3750, ..., 26250 µs). Every event lies in ``[0, T)``.

Randomness: image ``i`` of a call uses the generator of ``(seed, first_index + i)``, so the
same seed gives the same bytes whatever the thread count (``RAYON_NUM_THREADS``) or however a
dataset is split into batches.

Events are ``megaevent.EVENT_DTYPE`` arrays sorted by time, then row-major by pixel, with
``p = +1`` ON / ``-1`` OFF (the fork's ``.npz`` layout; ``signed=False`` gives 1 / 0).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import List, Optional, Tuple, Union

import numpy as np

from . import _core
from ._numbers import seeds
from .events import EVENT_DTYPE
from .frames import Representation, _representation

#: Time steps of the published I2E.
PUBLISHED_STEPS = 8
#: Span (µs) over which the published I2E's eight steps are stamped.
PUBLISHED_SPAN_US = 30_000


@dataclass(frozen=True)
class Published:
    """The published I2E; ``training=False`` is the reference's evaluation mode."""

    ratio: float = 0.12
    training: bool = False


@dataclass(frozen=True)
class Saccade:
    """The saccade I2E: ``steps`` positions of a ``radius``-px micro-saccade over ``saccade_ms``,
    contrast threshold ``C`` on log luma."""

    saccade_ms: float = 30.0
    steps: int = 24
    radius: float = 2.0
    C: float = 0.15


Variant = Union[Published, Saccade, str]


def _variant(variant: Variant) -> Union[Published, Saccade]:
    if isinstance(variant, (Published, Saccade)):
        return variant
    if variant == "published":
        return Published()
    if variant == "saccade":
        return Saccade()
    raise ValueError(f"unknown I2E variant {variant!r}; choose 'published', 'saccade', Published(...) or Saccade(...)")


def _variant_args(v: Union[Published, Saccade]) -> tuple:
    """The flat (name, ratio, training, saccade_ms, steps, radius, c) of the binding."""
    p, s = (v, Saccade()) if isinstance(v, Published) else (Published(), v)
    if isinstance(s.steps, bool) or int(s.steps) != s.steps or s.steps < 1:
        raise ValueError(f"steps must be a positive integer, got {s.steps!r}")
    name = "published" if isinstance(v, Published) else "saccade"
    return name, float(p.ratio), bool(p.training), float(s.saccade_ms), int(s.steps), float(s.radius), float(s.C)


def span_us(variant: Variant = "published") -> int:
    """``T``: every event of the variant lies in ``[0, T)`` µs."""
    v = _variant(variant)
    return PUBLISHED_SPAN_US if isinstance(v, Published) else int(round(v.saccade_ms * 1000.0))


def step_times_us(variant: Variant = "published") -> np.ndarray:
    """The timestamp of every step, ``round(k * T / steps)`` µs (round half away from zero)."""
    v = _variant(variant)
    steps, span = (PUBLISHED_STEPS, float(PUBLISHED_SPAN_US)) if isinstance(v, Published) else (int(v.steps), v.saccade_ms * 1000.0)
    t = np.arange(steps, dtype=np.float64) * span / steps
    return (np.sign(t) * np.floor(np.abs(t) + 0.5)).astype(np.int64)


def _images(images) -> Tuple[np.ndarray, bool]:
    """``(N, H, W, 3)`` C-contiguous uint8 and whether a single ``(H, W, 3)`` image was given."""
    arr = np.asarray(images)
    if arr.dtype != np.uint8:
        raise TypeError(f"I2E needs uint8 RGB images, got dtype {arr.dtype} (convert floats in [0, 1] with (x * 255).round().astype(np.uint8))")
    single = arr.ndim == 3
    if single:
        arr = arr[None]
    if arr.ndim != 4 or arr.shape[-1] != 3:
        raise ValueError(f"I2E needs (N, H, W, 3) or (H, W, 3) RGB images, got shape {np.asarray(images).shape}")
    if arr.shape[1] == 0 or arr.shape[2] == 0:
        raise ValueError(f"images must have a positive height and width, got {arr.shape[1]} x {arr.shape[2]}")
    return np.ascontiguousarray(arr), single


def kernel(
    images,
    ratio: float = 0.12,
    training: bool = False,
    seed: int = 0,
    first_index: int = 0,
    out: Optional[np.ndarray] = None,
) -> np.ndarray:
    """The published I2E of ``(N, H, W, 3)`` uint8 images as the reference's bool array
    ``(8, N, 2, H, W)`` (axis 2: 0 = ON, 1 = OFF). A single ``(H, W, 3)`` image is a batch of one.

    ``out`` (bool or uint8, C-contiguous, that shape) is written in place and returned as bool,
    which spares the page faults of a fresh 800 KB-per-image array in a loop.
    """
    arr, _ = _images(images)
    seed, first_index = seeds(seed, first_index, len(arr))
    n, h, w, _ = arr.shape
    shape = (PUBLISHED_STEPS, n, 2, h, w)
    if out is None:
        out = np.empty(shape, dtype=np.bool_)
    elif out.shape != shape or out.dtype not in (np.bool_, np.uint8) or not out.flags.c_contiguous or not out.flags.writeable:
        raise ValueError(f"out must be a writeable C-contiguous bool or uint8 array of shape {shape}, got {out.dtype} {out.shape}")
    _core.i2e_kernel(arr, float(ratio), bool(training), seed, first_index, out.view(np.uint8).reshape(-1))
    return out.view(np.bool_)


def to_events(
    images,
    variant: Variant = "published",
    *,
    seed: int = 0,
    first_index: int = 0,
    signed: bool = True,
) -> Union[np.ndarray, List[np.ndarray]]:
    """Event streams of ``(N, H, W, 3)`` uint8 images: a list of ``EVENT_DTYPE`` arrays (views
    into one buffer), or one array for a single ``(H, W, 3)`` image. ``x`` is the column, ``y``
    the row, ``t`` µs in ``[0, span_us(variant))``, ``p`` +1 / -1 (``signed=False``: 1 / 0)."""
    arr, single = _images(images)
    seed, first_index = seeds(seed, first_index, len(arr))
    records, offsets = _core.i2e_events(arr, _variant_args(_variant(variant)), seed, first_index)
    events = records.view(EVENT_DTYPE)
    if not signed:
        events["p"] = events["p"] > 0
    parts = [events[offsets[i] : offsets[i + 1]] for i in range(len(arr))]
    return parts[0] if single else parts


def to_frames(
    images,
    representation: Representation = "accumulate",
    variant: Variant = "published",
    *,
    percentile: float = 99.0,
    max_window_ms: float = 30.0,
    bins: int = 5,
    tau_us: float = 5_000.0,
    seed: int = 0,
    first_index: int = 0,
) -> np.ndarray:
    """Fused: images straight to event frames, ``(N, *frame)`` (or one frame for a single image),
    equal to ``megaevent.frames.render(to_events(image), (W, H), representation,
    t_end=span_us(variant))``. Accumulate, countmask and histogram are built from per-pixel
    counts without any event list; the time-based representations render the list internally."""
    rep = _representation(representation, percentile, max_window_ms, bins, tau_us)
    arr, single = _images(images)
    seed, first_index = seeds(seed, first_index, len(arr))
    frames = _core.i2e_frames(arr, _variant_args(_variant(variant)), rep, seed, first_index)
    return frames[0] if single else frames


__all__ = [
    "PUBLISHED_SPAN_US",
    "PUBLISHED_STEPS",
    "Published",
    "Saccade",
    "kernel",
    "span_us",
    "step_times_us",
    "to_events",
    "to_frames",
]
