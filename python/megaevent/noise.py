"""Training noise on accumulate frames (``docs/noise.md``), seeded per image.

Image ``i`` of a call draws from the generator of ``(seed, first_index + i)``: the same seed gives
the same bytes whatever the thread count or however a dataset is split into batches.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Tuple, Union

import numpy as np

from . import _core
from ._numbers import seeds

Range = Tuple[float, float]
_PRESETS = _core.noise_presets()  # {name: {gain, dropout, spurious}}, defined in the core
_PAPER = _PRESETS["paper"]


@dataclass(frozen=True)
class NoiseParams:
    """Per-image ranges ``[lo, hi)`` of gain, pixel dropout and spurious-event rate; the
    defaults are the ``paper`` preset."""

    gain: Range = _PAPER["gain"]
    dropout: Range = _PAPER["dropout"]
    spurious: Range = _PAPER["spurious"]


#: ``paper``: the paper's dropout U(0, 0.05); ``v8``: the released recipe's dropout U(0, 0.8).
PRESETS = {name: NoiseParams(**ranges) for name, ranges in _PRESETS.items()}


def inject_noise(
    frames: np.ndarray,
    params: Union[str, NoiseParams] = "paper",
    seed: int = 0,
    first_index: int = 0,
) -> np.ndarray:
    """Gain, dropout and spurious events on ``(H, W, 3)`` or ``(N, H, W, 3)`` uint8 accumulate
    frames; returns float32 in ``[0, 1]`` of the same shape."""
    if isinstance(params, str):
        if params not in PRESETS:
            raise ValueError(f"unknown noise preset {params!r}; choose one of {sorted(PRESETS)}")
        params = PRESETS[params]
    frames = np.asarray(frames)
    if frames.dtype != np.uint8 or frames.ndim not in (3, 4) or frames.shape[-1] != 3:
        raise ValueError(f"noise needs uint8 (H, W, 3) or (N, H, W, 3) frames, got {frames.dtype} {frames.shape}")
    seed, first_index = seeds(seed, first_index, len(frames) if frames.ndim == 4 else 1)
    if frames.size == 0:
        return frames.astype(np.float32)
    flat = np.ascontiguousarray(frames).reshape(-1)
    frame_len = int(np.prod(frames.shape[-3:]))
    # Tuples, as the binding reads each range (a list or an array is accepted here too).
    ranges = NoiseParams(**{f.name: tuple(getattr(params, f.name)) for f in fields(NoiseParams)})
    out = _core.noise(flat, frame_len, ranges, seed, first_index)
    return out.reshape(frames.shape)


__all__ = ["PRESETS", "NoiseParams", "inject_noise"]
