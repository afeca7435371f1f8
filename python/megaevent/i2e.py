"""I2E: RGB images to events (``docs/i2e.md``), in the Rust core, parallel over images, without the GIL.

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
from ._checks import DEFAULTS
from ._checks import representation as _representation
from ._numbers import integer, seeds
from .events import EVENT_DTYPE
from .frames import Representation


_DEFAULTS = _core.i2e_defaults()  # the core's defaults of each variant
_P, _S = _DEFAULTS["published"], _DEFAULTS["saccade"]


@dataclass(frozen=True)
class Published:
    """The published I2E; ``training=False`` is the reference's evaluation mode."""

    ratio: float = _P["ratio"]
    training: bool = _P["training"]


@dataclass(frozen=True)
class Saccade:
    """The saccade I2E: ``steps`` positions of a ``radius``-px micro-saccade over ``saccade_ms``,
    contrast threshold ``C`` on log luma."""

    saccade_ms: float = _S["saccade_ms"]
    steps: int = _S["steps"]
    radius: float = _S["radius"]
    C: float = _S["c"]


Variant = Union[Published, Saccade, str]

_SPAN, _STEP_TIMES = _core.i2e_timing(Published())
#: Time steps of the published I2E.
PUBLISHED_STEPS: int = len(_STEP_TIMES)
#: Span (µs) over which the published I2E's eight steps are stamped.
PUBLISHED_SPAN_US: int = int(_SPAN)


def _variant(variant: Variant) -> Union[Published, Saccade]:
    if isinstance(variant, (Published, Saccade)):
        return variant
    if variant == "published":
        return Published()
    if variant == "saccade":
        return Saccade()
    raise ValueError(f"unknown I2E variant {variant!r}; choose 'published', 'saccade', Published(...) or Saccade(...)")


def _checked(variant: Variant) -> Union[Published, Saccade]:
    """The variant with plain Python values, as the bindings read it (by attribute)."""
    v = _variant(variant)
    if isinstance(v, Published):
        return Published(float(v.ratio), bool(v.training))
    steps = None if isinstance(v.steps, bool) else integer(v.steps)
    if steps is None or steps < 1:
        raise ValueError(f"steps must be a positive integer, got {v.steps!r}")
    return Saccade(float(v.saccade_ms), steps, float(v.radius), float(v.C))


def _convert_options(variant: Variant) -> dict:
    """The variant as keyword arguments of ``_core.ConvertOptions``."""
    v = _checked(variant)
    if isinstance(v, Published):
        return dict(variant="published", ratio=v.ratio, training=v.training)
    return dict(variant="saccade", saccade_ms=v.saccade_ms, steps=v.steps, radius=v.radius, c=v.C)


def span_us(variant: Variant = "published") -> int:
    """``T``: every event of the variant lies in ``[0, T)`` µs."""
    return _core.i2e_timing(_checked(variant))[0]


def step_times_us(variant: Variant = "published") -> np.ndarray:
    """The timestamp of every step, ``round(k * T / steps)`` µs (round half away from zero)."""
    return _core.i2e_timing(_checked(variant))[1]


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
    ratio: float = _P["ratio"],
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
    records, offsets = _core.i2e_events(arr, _checked(variant), seed, first_index)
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
    percentile: float = DEFAULTS["percentile"],
    max_window_ms: float = DEFAULTS["max_window_ms"],
    bins: int = DEFAULTS["bins"],
    tau_us: float = DEFAULTS["tau_us"],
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
    frames = _core.i2e_frames(arr, _checked(variant), rep, seed, first_index)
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
