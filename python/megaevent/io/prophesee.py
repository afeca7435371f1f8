"""Prophesee's files: RAW (EVT 2.0 and 3.0 decoded by the Rust core, :mod:`megaevent.io.evt2` and
:mod:`megaevent.io.evt3`) and DAT (CD events, by eventcv). The header says which encoding and sensor it is."""

from __future__ import annotations

from pathlib import Path

from .base import Source
from .errors import UnsupportedFormatError
from .eventcv_source import EventcvSource
from .evt2 import Evt2Source
from .evt3 import Evt3Source
from .headers import RawHeader, read_dat_header, read_raw_header


def open_raw(path: Path) -> Source:
    header = read_raw_header(path)
    if header.encoding == "evt21":
        raise UnsupportedFormatError(path, "EVT 2.1 is not decoded by eventcv; convert the file to EVT 3.0 with Metavision")
    if header.encoding == "evt2":
        return Evt2Source(path, header)
    if header.encoding == "evt3":
        return Evt3Source(path, header)
    return _eventcv_raw(path, header)


def _eventcv_raw(path: Path, header: RawHeader) -> Source:
    """An encoding the core does not decode, through eventcv."""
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
