"""The training augmentation, in the authors' order (``docs/train.md``), seeded per sample.

1. domain randomisation on the accumulate frame in [0, 1]: gain, pixel dropout, spurious
   events, clamp (:func:`megaevent.noise.inject_noise`, Rust; preset ``augment.noise``);
2. red/blue swap with probability ``swap_p`` (polarity inversion);
3. RandomResizedCrop(size, scale, ratio) with bicubic, antialiased resampling (torchvision's
   algorithm: ten tries of a random area and log-uniform aspect, else the centre crop that fits);
4. Normalize with the dataset mean / std.

Sample ``j`` draws its noise from ``(seed, j)`` and its swap and crop from the generator of
``(seed, j, 0xA06)``, so the batch split and the worker count change nothing. The dataset
statistics are computed once from up to ``data.stats_images`` frames spread evenly over the
streams, resized to the training size, and cached (``stats.json``), then stored in every
checkpoint and in the exported model so ``MegaEvent.preprocess`` normalises as training did.
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
from pathlib import Path
from typing import List, Optional, Sequence, Tuple

import numpy as np
import torch
import torch.nn.functional as F

from .. import _core
from .._numbers import seeds
from ..noise import PRESETS, inject_noise
from .._atomic import write_atomic
from .config import AugmentConfig
from .streams import LoadError, Stream

log = logging.getLogger("megaevent.train")
_AUG_KEY = 0xA06


def crop_box(rng: np.random.Generator, height: int, width: int, scale: Tuple[float, float],
             ratio: Tuple[float, float]) -> Tuple[int, int, int, int]:
    """``(top, left, h, w)`` of a RandomResizedCrop, as torchvision draws it."""
    area = height * width
    log_ratio = (math.log(ratio[0]), math.log(ratio[1]))
    for _ in range(10):
        target = area * rng.uniform(scale[0], scale[1])
        aspect = math.exp(rng.uniform(*log_ratio))
        w = int(round(math.sqrt(target * aspect)))
        h = int(round(math.sqrt(target / aspect)))
        if 0 < w <= width and 0 < h <= height:
            return int(rng.integers(0, height - h + 1)), int(rng.integers(0, width - w + 1)), h, w
    in_ratio = width / height
    if in_ratio < ratio[0]:
        w, h = width, int(round(width / ratio[0]))
    elif in_ratio > ratio[1]:
        h, w = height, int(round(height * ratio[1]))
    else:
        w, h = width, height
    return (height - h) // 2, (width - w) // 2, h, w


def resize(x: torch.Tensor, size: int) -> torch.Tensor:
    """``(N, 3, h, w)`` float -> ``(N, 3, size, size)``, bicubic with antialias (as ``preprocess``)."""
    if tuple(x.shape[-2:]) == (size, size):
        return x
    return F.interpolate(x, size=(size, size), mode="bicubic", align_corners=False, antialias=True)


class Augment:
    """uint8 accumulate frames of consecutive samples -> the normalised ``(N, 3, S, S)`` batch.

    The swap and crop of each sample are drawn here (torchvision's sampling, per-sample
    generators); the pixel work runs in one Rust call per batch (``_core.augment_frames``):
    noise, swap, crop and antialiased bicubic resize, normalisation, parallel over samples.
    """

    def __init__(self, cfg: AugmentConfig, size: int, mean: Sequence[float], std: Sequence[float], seed: int) -> None:
        self.cfg, self.size, self.seed = cfg, int(size), int(seed)
        self.mean = torch.tensor(mean, dtype=torch.float32).view(1, 3, 1, 1)
        self.std = torch.tensor(std, dtype=torch.float32).view(1, 3, 1, 1)
        self._mean = [float(v) for v in self.mean.view(-1)]
        self._std = [float(v) for v in self.std.view(-1)]

    def noise(self, frames: List[np.ndarray], first_sample: int) -> List[np.ndarray]:
        if self.cfg.noise is None:
            return [f.astype(np.float32) / 255.0 for f in frames]
        if len({f.shape for f in frames}) == 1:
            return list(inject_noise(np.stack(frames), self.cfg.noise, self.seed, first_index=first_sample))
        return [inject_noise(f, self.cfg.noise, self.seed, first_index=first_sample + i) for i, f in enumerate(frames)]

    def boxes(self, shapes: Sequence[Tuple[int, ...]], first_sample: int) -> np.ndarray:
        """``(N, 5)`` rows of (top, left, height, width, swap), sample ``i`` from the generator of
        ``(seed, first_sample + i, 0xA06)``: the swap draw, then the crop's."""
        rows = np.empty((len(shapes), 5), np.int64)
        for i, shape in enumerate(shapes):
            rng = np.random.default_rng([self.seed, first_sample + i, _AUG_KEY])
            swap = rng.random() < self.cfg.swap_p
            rows[i, :4] = crop_box(rng, shape[0], shape[1], self.cfg.crop_scale, self.cfg.crop_ratio)
            rows[i, 4] = swap
        return rows

    def __call__(self, frames: List[np.ndarray], first_sample: int) -> torch.Tensor:
        for f in frames:
            if not (isinstance(f, np.ndarray) and f.dtype == np.uint8 and f.ndim == 3 and f.shape[2] == 3):
                raise ValueError(f"augmentation needs (H, W, 3) uint8 frames, got {getattr(f, 'dtype', type(f))} "
                                 f"{getattr(f, 'shape', '')}")
        out = np.empty((len(frames), 3, self.size, self.size), dtype=np.float32)
        if not frames:
            return torch.from_numpy(out)
        boxes = self.boxes([f.shape for f in frames], first_sample)
        p = None if self.cfg.noise is None else (PRESETS[self.cfg.noise] if isinstance(self.cfg.noise, str) else self.cfg.noise)
        seeds(self.seed, first_sample, len(frames))
        if len({f.shape for f in frames}) == 1:
            _core.augment_frames(np.stack(frames), boxes, self.size, self._mean, self._std, p, self.seed,
                                 first_sample, out)
        else:  # frames of several sizes: one call each, each keeping its sample index
            for i, f in enumerate(frames):
                _core.augment_frames(np.ascontiguousarray(f)[None], boxes[i:i + 1], self.size, self._mean, self._std,
                                     p, self.seed, first_sample + i, out[i:i + 1])
        return torch.from_numpy(out)



