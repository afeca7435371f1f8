"""Small composable transforms in the tonic/torchvision style: ``Compose([ToFrame(...), Noise(...)])``."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable, Optional, Sequence, Tuple, Union

import numpy as np

from . import frames
from ._numbers import seeds
from .noise import NoiseParams, inject_noise
from ._checks import PERCENTILE


@dataclass
class Compose:
    """Applies transforms in order."""

    transforms: Sequence[Callable[[Any], Any]]

    def __call__(self, x: Any) -> Any:
        for t in self.transforms:
            x = t(x)
        return x


@dataclass
class ToFrame:
    """Events -> one frame of ``representation`` (see :func:`megaevent.frames.render`); with
    ``window_us`` set, one frame per window, stacked (see :func:`megaevent.frames.render_windows`)."""

    sensor_size: Tuple[int, int]
    representation: frames.Representation = "accumulate"
    window_us: Optional[int] = None
    percentile: float = PERCENTILE
    max_window_ms: float = 30.0
    bins: int = 5
    tau_us: float = 5_000.0

    def __call__(self, events: frames.EventsLike) -> np.ndarray:
        params = dict(percentile=self.percentile, max_window_ms=self.max_window_ms, bins=self.bins, tau_us=self.tau_us)
        if self.window_us is None:
            return frames.render(events, self.sensor_size, self.representation, **params)
        return frames.render_windows(events, self.sensor_size, self.window_us, self.representation, **params)


@dataclass
class Noise:
    """Sensor noise on accumulate frames. Without ``index``, images get consecutive item indices
    in call order (a batch of N takes N), so a run is reproducible from ``seed``; pass the
    dataset index explicitly when a loader shuffles."""

    params: Union[str, NoiseParams] = "paper"
    seed: int = 0
    _calls: int = field(default=0, repr=False)

    def __call__(self, frame: np.ndarray, index: Optional[int] = None) -> np.ndarray:
        if index is None:
            count = len(frame) if np.ndim(frame) == 4 else 1
            index, self._calls = self._calls, self._calls + count
        return inject_noise(frame, self.params, self.seed, first_index=index)


@dataclass
class SwapPolarity:
    """Polarity inversion (``docs/noise.md``): swaps the red (ON) and blue (OFF) channels of
    ``(H, W, 3)`` or ``(N, H, W, 3)`` accumulate or countmask frames, each with probability
    ``p``. Item ``i`` decides from ``(seed, i)``, so a run is reproducible and does not depend on
    how items are batched; indices advance like :class:`Noise`'s, or pass ``index``."""

    p: float = 0.5
    seed: int = 0
    _calls: int = field(default=0, repr=False)

    def __post_init__(self) -> None:
        if not 0.0 <= float(self.p) <= 1.0:
            raise ValueError(f"p must lie in [0, 1], got {self.p!r}")

    def __call__(self, frame: np.ndarray, index: Optional[int] = None) -> np.ndarray:
        frame = np.asarray(frame)
        if frame.ndim not in (3, 4) or frame.shape[-1] != 3:
            raise ValueError(f"SwapPolarity needs (H, W, 3) or (N, H, W, 3) frames, got shape {frame.shape}")
        count = len(frame) if frame.ndim == 4 else 1
        if index is None:
            index, self._calls = self._calls, self._calls + count
        seed, first = seeds(self.seed, index, count)
        swap = np.array([np.random.default_rng([seed, first + i]).random() < self.p for i in range(count)])
        out = frame.copy()
        items = out.reshape((count,) + frame.shape[-3:])
        items[swap] = items[swap][..., ::-1]  # R G B -> B G R
        return out


__all__ = ["Compose", "Noise", "SwapPolarity", "ToFrame"]
