"""Which source reads a file: :data:`FORMATS`, and :func:`open_source`, which picks the reader of
a file by its extension. Each format family has its own module:

- :mod:`~megaevent.io.prophesee`: RAW EVT 2.0 (indexed and decoded by the Rust core,
  :mod:`~megaevent.io.evt2`) and EVT 3.0 (eventcv's sparse byte/time index), and DAT;
- :mod:`~megaevent.io.aedat`: AEDAT 4.0 (eventcv) and 2.0 (decoded with NumPy);
- :mod:`~megaevent.io.hdf5`, :mod:`~megaevent.io.parquet`, :mod:`~megaevent.io.rosbag`,
  :mod:`~megaevent.io.arrays` (NumPy files), :mod:`~megaevent.io.text`;
- :mod:`~megaevent.io.zipped`: a recording inside a zip archive, spooled and read in place.

Which formats are lazy (read window by window, memory bounded by the window, not the file):
RAW EVT 2.0 and 3.0, HDF5 (binary search on the timestamps on disk), Parquet (row group by row
group) and ROS1 bags (message by message). AEDAT, DAT, NumPy and text files are read whole when
they are opened. The interface every source has is in :mod:`~megaevent.io.base`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Optional, Tuple

from .aedat import open_aedat, open_aedat4
from .arrays import open_numpy
from .base import Source, checked_unit
from .errors import RecordingError, UnsupportedFormatError
from .hdf5 import Hdf5Source
from .headers import SensorSize
from .parquet import ParquetSource
from .prophesee import open_dat, open_raw
from .rosbag import BagSource
from .text import open_text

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
    if time_unit is not None:
        checked_unit(time_unit)
    if suffix == ".raw":
        return open_raw(path)
    if suffix == ".dat":
        return open_dat(path)
    if suffix == ".aedat4":
        return open_aedat4(path)
    if suffix == ".aedat":
        return open_aedat(path, sensor_size)
    if suffix in (".h5", ".hdf5", ".hdf"):
        return Hdf5Source(path, time_unit=time_unit, layout=hdf5_layout)
    if suffix == ".bag":
        return BagSource(path, topic)
    if suffix == ".parquet":
        return ParquetSource(path, time_unit=time_unit)
    if suffix in (".npy", ".npz"):
        return open_numpy(path)
    if suffix in (".txt", ".csv"):
        return open_text(path, sensor_size, time_unit)
    known = sorted({e for _, exts, _, _ in FORMATS for e in exts})
    raise UnsupportedFormatError(path, f"unknown event file extension {suffix!r}; read are {', '.join(known)}")