# ---------------------------------------------------------------------------- dataset statistics


def stats_key(streams: Sequence[Stream], images: int, size: int, seed: int) -> str:
    h = hashlib.sha256()
    for s in streams:
        h.update(json.dumps([str(s.root), s.input, s.variant, s.frame_size, s.percentile, len(s.files),
                             s.files[:3], s.files[-3:]]).encode())
    h.update(json.dumps([images, size, seed]).encode())
    return h.hexdigest()[:32]


def stats_picks(streams: Sequence[Stream], images: int) -> List[Tuple[int, int]]:
    """``(stream, file)`` pairs: up to ``images`` files, an even share of each stream, evenly spaced."""
    share = int(math.ceil(images / max(len(streams), 1)))
    picks = []
    for si, s in enumerate(streams):
        files = np.unique(np.concatenate(s.places)) if s.places else np.zeros(0, np.int64)
        if len(files) == 0:
            continue
        idx = np.unique(np.linspace(0, len(files) - 1, min(share, len(files))).round().astype(np.int64))
        picks += [(si, int(files[i])) for i in idx]
    return picks[:images] if len(picks) > images else picks


def dataset_stats(streams: Sequence[Stream], images: int, size: int, seed: int,
                  cache: Optional[Path] = None) -> Tuple[Tuple[float, ...], Tuple[float, ...]]:
    """Per-channel mean and std of the frames in [0, 1] (resized to ``size``), cached in ``cache``."""
    key = stats_key(streams, images, size, seed)
    if cache is not None and cache.is_file():
        try:
            data = json.loads(cache.read_text())
            if data.get("key") == key:
                return tuple(data["mean"]), tuple(data["std"])
        except (OSError, ValueError, KeyError):
            pass
    total = torch.zeros(3, dtype=torch.float64)
    square = torch.zeros(3, dtype=torch.float64)
    pixels, used = 0, 0
    for si, fi in stats_picks(streams, images):
        try:
            frame = streams[si].load(fi, fi, seed)
        except LoadError as exc:
            log.warning("dataset statistics: skipping %s", exc)
            continue
        x = resize(torch.from_numpy(frame).permute(2, 0, 1)[None].float().div_(255.0), size)[0].double()
        total += x.sum(dim=(1, 2))
        square += (x * x).sum(dim=(1, 2))
        pixels += x.shape[1] * x.shape[2]
        used += 1
    if not used:
        raise LoadError("dataset statistics: no image of any stream could be read")
    mean = total / pixels
    std = (square / pixels - mean * mean).clamp_min(1e-12).sqrt()
    result = tuple(float(v) for v in mean), tuple(float(max(v, 1e-3)) for v in std)
    if cache is not None:
        write_atomic(cache, (json.dumps({"key": key, "images": used, "size": size, "mean": result[0],
                                         "std": result[1]}, indent=2) + "\n").encode())
    return result


__all__ = ["Augment", "crop_box", "dataset_stats", "resize", "stats_picks"]
