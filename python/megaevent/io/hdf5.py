"""HDF5 event files in the Prophesee, NSAVP, DSEC and plain layouts, read with h5py by time range
(binary search on the timestamps on disk)."""

from __future__ import annotations

from pathlib import Path
from typing import Any, Dict, List, Optional, Sequence, Tuple

import numpy as np

from .base import _END, _START, NS_PER_UNIT, Source, checked_unit, structured, to_us
from .errors import MissingCodecError, RecordingError, TruncatedFileError, UnsupportedFormatError
from .headers import SensorSize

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
        except RecordingError:
            self._file.close()
            raise
        except (KeyError, RuntimeError, OSError, UnicodeDecodeError, ValueError) as exc:  # h5py on damaged metadata
            self._file.close()
            raise RecordingError(path, f"h5py cannot read its layout ({type(exc).__name__}: {exc}); the file is damaged") from None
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
            unit = checked_unit(time_unit)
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
        out = to_us(t, self.time_unit)
        return out + self._offset_us if self._offset_us else out

    def _native(self, t_us: int) -> int:
        """Smallest native timestamp whose µs value is ``>= t_us``."""
        t_us -= self._offset_us
        k = NS_PER_UNIT[self.time_unit]
        return t_us * (1_000 // k) if k <= 1_000 else -(-t_us // (k // 1_000))

    def _t_at(self, i: int) -> int:
        try:
            v = self._tds[i]
        except (OSError, KeyError, RuntimeError, ValueError) as exc:  # a damaged chunk: say which file and where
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
            except (OSError, KeyError, RuntimeError, ValueError) as exc:
                raise RecordingError(self.path, f"reading events {i0}..{i1} failed: {exc}") from None
            if self.time_unit == "us" and not self._offset_us:
                return rec
            return structured({"x": rec["x"], "y": rec["y"], "t": self._to_us(rec["t"]), "p": rec["p"]})
        try:
            cols = {k: v[i0:i1] for k, v in self._cols.items()}
        except (OSError, KeyError, RuntimeError, ValueError) as exc:
            raise RecordingError(self.path, f"reading events {i0}..{i1} failed: {exc}") from None
        cols["t"] = self._to_us(cols["t"])
        return structured(cols)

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

