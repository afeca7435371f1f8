"""Intensity frames recorded beside the events: a DAVIS's greyscale (APS) video, in AEDAT 4.0
files and in the ``sensor_msgs/Image`` topics of ROS1 bags (Brisbane-Event-VPR's
``/dvs/image_raw``), decoded by eventcv.

Real2Sim evaluation turns these frames into events with the Rust I2E, so a model trained on
synthetic events meets the same scene as simulated events instead of real ones:

    >>> with open_intensity("traverse.bag", topic="/dvs/image_raw") as video:
    ...     times = video.times(t0_us, t1_us)          # int64 µs, sorted
    ...     stamps, images = video.read(times[0], times[0] + 1)

``read`` gives ``(H, W, 3)`` uint8 images (grey replicated to three channels, the input I2E takes)
and their times; ``times`` lists frame times in bounded memory, reading a few seconds at a time.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, List, Optional, Tuple

import numpy as np

from .errors import PathLike, RecordingError, UnsupportedFormatError

#: The ROS message type of camera images.
IMAGE_TYPE = "sensor_msgs/Image"
#: How much of a recording ``times`` decodes at once (µs): a few hundred DAVIS frames.
LIST_CHUNK_US = 5_000_000
#: How far outside its container's span (a bag's message times, an AEDAT file's events) a frame
#: may lie (µs): ``times`` lists only there, however wide the range asked for.
SPAN_MARGIN_US = 60_000_000


def _rgb(frame: Any, path: Path) -> np.ndarray:
    """eventcv's ``(C, H, W)`` frame as ``(H, W, 3)`` uint8. eventcv hands AEDAT frames over at the
    ADC's precision (uint16, 10 bits on a DAVIS) and bag frames as uint8."""
    a = np.asarray(frame.numpy())
    if a.ndim == 2:
        a = a[None]
    if a.ndim != 3 or a.shape[0] not in (1, 3):
        raise RecordingError(path, f"eventcv returned an intensity frame of shape {a.shape}, not (1 or 3, H, W)")
    if a.dtype == np.uint16:
        a = (a >> (8 if int(a.max(initial=0)) > 1023 else 2)).astype(np.uint8)
    elif a.dtype != np.uint8:
        raise RecordingError(path, f"eventcv returned an intensity frame of dtype {a.dtype}, not uint8 or uint16")
    a = np.moveaxis(a, 0, -1)
    return np.ascontiguousarray(np.repeat(a, 3, axis=-1) if a.shape[-1] == 1 else a)


class IntensityVideo:
    """The intensity frames of one recording (see the module docstring)."""

    def __init__(self, path: PathLike, topic: Optional[str] = None) -> None:
        import eventcv

        self.path = Path(path)
        if not self.path.is_file():
            raise RecordingError(self.path, "no such file")
        with open(self.path, "rb") as f:
            magic = f.read(13)
        self.topic: Optional[str] = None
        self._source: Any = None
        if magic.startswith(b"#ROSBAG V2.0"):
            self.format = "bag"
            try:
                topics = eventcv.bag_topics(str(self.path))
            except (OSError, ValueError, RuntimeError) as exc:
                raise RecordingError(self.path, f"eventcv could not list the bag's topics: {exc}") from None
            images = [t for t, kind in topics if kind.replace("/msg/", "/") == IMAGE_TYPE]
            if topic is None:
                if len(images) != 1:
                    found = f"topics {images}" if images else f"none (its topics: {[t for t, _ in topics]})"
                    raise UnsupportedFormatError(self.path, f"Real2Sim needs one {IMAGE_TYPE} topic of intensity frames, found {found}"
                                                 + ("; name one with topic=" if images else ""))
                topic = images[0]
            elif topic not in images:
                raise UnsupportedFormatError(self.path, f"topic {topic!r} is not a {IMAGE_TYPE} topic of this bag; its image topics: {images}")
            self.topic = topic
        elif magic.startswith(b"#!AER-DAT4"):
            from .aedat import open_aedat4

            self.format = "aedat4"
            self._source = open_aedat4(self.path)  # eventcv's reader, which also decodes the frame stream
        else:
            raise UnsupportedFormatError(self.path, "holds no intensity frames megaevent can read: they come from AEDAT 4.0 files "
                                                    "(DAVIS APS frames) and ROS1 bags (sensor_msgs/Image)")

    def _frames(self, t0_us: int, t1_us: int) -> List[Tuple[int, Any]]:
        import eventcv

        try:
            if self._source is not None:
                return list(self._source.read_frames(int(t0_us), int(t1_us)))
            return list(eventcv.read_frames(str(self.path), topic=self.topic, t0_us=int(t0_us), t1_us=int(t1_us)))
        except (OSError, ValueError, RuntimeError) as exc:
            raise RecordingError(self.path, f"eventcv could not read its intensity frames in [{t0_us}, {t1_us}) µs: {exc}") from None

    def read(self, t0_us: int, t1_us: int) -> Tuple[np.ndarray, List[np.ndarray]]:
        """Times (int64 µs) and ``(H, W, 3)`` uint8 images of the frames in ``[t0_us, t1_us)``."""
        got = self._frames(t0_us, t1_us)
        return np.array([t for t, _ in got], np.int64), [_rgb(f, self.path) for _, f in got]

    def span(self) -> Optional[Tuple[int, int]]:
        """``(first, last)`` µs of the container (a bag's message times, an AEDAT file's events)."""
        if self._source is not None:
            return self._source.time_range()
        from rosbags.rosbag1 import Reader

        try:
            with Reader(self.path) as bag:
                return (bag.start_time // 1000, bag.end_time // 1000) if bag.message_count else None
        except Exception as exc:  # rosbags raises its own ReaderError on a damaged index
            raise RecordingError(self.path, f"rosbags could not read the bag's index: {exc}") from None

    def times(self, t0_us: int, t1_us: int, chunk_us: int = LIST_CHUNK_US) -> np.ndarray:
        """Sorted times (int64 µs) of the frames in ``[t0_us, t1_us)``, decoded a chunk at a time
        (only within :data:`SPAN_MARGIN_US` of the container's span)."""
        span = self.span()
        if span is None:
            return np.zeros(0, np.int64)
        t0_us, t1_us = max(int(t0_us), span[0] - SPAN_MARGIN_US), min(int(t1_us), span[1] + SPAN_MARGIN_US + 1)
        out = []
        for a in range(int(t0_us), int(t1_us), int(chunk_us)):
            out.append(np.array([t for t, _ in self._frames(a, min(a + int(chunk_us), int(t1_us)))], np.int64))
        times = np.concatenate(out) if out else np.zeros(0, np.int64)
        if len(times) > 1 and bool((np.diff(times) < 0).any()):
            raise RecordingError(self.path, "its intensity frame times go backwards")
        return times

    def close(self) -> None:
        if self._source is not None:
            self._source.close()
            self._source = None

    def __enter__(self) -> "IntensityVideo":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


def open_intensity(path: PathLike, topic: Optional[str] = None) -> IntensityVideo:
    """The intensity frames of an AEDAT 4.0 file or a ROS1 bag (``topic``: its image topic, by
    default the only ``sensor_msgs/Image`` one)."""
    return IntensityVideo(path, topic)


__all__ = ["IMAGE_TYPE", "IntensityVideo", "open_intensity"]
