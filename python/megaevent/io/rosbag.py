"""ROS1 bags of events (``dvs_msgs/EventArray``, ``event_camera_msgs/EventPacket``), read with
rosbags message by message, or through a spool of their EVT payloads."""

from __future__ import annotations

import os
import struct
from pathlib import Path
from typing import Any, Optional, Tuple

import numpy as np

from ..events import EVENT_DTYPE
from .base import _END, _START, Source
from .errors import RecordingError, TruncatedFileError, UnsupportedFormatError
from .eventcv_source import EventcvSource
from .spool import spool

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
    (see :mod:`megaevent.io.spool`) and an exception (Ctrl-C) does; where the file cannot be removed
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
        with spool("megaevent-bag-", ".raw") as out:
            self._tmp = out.path
            self._write_spool(out.fd, store, conn)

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

