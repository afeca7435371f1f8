"""megaevent: event-camera visual place recognition (MegaEvent) on a Rust core."""

import warnings as _warnings

from . import frames, i2e, noise
from ._core import EventOutOfBoundsError, __version__, simd_warning as _simd_warning
from .events import EVENT_DTYPE, make_events

if _simd_warning() is not None:
    _warnings.warn(_simd_warning(), RuntimeWarning, stacklevel=2)

__all__ = ["EVENT_DTYPE", "EventOutOfBoundsError", "__version__", "frames", "i2e", "make_events", "noise"]
