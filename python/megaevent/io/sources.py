"""Event sources: one per family of file formats, each able to read a time range lazily.

A source answers ``time_range()`` (first and last timestamp, µs) and ``read(t0, t1)``: the
events with ``t0 <= t < t1`` as a structured array with fields ``x, y, t, p`` (``t`` in µs,
``p > 0`` ON), in file order. Field types and layout vary by source so that no copy is made
that the renderer does not need (eventcv hands over ``(N, 4)`` uint64 rows, which are viewed,
not converted). ``megaevent.io.EventRecording`` adds validation, hot-pixel filtering and windows.

Which formats are lazy (read window by window, memory bounded by the window, not the file):
Prophesee RAW EVT 2.0 (indexed and decoded by the Rust core, :mod:`megaevent.io.evt2`),
EVT 3.0 (eventcv's sparse byte/time index), HDF5 (binary search on the
timestamps on disk), Parquet (row group by row group) and ROS1 bags (message by message). eventcv reads AEDAT 4.0 and DAT files
whole when they are opened; AEDAT 2.0 is decoded here, whole, with NumPy.
"""

from __future__ import annotations

import atexit
import functools
import os
import shutil
import signal
import struct
import tempfile
import threading
import zipfile
from pathlib import Path
from typing import Any, Callable, Dict, List, Optional, Sequence, Tuple

import numpy as np

from .._numbers import not_whole
from ..events import EVENT_DTYPE
from .errors import (PASS_SENSOR_SIZE, PASS_TIME_UNIT, MissingCodecError, RecordingError, SensorSizeError, TruncatedFileError, UnsortedEventsError,
                     UnsupportedFormatError)
from .headers import SensorSize, read_aedat2_header, read_aedat4_header, read_dat_header, read_raw_header

#: eventcv's ``(N, 4)`` uint64 rows ``x, y, t, p`` seen as records, without a copy.
ECV_DTYPE = np.dtype({"names": ["x", "y", "t", "p"], "formats": ["<u8", "<u8", "<i8", "<u8"],
                      "offsets": [0, 8, 16, 24], "itemsize": 32})
#: ``read(t0, t1)`` bounds meaning "from the start" / "to the end of the recording": the int64
#: extremes. A source reads every event for them, whatever its timestamp, those bounds included
#: (``t1 == _END`` is not an exclusive bound that would drop an event at the int64 maximum), but
#: for eventcv's formats: its slice end is exclusive, so there only an event at exactly the int64
#: maximum is not read.
_START = -(1 << 63)
_END = (1 << 63) - 1


def compact(events: np.ndarray) -> np.ndarray:
    """Any structured ``x, y, t, p`` array as :data:`megaevent.events.EVENT_DTYPE` (p 0/1)."""
    if events.dtype == EVENT_DTYPE:
        return events
    out = np.empty(len(events), EVENT_DTYPE)
    out["x"], out["y"], out["t"] = events["x"], events["y"], events["t"]
    out["p"] = events["p"] > 0
    return out


class Source:
    """Base of the sources; subclasses set the attributes and implement ``read``."""

    path: Optional[Path] = None
    format: str = ""
    sensor_size: Optional[SensorSize] = None  # stated by the file, or None
    #: ``(size, why)`` taken where neither the file states a size nor one is given (a RAW file's plugin)
    assumed_size: Optional[Tuple[SensorSize, str]] = None
    n_events: Optional[int] = None

    def time_range(self) -> Optional[Tuple[int, int]]:
        raise NotImplementedError

    def read(self, t0: int, t1: int) -> np.ndarray:
        raise NotImplementedError

    def close(self) -> None:
        pass


# --------------------------------------------------------------------------------------------
# eventcv: Prophesee RAW and DAT, AEDAT 4.0, text; AEDAT 2.0 (decoded here)


class EventcvSource(Source):
    """Decoding through eventcv. The sensor size handed to eventcv is the format's coordinate
    range, never the assumed sensor: eventcv drops events outside a given size without a word,
    so the check against the real sensor is made on the decoded events instead."""

    # The largest coordinates each encoding can carry.
    _BOUNDS = {"evt2": (2048, 2048), "evt3": (2048, 2048), "dat": (16384, 16384), "aedat4": (32768, 32768), "text": (65536, 65536)}

    def __init__(self, path: Path, fmt: str, stated: Optional[SensorSize], *, bound: Optional[SensorSize] = None,
                 n_events: Optional[int] = None, open_as: Optional[Path] = None, **options: Any) -> None:
        import eventcv

        self.path, self.format, self.sensor_size = path, fmt, stated
        bound = bound or self._BOUNDS.get(fmt)
        try:
            self._reader = eventcv.open(str(open_as or path), sensor_size=bound, **options)
        except (ValueError, OSError, RuntimeError) as exc:
            raise RecordingError(path, f"eventcv could not open it as {fmt}: {exc}") from None
        self.n_events = int(self._reader.n_events) if n_events is None else n_events
        self._last: Optional[int] = None
        self._cleanup: Optional[Any] = None  # removes what was made for eventcv to open (see open_aedat4)

    def time_range(self) -> Optional[Tuple[int, int]]:
        if not self.n_events:
            return None
        first, last = self._reader.time_span("us")
        return int(first), int(last)

    #: How far past ``t1`` a range read first asks eventcv for (µs); doubled until the read is proven whole.
    _MARGIN_US = 256

    def _slice(self, t0: int, t1: int) -> np.ndarray:
        """eventcv's ``[t0, t1)``, the bounds clamped to int64 (eventcv's type). They are always
        given: eventcv's omitted end is not the end of the file (it drops the events of the last
        TIME words of an EVT 3.0 file), while ``t1_us`` = the int64 maximum reads them all."""
        rows = self._reader.slice(t0_us=int(max(t0, _START)), t1_us=int(min(t1, _END))).numpy()
        if rows.ndim != 2 or rows.shape[1] != 4 or rows.dtype != np.uint64:
            raise RecordingError(self.path, f"eventcv returned {rows.dtype} {rows.shape}, not (N, 4) uint64 rows")
        return np.ascontiguousarray(rows).view(ECV_DTYPE).reshape(-1)

    def read(self, t0: int, t1: int) -> np.ndarray:
        if t1 <= t0 or not self.n_events:
            return np.zeros(0, ECV_DTYPE)
        # eventcv's slice stops at the first TIME word >= its end, and EVT 3.0 TIME_LOW may step
        # back after it, so events just before the end can be lost. Ask for more and keep the read
        # only once it holds an event at or past t1: in a time-sorted stream (checked on every read)
        # nothing after that event is earlier than t1. A read reaching past the last event asks to
        # the end of the file, where eventcv has nothing to stop at.
        if self._last is None:
            self._last = self.time_range()[1]  # type: ignore[index]
        margin = self._MARGIN_US
        while True:
            # Python integers: t1 + margin cannot overflow; past the last event (or past int64) the
            # read goes to the end of the file (_END), as it does for t1 == _END itself.
            stop = _END if t1 + margin > min(self._last, _END) else t1 + margin
            ev = self._slice(t0, stop)
            t = ev["t"]
            if stop >= _END or (len(t) and t[-1] >= t1):
                break
            margin *= 2
        if t1 >= _END:
            return ev
        i = int(np.searchsorted(t, t1, side="left"))
        if i < len(t) and bool((t[i:] < t1).any()):  # unsorted: keep through the last early event, so the order check sees it
            i = int(np.flatnonzero(t < t1)[-1]) + 1
        return ev[:i]

    def read_frames(self, t0: int, t1: int) -> List[Tuple[int, Any]]:
        """eventcv's ``[(t_us, EventFrame), ...]`` of the intensity frames in ``[t0, t1)`` (AEDAT 4.0 carries them)."""
        return list(self._reader.read_frames(t0_us=int(max(t0, 0)), t1_us=int(min(t1, _END))))

    def close(self) -> None:
        if self._cleanup is not None:
            self._cleanup()


