"""Events already in memory, and NumPy's ``.npy`` / ``.npz`` files of them (read whole)."""

from __future__ import annotations

import zipfile
from pathlib import Path
from tokenize import TokenError
from typing import Optional, Tuple

import numpy as np

from .._numbers import not_whole
from .base import _END, _START, Source, structured
from .errors import RecordingError, TruncatedFileError, UnsupportedFormatError
from .headers import SensorSize


class ArraySource(Source):
    """Events already in memory (``.npy``, ``.npz`` or an array handed over)."""

    def __init__(self, events: np.ndarray, path: Optional[Path] = None, fmt: str = "array",
                 stated: Optional[SensorSize] = None) -> None:
        if events.dtype.names is None or not {"x", "y", "t", "p"} <= set(events.dtype.names):
            raise RecordingError(path, f"events need fields x, y, t, p; got {events.dtype}")
        if events["t"].dtype.kind == "f":
            raise RecordingError(path, "t is floating point; give integer microseconds")
        self.path, self.format, self.sensor_size = path, fmt, stated
        self.events = np.ascontiguousarray(events.reshape(-1))
        self._t = self.events["t"]
        self.n_events = len(self.events)

    def time_range(self) -> Optional[Tuple[int, int]]:
        if not self.n_events:
            return None
        return int(self._t[0]), int(self._t[-1])

    def read(self, t0: int, t1: int) -> np.ndarray:
        # Sortedness is checked on what is returned; searchsorted on an unsorted column would
        # still return a slice, and the check then names the first backwards step in it.
        i0 = 0 if t0 <= _START else int(np.searchsorted(self._t, t0, side="left"))
        i1 = len(self._t) if t1 >= _END else int(np.searchsorted(self._t, t1, side="left"))
        return self.events[i0:max(i0, i1)]

    def read_all(self) -> np.ndarray:
        return self.events


def open_numpy(path: Path) -> ArraySource:
    try:
        return _open_numpy(path)
    # SyntaxError/TokenError: np.load parses a .npy header as a Python literal; NotImplementedError:
    # zipfile meets a damaged .npz's compression or version field.
    except (ValueError, OSError, EOFError, zipfile.BadZipFile, KeyError, SyntaxError, TokenError, NotImplementedError) as exc:
        if isinstance(exc, RecordingError):
            raise
        raise TruncatedFileError(path, f"NumPy could not read it ({type(exc).__name__}: {exc}); the file is truncated or not a "
                                       "NumPy file") from None


def _open_numpy(path: Path) -> ArraySource:
    with open(path, "rb") as f:
        magic = f.read(6)
    if not (magic == b"\x93NUMPY" or magic[:4] in (b"PK\x03\x04", b"PK\x05\x06")):
        raise UnsupportedFormatError(path, f"not a NumPy file: a .npy starts with b'\\x93NUMPY' and a .npz is a zip archive, but it "
                                           f"starts with {magic!r}")
    data = np.load(path, allow_pickle=False)
    stated: Optional[SensorSize] = None
    if isinstance(data, np.ndarray):
        if data.dtype.names is None:
            raise RecordingError(path, f"a plain {data.dtype} {data.shape} array has no named columns; save a structured array with x, y, t, p")
        return ArraySource(data, path, "npy")
    with data:
        keys = set(data.files)
        if {"x", "y", "t", "p"} <= keys:
            columns = {k: data[k] for k in "xytp"}
            if columns["t"].dtype.kind == "f":  # refused before structured's int64 cast would truncate it
                raise RecordingError(path, "t is floating point; give integer microseconds")
            events = structured(columns)
        elif len(keys) == 1 or "event_data" in keys:
            arr = data["event_data" if "event_data" in keys else keys.pop()]
            if arr.dtype.names is None:
                raise RecordingError(path, f"the .npz holds {sorted(data.files)}; expected x, y, t, p or one structured array")
            events = arr
        else:
            raise RecordingError(path, f"the .npz holds {sorted(data.files)}; expected x, y, t, p or one structured array")
        if "sensor_size" in keys:
            given = np.asarray(data["sensor_size"]).reshape(-1)
            if len(given) not in (2, 3) or given.dtype.kind not in "biuf" or not_whole(given).any():  # (W, H) or tonic's (W, H, polarities)
                raise RecordingError(path, f"sensor_size holds {given.tolist()}; expected (width, height) or (width, height, 2)")
            stated = (int(given[0]), int(given[1]))
        elif "resolution" in keys:  # the I2E fork's convention: [H, W]
            h, w = (int(v) for v in data["resolution"])
            stated = (w, h)
    return ArraySource(events, path, "npz", stated)

