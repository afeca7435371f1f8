"""AEDAT files: 4.0 decoded by eventcv (read whole when opened), jAER's 2.0 of the DAVIS chips
decoded here, whole, with NumPy. A ``.aedat`` is either; its first bytes say which."""

from __future__ import annotations

import atexit
import functools
import os
import shutil
import tempfile
from pathlib import Path
from typing import Optional

import numpy as np

from ..events import EVENT_DTYPE
from .arrays import ArraySource
from .base import Source
from .errors import PASS_SENSOR_SIZE, SensorSizeError, TruncatedFileError, UnsupportedFormatError
from .eventcv_source import EventcvSource
from .headers import SensorSize, read_aedat2_header, read_aedat4_header


def open_aedat(path: Path, sensor_size: Optional[SensorSize]) -> Source:
    """A ``.aedat`` file: AEDAT 4.0 where it starts with its magic, else jAER's AEDAT 2.0."""
    with open(path, "rb") as f:
        magic = f.read(14)
    return open_aedat4(path) if magic.startswith(b"#!AER-DAT4") else open_aedat2(path, sensor_size)


def open_aedat4(path: Path) -> EventcvSource:
    header = read_aedat4_header(path)
    if header.geometry is None:
        raise SensorSizeError(path, "the AEDAT 4.0 header describes no polarity-event stream (no EVTS output with sizeX/sizeY)")
    if path.suffix.lower() == ".aedat4":
        return EventcvSource(path, "aedat4", header.geometry)
    # eventcv picks its decoder by extension only (it has no format argument) and reads a .aedat
    # as AEDAT 2.0: hand it a symbolic link named .aedat4 (nothing is copied). eventcv reopens the
    # path on every slice, so the link lives until the source is closed (or the process exits).
    tmp = Path(tempfile.mkdtemp(prefix="megaevent-aedat4-"))
    link = tmp / (path.stem + ".aedat4")
    remove = functools.partial(shutil.rmtree, tmp, ignore_errors=True)
    atexit.register(remove)
    try:
        os.symlink(path.resolve(), link)
    except OSError as exc:
        remove()
        raise UnsupportedFormatError(path, f"it holds AEDAT 4.0 but is named {path.suffix}, and eventcv chooses its decoder by "
                                           f"extension; no symbolic link could be made ({exc}): rename it to .aedat4") from None
    try:
        src = EventcvSource(path, "aedat4", header.geometry, open_as=link)
    except BaseException:
        remove()
        raise
    src._cleanup = remove
    return src


#: DAVIS chips of jAER's AEChip class names and their sensors, as eventcv names them (a substring
#: of the lower-cased class name). Other DAVIS chips (Davis640, DavisBaseCamera) need sensor_size.
_DAVIS_SIZES = (("davis346", (346, 260)), ("davis240", (240, 180)), ("davis208", (208, 192)), ("davis128", (128, 128)))
#: jAER chips whose addresses are not laid out as a DAVIS's: refused rather than misread.
_NON_DAVIS = ("dvs128", "tmpdiff128")
_AEDAT2_RECORD = np.dtype([("a", ">u4"), ("t", ">u4")])


def open_aedat2(path: Path, sensor_size: Optional[SensorSize]) -> ArraySource:
    """jAER AEDAT 2.0, decoded here in NumPy (eventcv takes an event starting with a ``#`` byte
    for a header line and silently drops events off the size it decodes with). Addresses follow
    the DAVIS layout as eventcv reads it: bit 31 marks APS/IMU samples and bit 10 external
    events (both skipped), y in bits 22-30 counted from the bottom (flipped to top-down here with
    the sensor height), x in bits 12-21, polarity in bit 11; timestamps are a 32-bit µs counter,
    unwrapped where it steps back by more than half its range."""
    header = read_aedat2_header(path)
    chip = (header.chip or "").lower()
    if any(k in chip for k in _NON_DAVIS):
        raise UnsupportedFormatError(path, f"the AEDAT 2.0 file is from a {header.chip}, whose address layout is not read; "
                                           "only the DAVIS family is")
    stated = next((size for key, size in _DAVIS_SIZES if key in chip), None)
    if stated is not None and sensor_size is not None and tuple(sensor_size) != stated:
        raise SensorSizeError(path, f"the file states a {stated[0]} x {stated[1]} sensor but sensor_size={tuple(sensor_size)} was given")
    size = stated or sensor_size
    if size is None:
        what = f"names the chip {header.chip!r}, whose sensor size is not known" if header.chip else "names no AEChip, so its sensor size is unknown"
        raise SensorSizeError(path, f"the AEDAT 2.0 header {what}; {PASS_SENSOR_SIZE}")
    w, h = int(size[0]), int(size[1])
    rec = np.fromfile(path, _AEDAT2_RECORD, count=header.n_events, offset=header.header_bytes)
    if len(rec) != header.n_events:
        raise TruncatedFileError(path, f"read {len(rec)} of the {header.n_events} AEDAT 2.0 events the file size implies")
    a, t = rec["a"], rec["t"].astype(np.int64)
    if len(t) > 1:  # every record's timestamp counts toward the wrap, as the counter runs for all of them
        t[1:] += np.cumsum(t[:-1] - t[1:] > 1 << 31) << 32
    keep = (a >> 31 == 0) & ((a >> 10) & 1 == 0)
    a, t = a[keep], t[keep]
    x, y_up = (a >> 12) & 0x3FF, (a >> 22) & 0x1FF
    off = (x >= w) | (y_up >= h)
    if off.any():
        i = int(np.flatnonzero(off)[0])
        raise SensorSizeError(path, f"an event at t={int(t[i])} µs (x={int(x[i])}, y={int(y_up[i])} counted from the bottom) lies outside "
                                    f"the {w} x {h} sensor; the sensor size is wrong for this file")
    events = np.empty(len(a), EVENT_DTYPE)
    events["x"], events["y"], events["t"], events["p"] = x, (h - 1) - y_up.astype(np.int64), t, (a >> 11) & 1
    return ArraySource(events, path, "aedat2", stated)

