"""Hand event fields to the Rust core without copying them.

Each field crosses as ``(uint8 view of its buffer, byte offset, stride, length, type code)``.
Structured arrays (tonic, eventcv, h5py reads) pass their record buffer once for all four
fields; a dict of 1-D arrays passes one buffer per field.
"""

from __future__ import annotations

from typing import Any, Mapping, Optional, Tuple, Union

import numpy as np

ColumnSpec = Tuple[np.ndarray, int, int, int, str]
EventSpec = Tuple[ColumnSpec, ColumnSpec, Optional[ColumnSpec], ColumnSpec]
EventsLike = Union[np.ndarray, Mapping[str, Any]]

_CODES = {np.dtype(t).str[1:]: code for t, code in [
    (np.bool_, "?"), (np.uint8, "B"), (np.int8, "b"), (np.uint16, "H"), (np.int16, "h"),
    (np.uint32, "I"), (np.int32, "i"), (np.uint64, "Q"), (np.int64, "q"),
]}


def _code(field: str, dtype: np.dtype) -> Tuple[np.dtype, str]:
    """Type code of a field; non-native byte order and unsupported kinds get a clear error."""
    if dtype.kind not in "biu":
        raise TypeError(f"event field '{field}' must be integer or bool, got {dtype}")
    if not dtype.isnative:
        raise TypeError(f"event field '{field}' is {dtype} with non-native byte order; use .astype('{dtype.newbyteorder('=')}')")
    return dtype, _CODES[dtype.str[1:]]


def _column(field: str, arr: np.ndarray) -> ColumnSpec:
    """One 1-D field; contiguous arrays (the usual case) are not copied, strided ones are."""
    if arr.ndim != 1:
        raise ValueError(f"event field '{field}' must be 1-D, got shape {arr.shape}")
    if arr.dtype.kind == "f":
        raise TypeError(f"event field '{field}' is {arr.dtype}; events need integer fields (t in microseconds)")
    _, code = _code(field, arr.dtype)
    arr = np.ascontiguousarray(arr)
    return (arr.view(np.uint8).reshape(-1), 0, arr.itemsize, len(arr), code)


def event_spec(events: EventsLike, need_time: bool = False) -> EventSpec:
    """Column specs for ``x, y, t, p`` of a structured array or a mapping of arrays."""
    names = ("x", "y", "t", "p")
    if isinstance(events, np.ma.MaskedArray):
        raise TypeError("events are a masked array, whose mask megaevent would ignore: pass a plain array of the events to keep")
    if isinstance(events, np.ndarray) and events.dtype.names is not None:
        missing = [n for n in names if n not in events.dtype.names and (n != "t" or need_time)]
        if missing:
            raise ValueError(f"events lack field(s) {missing}; structured arrays need fields x, y, t, p (got {events.dtype.names})")
        if events.ndim != 1:
            raise ValueError(f"events must be a 1-D structured array, got shape {events.shape}")
        if not events.flags.c_contiguous:
            events = np.ascontiguousarray(events)
        raw = events.view(np.uint8).reshape(-1) if events.size else np.zeros(0, np.uint8)
        specs = []
        for n in names:
            if n not in events.dtype.names:
                specs.append(None)
                continue
            dtype, offset = events.dtype.fields[n][:2]
            if dtype.kind == "f":
                raise TypeError(f"event field '{n}' is {dtype}; events need integer fields (t in microseconds)")
            _, code = _code(n, dtype)
            specs.append((raw, int(offset), events.itemsize, len(events), code))
        return specs[0], specs[1], specs[2], specs[3]
    if isinstance(events, Mapping):
        missing = [n for n in names if n not in events and (n != "t" or need_time)]
        if missing:
            raise ValueError(f"events lack field(s) {missing}")
        cols = {n: _column(n, np.asarray(events[n])) for n in names if n in events}
        lengths = {n: c[3] for n, c in cols.items()}
        if len(set(lengths.values())) > 1:
            raise ValueError(f"event fields have different lengths: {lengths}")
        return cols["x"], cols["y"], cols.get("t"), cols["p"]
    raise TypeError(f"events must be a structured array with fields x, y, t, p or a mapping of arrays, got {type(events).__name__}")