def open_raw(path: Path) -> Source:
    header = read_raw_header(path)
    if header.encoding == "evt21":
        raise UnsupportedFormatError(path, "EVT 2.1 is not decoded by eventcv; convert the file to EVT 3.0 with Metavision")
    if header.encoding == "evt2":
        from .evt2 import Evt2Source  # imports this module for Source

        return Evt2Source(path, header)
    if "end" in header.fields and header.payload_bytes:
        with open(path, "rb") as f:
            f.seek(header.header_bytes)
            lead = f.read(1)
        if lead == b"%":
            # eventcv reads every line that starts with '%' as header, even after '% end', and takes
            # no payload offset: it would silently decode the payload from the wrong byte.
            raise UnsupportedFormatError(path, f"its {header.encoding.upper()} payload (byte {header.header_bytes}, after '% end') starts "
                                               "with a '%' byte, which eventcv reads as one more header line, so it would misdecode "
                                               "every event (it takes no payload offset); read this file with another EVT decoder "
                                               "(the Metavision SDK, expelliarmus)")
    src = EventcvSource(path, header.encoding, header.geometry)
    src.assumed_size = header.plugin_geometry()
    src.header = header  # type: ignore[attr-defined]
    return src


def open_dat(path: Path) -> EventcvSource:
    header = read_dat_header(path)
    return EventcvSource(path, "dat", header.geometry, n_events=header.n_events)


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


# --------------------------------------------------------------------------------------------
# NumPy files and arrays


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


def _structured(columns: Dict[str, np.ndarray]) -> np.ndarray:
    n = {len(v) for v in columns.values()}
    if len(n) != 1:
        raise ValueError(f"x, y, t, p have different lengths: { {k: len(v) for k, v in columns.items()} }")
    out = np.empty(n.pop(), EVENT_DTYPE)
    for k in ("x", "y", "t"):
        out[k] = columns[k]
    out["p"] = np.asarray(columns["p"]) > 0
    return out


def open_numpy(path: Path) -> ArraySource:
    try:
        return _open_numpy(path)
    except (ValueError, OSError, EOFError, zipfile.BadZipFile, KeyError) as exc:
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
            if columns["t"].dtype.kind == "f":  # refused before _structured's int64 cast would truncate it
                raise RecordingError(path, "t is floating point; give integer microseconds")
            events = _structured(columns)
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


# --------------------------------------------------------------------------------------------
# HDF5

_CODECS = {
    0x8ECF: "ECF (Prophesee's Event Compression Format, filter 0x8ECF); install Prophesee's hdf5_ecf plugin "
            "(it ships with the Metavision SDK) and point HDF5_PLUGIN_PATH at it, or convert the file to EVT 3.0 .raw "
            "with metavision_file_to_raw",
    32015: "zstd (filter 32015); pip install hdf5plugin",
    32001: "Blosc (filter 32001); pip install hdf5plugin",
    32026: "Blosc2 (filter 32026); pip install hdf5plugin",
    32004: "LZ4 (filter 32004); pip install hdf5plugin",
    32008: "bitshuffle (filter 32008); pip install hdf5plugin",
    307: "bzip2 (filter 307); pip install hdf5plugin",
}

_NS_PER_UNIT = {"ns": 1, "us": 1_000, "ms": 1_000_000, "s": 1_000_000_000}
_UNIT_NAMES = {"nanoseconds": "ns", "nanosecond": "ns", "ns": "ns", "microseconds": "us", "microsecond": "us", "us": "us",
               "milliseconds": "ms", "ms": "ms", "seconds": "s", "s": "s"}


def _attr_str(value: Any) -> str:
    if isinstance(value, bytes):
        return value.decode("utf-8", "replace")
    if isinstance(value, np.ndarray) and value.shape == ():
        return _attr_str(value.item())
    return str(value)


def _check_codecs(path: Path, dset: Any) -> None:
    import h5py

    plist = dset.id.get_create_plist()
    for i in range(plist.get_nfilters()):
        code = plist.get_filter(i)[0]
        if not h5py.h5z.filter_avail(code):
            what = _CODECS.get(code, f"HDF5 filter {code}")
            raise MissingCodecError(path, f"dataset {dset.name} is compressed with {what.split(';')[0]}, which this HDF5 library "
                                          f"cannot decode. To read it: {what.split('; ', 1)[-1]}")


