"""What defines a conversion's outputs (:class:`Settings`, recorded in the destination) and the
error of a conversion that cannot start."""

from __future__ import annotations

import dataclasses
import os
from dataclasses import dataclass
from typing import Any, Dict, Optional, Tuple, Union

import numpy as np

from .._checks import PERCENTILE
from ..i2e import Published, Saccade

PathLike = Union[str, "os.PathLike[str]"]


class ConvertError(Exception):
    """A conversion that cannot start: bad folders, bad options, or a destination converted with
    other settings."""


@dataclass(frozen=True)
class Settings:
    """What defines the outputs (recorded in the destination). Sizes are ``(width, height)``."""

    format: str = "png"  # "png" frames or "npz" event streams
    size: Optional[Tuple[int, int]] = (224, 224)  # exact output size; None keeps the decoded size
    short_side: Optional[int] = None  # instead of ``size``: short side, aspect kept
    crop: str = "none"  # "none" or "center"
    filter: str = "bicubic"  # Pillow's filters: nearest, box, bilinear, hamming, bicubic, lanczos
    draft: bool = False  # JPEG DCT-domain reduction before the resize (faster, not bit-faithful)
    variant: str = "published"  # "published" (Ma et al.) or "saccade" (the MegaEvent fork's model)
    ratio: float = Published.ratio
    training: bool = Published.training
    saccade_ms: float = Saccade.saccade_ms
    steps: int = Saccade.steps
    radius: float = Saccade.radius
    c: float = Saccade.C
    seed: int = 0
    representation: str = "accumulate"  # PNG frames: accumulate or countmask
    percentile: float = PERCENTILE
    png_compression: str = "fast"  # fast, default, best
    compress: bool = False  # npz: deflate the members (np.savez_compressed)

    def __post_init__(self) -> None:
        if self.format not in ("png", "npz"):
            raise ConvertError(f"unknown output format {self.format!r} (png, npz)")
        if self.size is not None and self.short_side is not None:
            raise ConvertError("give an exact size or a short side, not both (set size=None)")

    @property
    def suffix(self) -> str:
        return "." + self.format

    def core_options(self, *, fused: bool = True, fsync: bool = False, overwrite: bool = False) -> Dict[str, Any]:
        """Keyword arguments of ``_core.ConvertOptions`` (plain values, so they also travel to
        Ray workers)."""
        return dict(
            size=tuple(self.size) if self.size is not None else None,
            short_side=self.short_side,
            crop=self.crop,
            filter=self.filter,
            draft=self.draft,
            variant=self.variant,
            ratio=self.ratio,
            training=self.training,
            saccade_ms=self.saccade_ms,
            steps=self.steps,
            radius=self.radius,
            c=self.c,
            seed=self.seed,
            output=self.format,
            compress=self.compress,
            representation=self.representation,
            percentile=self.percentile,
            png_compression=self.png_compression,
            fused=fused,
            fsync=fsync,
            overwrite=overwrite,
        )

    def record(self) -> Dict[str, Any]:
        """The settings that change output bytes (``png_compression`` and ``compress`` only change
        file sizes, so resuming with another level is allowed)."""
        d = dataclasses.asdict(self)
        d["size"] = list(self.size) if self.size is not None else None
        for key in ("png_compression", "compress"):
            d.pop(key)
        if self.format == "npz":
            for key in ("representation", "percentile"):
                d.pop(key)
        if self.variant == "published":
            for key in ("saccade_ms", "steps", "radius", "c"):
                d.pop(key)
        else:
            for key in ("ratio", "training"):
                d.pop(key)
        return d


#: Integer settings and their command-line flags: the core takes them as unsigned 64-bit numbers.
_UNSIGNED = {"seed": "--seed", "steps": "--steps", "short_side": "--short-side", "size": "--size"}


def _check_integers(settings: Settings) -> None:
    for name, flag in _UNSIGNED.items():
        value = getattr(settings, name)
        values = value if name == "size" and isinstance(value, (tuple, list)) else (value,)
        for v in values:
            if v is None:
                continue
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)):
                raise ConvertError(f"{name} ({flag}) must be an integer, got {value!r}")
            if not 0 <= int(v) <= 2**64 - 1:
                raise ConvertError(f"{name} ({flag}) must be an integer from 0 to {2**64 - 1}, got {value!r}")