class Hdf5Source(Source):
    """The HDF5 layouts of the event datasets, read with h5py.

    ``prophesee``: ``/CD/events`` compound (x, y, p, t µs), root attribute ``geometry = "WxH"``.
    ``nsavp``: ``/events/{x_coordinates, y_coordinates, timestamps (ns), polarities}``, attributes
    ``width``/``height`` on ``/events``. ``dsec``: ``/events/{x, y, t, p}`` with ``t`` in µs from
    ``/t_offset`` (added here, so ``t`` is absolute) and ``/ms_to_idx``. ``plain``: ``x, y, t, p``
    at the root or in ``/events`` (eventcv writes this one, with root ``width``/``height``), ``t``
    in µs unless a ``units`` attribute or ``time_unit`` says otherwise. Layouts are recognised by
    their dataset names; ``time_unit`` overrides the unit (the Brisbane re-release stores ns).
    """

    def __init__(self, path: Path, time_unit: Optional[str] = None, layout: Optional[str] = None) -> None:
        import h5py

        try:
            import hdf5plugin  # noqa: F401  (registers zstd, Blosc, LZ4, ... where installed)
        except ImportError:
            pass
        self.path = path
        try:
            self._file = h5py.File(path, "r")
        except OSError as exc:
            msg = str(exc)
            kind = TruncatedFileError if "truncated" in msg or "eof" in msg.lower() else RecordingError
            raise kind(path, f"h5py cannot open it: {msg}") from None
        try:
            self._setup(time_unit, layout)
        except BaseException:
            self._file.close()
            raise

    def _setup(self, time_unit: Optional[str], layout: Optional[str]) -> None:
        f = self._file
        self._compound: Optional[Any] = None
        self._cols: Dict[str, Any] = {}
        self._offset_us = 0
        geometry_from: List[Any] = [f]
        unit = "us"
        found = layout
        if (layout in (None, "prophesee")) and "CD" in f and "events" in f["CD"]:
            found, self._compound = "prophesee", f["CD"]["events"]
        elif layout in (None, "nsavp") and "events" in f and isinstance(f["events"], h5py_group()) and "x_coordinates" in f["events"]:
            g = f["events"]
            found, unit = "nsavp", "ns"
            self._cols = {"x": g["x_coordinates"], "y": g["y_coordinates"], "t": g["timestamps"], "p": g["polarities"]}
            geometry_from = [g, f]
        elif layout in (None, "dsec", "plain") and "events" in f and isinstance(f["events"], h5py_group()) and {"x", "y", "t", "p"} <= set(f["events"]):
            g = f["events"]
            self._cols = {k: g[k] for k in "xytp"}
            geometry_from = [g, f]
            if "t_offset" in f or "ms_to_idx" in f:
                found = "dsec"
                self._offset_us = int(np.asarray(f["t_offset"][()])) if "t_offset" in f else 0
            else:
                found = "plain"
        elif layout in (None, "plain") and {"x", "y", "t", "p"} <= set(f):
            found, self._cols = "plain", {k: f[k] for k in "xytp"}
        elif layout in (None, "plain") and "events" in f and getattr(f["events"], "dtype", None) is not None and f["events"].dtype.names \
                and {"x", "y", "t", "p"} <= set(f["events"].dtype.names):
            found, self._compound = "plain", f["events"]
        else:
            found = None
        if found is None:
            names: List[str] = []
            f.visit(names.append)
            raise UnsupportedFormatError(self.path, f"no event layout found (looked for /CD/events, /events/x_coordinates..., /events/{{x,y,t,p}}, "
                                                    f"/{{x,y,t,p}}); the file holds {names[:20]}")
        self.format = f"hdf5-{found}"
        tds = self._compound if self._compound is not None else self._cols["t"]
        for ds in ([self._compound] if self._compound is not None else list(self._cols.values())):
            _check_codecs(self.path, ds)  # type: ignore[arg-type]
        declared = tds.attrs.get("units", tds.attrs.get("unit")) if self._compound is None else None
        if declared is not None:
            unit = _UNIT_NAMES.get(_attr_str(declared).strip().lower(), unit)
        for holder in geometry_from:
            if "timestamp_scale_ms" in holder.attrs:  # eventcv's files
                scale = float(np.asarray(holder.attrs["timestamp_scale_ms"]))
                unit = {1e-6: "ns", 1e-3: "us", 1.0: "ms", 1e3: "s"}.get(scale, unit)
        if time_unit is not None:
            if time_unit not in _NS_PER_UNIT:
                raise ValueError(f"time_unit must be one of {sorted(_NS_PER_UNIT)}, got {time_unit!r}")
            unit = time_unit
        self.time_unit = unit
        if (tds.dtype.kind == "f") if self._compound is None else (tds.dtype["t"].kind == "f"):
            raise UnsupportedFormatError(self.path, "floating-point timestamps are not read; events need integer timestamps")
        self.sensor_size = self._geometry(geometry_from)
        self._tds = tds
        self.n_events = int(tds.shape[0])
        lengths = {k: int(v.shape[0]) for k, v in self._cols.items()}
        if len(set(lengths.values())) > 1:
            raise TruncatedFileError(self.path, f"the event columns have different lengths {lengths}; the file is truncated or damaged")

    def _geometry(self, holders: Sequence[Any]) -> Optional[SensorSize]:
        for h in holders:
            a = h.attrs
            if "geometry" in a:
                text = _attr_str(a["geometry"])
                parts = text.lower().replace(" ", "").split("x")
                if len(parts) == 2 and all(p.isdigit() for p in parts):
                    return int(parts[0]), int(parts[1])
            if "width" in a and "height" in a:
                return int(np.asarray(a["width"])), int(np.asarray(a["height"]))
        return None

    # Native timestamps <-> µs ------------------------------------------------------------
    def _to_us(self, t: np.ndarray) -> np.ndarray:
        t = t.astype(np.int64, copy=False)
        k = _NS_PER_UNIT[self.time_unit]
        if k == 1_000:
            out = t
        elif k < 1_000:
            out = t // (1_000 // k)
        else:
            out = t * (k // 1_000)
        return out + self._offset_us if self._offset_us else out

    def _native(self, t_us: int) -> int:
        """Smallest native timestamp whose µs value is ``>= t_us``."""
        t_us -= self._offset_us
        k = _NS_PER_UNIT[self.time_unit]
        return t_us * (1_000 // k) if k <= 1_000 else -(-t_us // (k // 1_000))

    def _t_at(self, i: int) -> int:
        try:
            v = self._tds[i]
        except OSError as exc:  # a damaged chunk: say which file and where
            raise RecordingError(self.path, f"reading the timestamp of event {i} failed: {exc}") from None
        return int(v["t"] if self._compound is not None else v)

    def _search(self, t_native: int) -> int:
        """First index whose timestamp is ``>= t_native`` (timestamps assumed sorted), by
        bisection on disk: ~log2(N) single-element reads, each one chunk at most."""
        lo, hi = 0, self.n_events
        while lo < hi:
            mid = (lo + hi) // 2
            if self._t_at(mid) < t_native:
                lo = mid + 1
            else:
                hi = mid
        return lo

    def time_range(self) -> Optional[Tuple[int, int]]:
        if not self.n_events:
            return None
        first, last = self._t_at(0), self._t_at(self.n_events - 1)
        return int(self._to_us(np.array([first]))[0]), int(self._to_us(np.array([last]))[0])

    def read_index(self, i0: int, i1: int) -> np.ndarray:
        if self._compound is not None:
            try:
                rec = self._compound[i0:i1]
            except OSError as exc:
                raise RecordingError(self.path, f"reading events {i0}..{i1} failed: {exc}") from None
            if self.time_unit == "us" and not self._offset_us:
                return rec
            return _structured({"x": rec["x"], "y": rec["y"], "t": self._to_us(rec["t"]), "p": rec["p"]})
        try:
            cols = {k: v[i0:i1] for k, v in self._cols.items()}
        except OSError as exc:
            raise RecordingError(self.path, f"reading events {i0}..{i1} failed: {exc}") from None
        cols["t"] = self._to_us(cols["t"])
        return _structured(cols)

    def read(self, t0: int, t1: int) -> np.ndarray:
        if t1 <= t0 or not self.n_events:
            return self.read_index(0, 0)
        i0 = self._search(self._native(t0)) if t0 > _START else 0
        i1 = self._search(self._native(t1)) if t1 < _END else self.n_events
        return self.read_index(i0, max(i0, i1))

    def close(self) -> None:
        self._file.close()


def h5py_group() -> type:
    import h5py

    return h5py.Group


# --------------------------------------------------------------------------------------------
# Parquet


class ParquetSource(Source):
    """Columns ``t, x, y, p`` of a Parquet file (the Brisbane-Event-VPR release on HuggingFace:
    a pandas frame of tonic's DAVIS reading written by fastparquet, ``t`` in absolute µs), read
    with pyarrow row group by row group. The first and last timestamp of every row group (its
    statistics, else read once from the ``t`` column alone) index the file, so a read decodes
    only the row groups that overlap ``[t0, t1)``, and the last two decoded are kept for the
    windows that follow: memory is bounded by the row groups, not the file. Timestamps must be sorted (checked across row groups here, within them by the
    recording)."""

    _COLUMNS = ("x", "y", "t", "p")

    def __init__(self, path: Path, time_unit: Optional[str] = None) -> None:
        try:
            import pyarrow.parquet as pq
        except ImportError:
            raise RecordingError(path, "reading Parquet needs the pyarrow package: pip install 'megaevent[io]'") from None
        self.path, self.format = path, "parquet"
        try:
            self._file = pq.ParquetFile(path)
        except Exception as exc:  # pyarrow raises ArrowInvalid / OSError for a damaged file
            raise TruncatedFileError(path, f"pyarrow cannot open it as Parquet ({exc}); the file is truncated or not Parquet") from None
        names = list(self._file.schema_arrow.names)
        missing = [c for c in self._COLUMNS if c not in names]
        if missing:
            raise UnsupportedFormatError(path, f"no column(s) {missing}; event Parquet files need columns t, x, y, p, and this one "
                                               f"has {names}")
        t_type = self._file.schema_arrow.field("t").type
        if not (str(t_type).startswith(("int", "uint"))):
            raise UnsupportedFormatError(path, f"column t is {t_type}; events need integer timestamps (µs)")
        self.time_unit = time_unit or "us"
        if self.time_unit not in _NS_PER_UNIT:
            raise ValueError(f"time_unit must be one of {sorted(_NS_PER_UNIT)}, got {time_unit!r}")
        md = self._file.metadata
        self.n_events = int(md.num_rows)
        self._groups = [g for g in range(md.num_row_groups) if md.row_group(g).num_rows > 0]
        t_col = names.index("t")
        firsts, lasts = [], []
        for g in self._groups:
            stats = md.row_group(g).column(t_col).statistics
            if stats is not None and stats.has_min_max:
                lo, hi = int(stats.min), int(stats.max)
            else:  # no statistics written: one pass over the t column alone
                t = self._read_groups([g], ["t"])["t"]
                lo, hi = int(t.min()), int(t.max())
            firsts.append(lo)
            lasts.append(hi)
        self._first = np.array(firsts, np.int64)
        self._last = np.array(lasts, np.int64)
        if len(self._first) > 1 and np.any(self._first[1:] < self._last[:-1]):
            g = int(np.flatnonzero(self._first[1:] < self._last[:-1])[0])
            raise UnsortedEventsError(path, f"row group {self._groups[g + 1]} starts at t={self._first[g + 1]} before row group "
                                            f"{self._groups[g]} ends (t={self._last[g]}); events must be sorted by t")
        self.sensor_size = None  # the columns say nothing of the sensor
        self._decoded: Dict[int, Dict[str, np.ndarray]] = {}  # row group -> columns, the last two decoded

    #: Row groups kept decoded: fastparquet writes up to 50 M rows a group, so windows read one
    #: after another must not decode their group again each time; two cover a window across a boundary.
    KEEP_GROUPS = 2

    def _group(self, g: int) -> Dict[str, np.ndarray]:
        cols = self._decoded.pop(g, None)
        if cols is None:
            cols = self._read_groups([self._groups[g]], self._COLUMNS)
            cols["t"] = self._to_us(cols["t"])
        self._decoded[g] = cols
        while len(self._decoded) > self.KEEP_GROUPS:
            self._decoded.pop(next(iter(self._decoded)))
        return cols

    def _read_groups(self, groups: Sequence[int], columns: Sequence[str]) -> Dict[str, np.ndarray]:
        try:
            table = self._file.read_row_groups(list(groups), columns=list(columns))
        except Exception as exc:
            raise TruncatedFileError(self.path, f"reading row groups {list(groups)} failed ({exc}); the file is damaged") from None
        return {c: table.column(c).to_numpy() for c in columns}

    def _to_us(self, t: np.ndarray) -> np.ndarray:
        k = _NS_PER_UNIT[self.time_unit]
        t = t.astype(np.int64, copy=False)
        return t if k == 1_000 else (t // (1_000 // k) if k < 1_000 else t * (k // 1_000))

    def time_range(self) -> Optional[Tuple[int, int]]:
        if not self.n_events:
            return None
        return int(self._to_us(self._first[:1])[0]), int(self._to_us(self._last[-1:])[0])

    def read(self, t0: int, t1: int) -> np.ndarray:
        if t1 <= t0 or not self.n_events:
            return np.zeros(0, EVENT_DTYPE)
        first, last = self._to_us(self._first), self._to_us(self._last)
        g0 = 0 if t0 <= _START else int(np.searchsorted(last, t0, side="left"))
        g1 = len(first) if t1 >= _END else int(np.searchsorted(first, t1, side="left"))
        if g0 >= g1:
            return np.zeros(0, EVENT_DTYPE)
        if g1 - g0 <= self.KEEP_GROUPS:
            parts = [self._group(g) for g in range(g0, g1)]
            cols = {k: np.concatenate([c[k] for c in parts]) if len(parts) > 1 else parts[0][k] for k in self._COLUMNS}
        else:  # a long read: decoded once, not kept
            cols = self._read_groups(self._groups[g0:g1], self._COLUMNS)
            cols["t"] = self._to_us(cols["t"])
        t = cols["t"]
        i0 = 0 if t0 <= _START else int(np.searchsorted(t, t0, side="left"))
        i1 = len(t) if t1 >= _END else int(np.searchsorted(t, t1, side="left"))
        return _structured({k: v[i0:max(i0, i1)] for k, v in cols.items()})

    def close(self) -> None:
        self._decoded.clear()
        getattr(self._file, "close", lambda: None)()  # ParquetFile.close arrived in pyarrow 12


# --------------------------------------------------------------------------------------------
# ROS1 bags

#: ``dvs_msgs/Event`` as ROS1 serialises it: uint16 x, uint16 y, time ts (uint32 s, uint32 ns), bool polarity.
_DVS_EVENT = np.dtype([("x", "<u2"), ("y", "<u2"), ("sec", "<u4"), ("nsec", "<u4"), ("p", "u1")])
_DVS_TYPES = ("dvs_msgs/msg/EventArray", "prophesee_event_msgs/msg/EventArray")
_PACKET_TYPE = "event_camera_msgs/msg/EventPacket"


def _parse_event_array(raw: bytes) -> Tuple[int, int, np.ndarray]:
    """(width, height, events) of a serialised ``dvs_msgs/EventArray``: Header (seq, stamp,
    frame_id), height, width, then the events, 13 bytes each, parsed as one NumPy view."""
    n_id = struct.unpack_from("<I", raw, 12)[0]
    pos = 16 + n_id
    height, width, n = struct.unpack_from("<III", raw, pos)
    pos += 12
    if len(raw) < pos + 13 * n:
        raise ValueError(f"message holds {len(raw) - pos} bytes for {n} events")
    ev = np.frombuffer(raw, _DVS_EVENT, count=n, offset=pos)
    out = np.empty(n, EVENT_DTYPE)
    out["x"], out["y"] = ev["x"], ev["y"]
    out["t"] = ev["sec"].astype(np.int64) * 1_000_000 + ev["nsec"] // 1000  # floor to µs, as eventcv does
    out["p"] = ev["p"] > 0
    return width, height, out


def _unlink_quietly(path: Path) -> None:
    try:
        os.unlink(path)
    except OSError:
        pass


def _remove_on_sigterm(path: Path) -> Callable[[], None]:
    """Makes a SIGTERM remove ``path`` while it is being written; returns the undo.

    Under SIGTERM's default action the process dies without running ``atexit``, so a file it was
    writing stays behind (a SLURM time limit, ``kill``). Where that default is in force, and only
    in the main thread (the only one that may set handlers), a handler is set that removes the
    file, puts the default back and sends itself SIGTERM again: the process still dies of SIGTERM.
    A Python handler already set (or SIG_IGN, or a handler from C) is left alone: whatever such a
    handler raises unwinds through the writer, which removes the file on its way out."""
    sig = getattr(signal, "SIGTERM", None)
    if sig is None or threading.current_thread() is not threading.main_thread() or signal.getsignal(sig) is not signal.SIG_DFL:
        return lambda: None

    def on_term(signum: int, frame: Any) -> None:
        _unlink_quietly(path)
        signal.signal(sig, signal.SIG_DFL)
        os.kill(os.getpid(), sig)

    try:
        signal.signal(sig, on_term)
    except (ValueError, OSError):
        return lambda: None

    def undo() -> None:
        if signal.getsignal(sig) is on_term:  # not one set since, by someone else
            signal.signal(sig, signal.SIG_DFL)

    return undo


class BagSource(Source):
    """ROS1 bags through ``rosbags``. ``dvs_msgs/EventArray`` (and Prophesee's identical
    ``prophesee_event_msgs/EventArray``) messages are indexed once (first and last event time
    of every message), then read message by message. ``event_camera_msgs/EventPacket`` messages
    carry raw EVT 3.0 (or 2.0) bytes: their payloads are written, in order, to a temporary
    ``.raw`` file that eventcv then decodes and indexes, so their decoding is eventcv's.

    That spool file (``megaevent-bag-*.raw`` in the temporary directory) is removed as soon as
    eventcv has opened it: eventcv maps the file when it opens it and reads every slice from that
    mapping, never from the path again, so nothing is left behind however the process ends
    (SIGTERM, SIGKILL). While it is being written, a SIGTERM under the default action removes it
    (see ``_remove_on_sigterm``) and an exception (Ctrl-C) does; where the file cannot be removed
    while open (Windows), ``close()`` or the exit of the process removes it."""

    def __init__(self, path: Path, topic: Optional[str] = None) -> None:
        try:
            from rosbags.rosbag1 import Reader
        except ImportError:
            raise RecordingError(path, "reading ROS bags needs the rosbags package: pip install 'megaevent[io]'") from None
        self.path = path
        try:
            self._bag = Reader(path)
            self._bag.open()
        except Exception as exc:  # rosbags raises its own ReaderError for damaged bags
            raise TruncatedFileError(path, f"rosbags cannot open it ({exc}); the bag is truncated or damaged") from None
        try:
            self._setup(topic)
        except BaseException:
            self._bag.close()
            raise

    def _setup(self, topic: Optional[str]) -> None:
        conns = list(self._bag.connections)
        events = [c for c in conns if c.msgtype in _DVS_TYPES + (_PACKET_TYPE,)]
        if topic is not None:
            events = [c for c in events if c.topic == topic]
        topics = sorted({(c.topic, c.msgtype) for c in conns})
        if not events:
            raise UnsupportedFormatError(self.path, f"no event topic{'' if topic is None else f' {topic!r}'} of type dvs_msgs/EventArray or "
                                                    f"event_camera_msgs/EventPacket; the bag has {topics}")
        if len({c.topic for c in events}) > 1:
            raise RecordingError(self.path, f"several event topics {sorted({c.topic for c in events})}; pass topic=")
        self._conns = events
        self.topic = events[0].topic
        self.msgtype = events[0].msgtype
        self._spool: Optional[EventcvSource] = None
        if self.msgtype == _PACKET_TYPE:
            self._spool_packets()
        else:
            self._index()

    def _messages(self, start: Optional[int] = None, stop: Optional[int] = None):  # type: ignore[no-untyped-def]
        try:
            yield from self._bag.messages(connections=self._conns, start=start, stop=stop)
        except Exception as exc:
            raise TruncatedFileError(self.path, f"reading messages failed ({exc}); the bag is truncated or damaged") from None

    def _index(self) -> None:
        stamps, firsts, lasts, counts = [], [], [], []
        width = height = 0
        for _, stamp, raw in self._messages():
            try:
                w, h, ev = _parse_event_array(raw)
            except (ValueError, struct.error) as exc:
                raise TruncatedFileError(self.path, f"a {self.msgtype} message at bag time {stamp} ns is cut short ({exc})") from None
            width, height = width or w, height or h
            if len(ev):
                stamps.append(stamp)
                firsts.append(int(ev["t"][0]))
                lasts.append(int(ev["t"][-1]))
                counts.append(len(ev))
        self.format = "bag-dvs"
        self.sensor_size = (int(width), int(height)) if width and height else None
        self._stamps = np.array(stamps, np.int64)
        self._first = np.array(firsts, np.int64)
        self._last_max = np.maximum.accumulate(np.array(lasts, np.int64)) if lasts else np.zeros(0, np.int64)
        self._lasts = np.array(lasts, np.int64)
        self.n_events = int(sum(counts))

    def _spool_packets(self) -> None:
        from rosbags.typesys import Stores, get_types_from_msg, get_typestore

        store = get_typestore(Stores.ROS1_NOETIC)
        conn = self._conns[0]
        store.register(get_types_from_msg(conn.msgdef.data, conn.msgtype))
        fd, name = tempfile.mkstemp(prefix="megaevent-bag-", suffix=".raw")
        self._tmp = Path(name)
        remove = functools.partial(_unlink_quietly, self._tmp)
        atexit.register(remove)
        undo_sigterm = _remove_on_sigterm(self._tmp)
        try:
            self._write_spool(fd, store, conn)
            try:  # before the SIGTERM handler goes: eventcv has the file mapped and never reopens the path
                os.unlink(self._tmp)
            except OSError:  # an open file cannot be removed here (Windows): close() or atexit removes it
                pass
            else:
                atexit.unregister(remove)
        except BaseException:
            remove()
            atexit.unregister(remove)
            raise
        finally:
            undo_sigterm()

    def _write_spool(self, fd: int, store: Any, conn: Any) -> None:
        encoding: Optional[str] = None
        size: Optional[Tuple[int, int]] = None
        evt = "3.0"
        first = True  # before the first payload byte
        with os.fdopen(fd, "wb") as out:
            for _, stamp, raw in self._messages():
                try:
                    msg = store.deserialize_ros1(raw, conn.msgtype)
                except Exception as exc:
                    raise TruncatedFileError(self.path, f"an EventPacket at bag time {stamp} ns cannot be decoded ({exc})") from None
                if encoding is None:
                    encoding, size = msg.encoding, (int(msg.width), int(msg.height))
                    evt = {"evt3": "3.0", "evt2": "2.0"}.get(encoding, "")
                    if not evt:
                        raise UnsupportedFormatError(self.path, f"EventPacket encoding {encoding!r} is not read (evt3 and evt2 are)")
                    out.write(f"% evt {evt}\n% end\n".encode())
                elif msg.encoding != encoding:
                    raise UnsupportedFormatError(self.path, f"packet encodings change from {encoding!r} to {msg.encoding!r}")
                payload = np.ascontiguousarray(msg.events)
                if first and len(payload):
                    first = False
                    if payload[0] == 0x25:
                        # eventcv would read a leading '%' byte as a header line (it takes no payload
                        # offset): lead with an OTHERS word, which decoders skip and sets no state.
                        out.write(b"\x00\xe0" if evt == "3.0" else b"\x00\x00\x00\xe0")
                out.write(memoryview(payload))
            if encoding is None:
                out.write(b"% evt 3.0\n% end\n")
        self._spool = EventcvSource(self._tmp, "evt3" if evt == "3.0" else "evt2", None)
        self.format = f"bag-{encoding}"
        self.sensor_size = size if size and all(size) else None
        self.n_events = self._spool.n_events

    def time_range(self) -> Optional[Tuple[int, int]]:
        if self._spool is not None:
            return self._spool.time_range()
        if not self.n_events:
            return None
        return int(self._first.min()), int(self._last_max[-1])

    def read(self, t0: int, t1: int) -> np.ndarray:
        if self._spool is not None:
            return self._spool.read(t0, t1)
        if t1 <= t0 or not self.n_events:
            return np.zeros(0, EVENT_DTYPE)
        t0, t1 = max(t0, _START), min(t1, _END)
        i0 = int(np.searchsorted(self._last_max, t0, side="left"))
        i1 = int(np.searchsorted(self._first, t1, side="left")) if t1 < _END and np.all(np.diff(self._first) >= 0) else len(self._first)
        if i0 >= i1:
            return np.zeros(0, EVENT_DTYPE)
        parts = []
        for _, _, raw in self._messages(start=int(self._stamps[i0:i1].min()), stop=int(self._stamps[i0:i1].max()) + 1):
            ev = _parse_event_array(raw)[2]
            if len(ev) and ev["t"][-1] >= t0 and (t1 >= _END or ev["t"][0] < t1):
                parts.append(ev[(ev["t"] >= t0) & ((ev["t"] < t1) | (t1 >= _END))])
        return np.concatenate(parts) if parts else np.zeros(0, EVENT_DTYPE)

    def close(self) -> None:
        self._bag.close()
        if self._spool is not None:
            self._spool.close()
            self._tmp.unlink(missing_ok=True)


#: Every format read: (name, extensions, where its sensor size comes from, its time unit). The
#: readers dispatch on these extensions; ``megaevent frames --help`` and the README list them.
FORMATS: Tuple[Tuple[str, Tuple[str, ...], str, str], ...] = (
    ("Prophesee RAW EVT 2.0 / 3.0", (".raw",), "header, else its plugin_name's sensor", "µs"),
    ("Prophesee DAT, CD events", (".dat",), "header, else given", "µs"),
    ("AEDAT 4.0", (".aedat4", ".aedat"), "header", "µs"),
    ("AEDAT 2.0, jAER DAVIS chips", (".aedat",), "its chip, else given", "µs"),
    ("HDF5: Prophesee, NSAVP, DSEC, plain", (".h5", ".hdf5", ".hdf"), "attributes, else given",
     "µs (NSAVP: ns); a units attribute, or the unit given, overrides"),
    ("ROS1 bag: dvs_msgs, event_camera_msgs", (".bag",), "messages", "µs"),
    ("Parquet: columns t, x, y, p (Brisbane on HuggingFace)", (".parquet",), "given", "µs; the unit given overrides"),
    ("NumPy: x, y, t, p fields or arrays", (".npy", ".npz"), ".npz sensor_size or resolution, else given", "integer µs"),
    ("text: t x y p a line, or a header row", (".txt", ".csv"), "given", "must be given"),
)
#: Formats whose unit ``time_unit`` sets: the one text files need, the one HDF5 files override.
TIME_UNIT_SUFFIXES = (".txt", ".csv", ".h5", ".hdf5", ".hdf", ".parquet")


def open_source(path: Path, sensor_size: Optional[SensorSize] = None, *, time_unit: Optional[str] = None,
                topic: Optional[str] = None, hdf5_layout: Optional[str] = None) -> Source:
    """The source for a file, chosen by its extension (and checked against its magic bytes)."""
    suffix = "".join(path.suffixes[-1:]).lower()
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such recording")
    if path.stat().st_size == 0:
        raise RecordingError(path, "the file is empty (0 bytes): no header and no events")
    if time_unit is not None and suffix not in TIME_UNIT_SUFFIXES:
        raise RecordingError(path, f"time_unit applies to text and HDF5 files only (and Parquet); {suffix or 'this'} files give their times in µs")
    if time_unit is not None and time_unit not in _NS_PER_UNIT:
        raise ValueError(f"time_unit must be one of {sorted(_NS_PER_UNIT)}, got {time_unit!r}")
    if suffix == ".raw":
        return open_raw(path)
    if suffix == ".dat":
        return open_dat(path)
    if suffix == ".aedat4":
        return open_aedat4(path)
    if suffix == ".aedat":
        with open(path, "rb") as f:
            magic = f.read(14)
        return open_aedat4(path) if magic.startswith(b"#!AER-DAT4") else open_aedat2(path, sensor_size)
    if suffix in (".h5", ".hdf5", ".hdf"):
        return Hdf5Source(path, time_unit=time_unit, layout=hdf5_layout)
    if suffix == ".bag":
        return BagSource(path, topic)
    if suffix == ".parquet":
        return ParquetSource(path, time_unit=time_unit)
    if suffix in (".npy", ".npz"):
        return open_numpy(path)
    if suffix in (".txt", ".csv"):
        if sensor_size is None:
            raise SensorSizeError(path, f"text event files state no sensor size; {PASS_SENSOR_SIZE}")
        if time_unit is None:
            raise RecordingError(path, f"text event files state no time unit, and guessing it from the values can be wrong by 1000x; "
                                       f"{PASS_TIME_UNIT}")
        return EventcvSource(path, "text", None, time_unit=time_unit)
    known = sorted({e for _, exts, _, _ in FORMATS for e in exts})
    raise UnsupportedFormatError(path, f"unknown event file extension {suffix!r}; read are {', '.join(known)}")


# --------------------------------------------------------------------------------------------
# Recordings inside zip archives (NYC-Event-VPR ships its .raw files zipped)

#: Free space left on the temporary file system after a spool (bytes), so a spool never fills it.
SPOOL_RESERVE = 1 << 30


class _Borrowed:
    """A cached source lent to one :class:`EventRecording`: its ``close()`` returns it to the cache."""

    def __init__(self, source: Source, release: Callable[[], None]) -> None:
        self.__dict__.update(_source=source, _release=release, _closed=False)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._source, name)

    def __setattr__(self, name: str, value: Any) -> None:
        setattr(self._source, name, value)

    def close(self) -> None:
        if not self._closed:
            self.__dict__["_closed"] = True
            self._release()


class _ZipSpool:
    """The sources of the zip members opened last, kept open so that the passes of an export (time
    range, frames, events after the last window) spool a member once where they fit: at most
    ``MEGAEVENT_ZIP_SPOOL_GB`` (default 0: the last member only) of spooled bytes are held, the
    least recently used closed first, but never one a recording is reading. Each pass of an export
    visits every recording in turn, so a budget smaller than the whole dataset spools each member
    once per pass; consecutive reads of one member (evaluation batches) spool it once."""

    def __init__(self) -> None:
        self.open: "Dict[Tuple[Any, ...], Tuple[Source, int]]" = {}  # in order of use, the last used last
        self.users: "Dict[Tuple[Any, ...], int]" = {}  # recordings reading each member now: never closed under them
        self.leftovers: List[Path] = []  # spools that could not be removed while open (Windows)
        atexit.register(self.clear)

    @staticmethod
    def budget() -> int:
        text = os.environ.get("MEGAEVENT_ZIP_SPOOL_GB", "0")
        try:
            return max(0, int(float(text) * 2**30))
        except ValueError:
            raise ValueError(f"MEGAEVENT_ZIP_SPOOL_GB={text!r} is not a number of GiB") from None

    def get(self, key: Tuple[Any, ...]) -> Optional[Source]:
        hit = self.open.pop(key, None)
        if hit is None:
            return None
        self.open[key] = hit
        return hit[0]

    def make_room(self, size: int) -> None:
        """Closes the least recently used members until ``size`` more bytes fit the budget."""
        budget = self.budget()
        for key in list(self.open):
            if sum(n for _, n in self.open.values()) + size <= budget:
                break
            if not self.users.get(key):
                self.open.pop(key)[0].close()
        for path in self.leftovers:
            _unlink_quietly(path)
        self.leftovers = []

    def trim(self) -> None:
        """Closes the least recently used members not in use while over the budget, the last one kept."""
        budget = self.budget()
        for key in list(self.open)[:-1]:
            if sum(n for _, n in self.open.values()) <= budget:
                break
            if not self.users.get(key):
                self.open.pop(key)[0].close()

    def clear(self) -> None:
        while self.open:
            self.open.pop(next(iter(self.open)))[0].close()
        for path in self.leftovers:
            _unlink_quietly(path)
        self.leftovers = []


_ZIP_SPOOL = _ZipSpool()


def _spool_member(archive: Path, member: str) -> Tuple[Source, int]:
    shown = archive / member
    try:
        zf = zipfile.ZipFile(archive)
    except (OSError, zipfile.BadZipFile) as exc:
        raise TruncatedFileError(archive, f"not a readable zip archive ({exc})") from None
    with zf:
        try:
            info = zf.getinfo(member)
        except KeyError:
            raise RecordingError(archive, f"holds no {member}") from None
        _ZIP_SPOOL.make_room(info.file_size)
        tmpdir = tempfile.gettempdir()
        free = shutil.disk_usage(tmpdir).free
        if info.file_size + SPOOL_RESERVE > free:
            raise RecordingError(shown, f"reading it from the archive spools its {info.file_size / 2**30:.1f} GiB to {tmpdir}, which has "
                                        f"{free / 2**30:.1f} GiB free; point TMPDIR at a larger disk, or extract the archive")
        fd, name = tempfile.mkstemp(prefix="megaevent-zip-", suffix=Path(member).suffix)
        tmp = Path(name)
        remove = functools.partial(_unlink_quietly, tmp)
        atexit.register(remove)
        undo_sigterm = _remove_on_sigterm(tmp)
        try:
            try:
                with os.fdopen(fd, "wb") as out, zf.open(info) as src:
                    shutil.copyfileobj(src, out, 16 << 20)
            except (OSError, zipfile.BadZipFile, EOFError) as exc:
                raise TruncatedFileError(shown, f"cannot be read from the archive ({exc}); the archive is truncated or damaged") from None
            try:
                source = open_source(tmp)
            except RecordingError as exc:
                raise type(exc)(shown, str(exc).split(": ", 1)[-1]) from None
        except BaseException:
            remove()
            atexit.unregister(remove)
            raise
        finally:
            undo_sigterm()
    source.path = shown  # messages name the archive's file, not the spool
    try:
        os.unlink(tmp)
    except OSError:  # an open file cannot be removed here (Windows): the next spool or the exit removes it
        _ZIP_SPOOL.leftovers.append(tmp)
    else:
        atexit.unregister(remove)
    return source, int(info.file_size)


def open_zip_member(archive: Path, member: str, sensor_size: Optional[SensorSize] = None, **options: Any) -> Any:
    """An :class:`~megaevent.io.EventRecording` of one file inside a zip archive, without asking
    anyone to extract it. The member is spooled, in 16 MiB pieces, to a temporary file (in
    ``TMPDIR``; refused when it would leave less than :data:`SPOOL_RESERVE` bytes free there),
    opened, and removed at once: the readers of ``.raw`` (eventcv, the Rust EVT 2.0 index) map or
    index the file when they open it and never reopen the path, so no spool outlives the process,
    however it ends. The members opened last stay open for the next calls, within
    ``MEGAEVENT_ZIP_SPOOL_GB`` (see :class:`_ZipSpool`; by default the last one only, so the disk
    holds one member at a time). Errors name ``archive/member``."""
    from .recording import EventRecording

    st = archive.stat()
    key = (str(archive.resolve()), member, st.st_size, st.st_mtime_ns)
    source = _ZIP_SPOOL.get(key)
    if source is None:
        source, size = _spool_member(archive, member)
        _ZIP_SPOOL.open[key] = (source, size)
    _ZIP_SPOOL.users[key] = _ZIP_SPOOL.users.get(key, 0) + 1

    def release() -> None:
        _ZIP_SPOOL.users[key] -= 1
        _ZIP_SPOOL.trim()

    lent = _Borrowed(source, release)
    try:
        return EventRecording(archive / member, sensor_size, _source=lent, **options)  # type: ignore[arg-type]
    except BaseException:
        lent.close()
        raise
