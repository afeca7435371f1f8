"""What the headers of event files state: encoding, sensor geometry, where the payload starts.

Only statements are read here, never guesses: a Prophesee RAW file without a ``% geometry`` line
(or a ``% format ...;width=..;height=..`` line) has no stated size, whatever its events span. Its
``plugin_name`` may still name a camera whose sensor is known (:data:`PLUGIN_GEOMETRY`).
Each reader also checks that the payload is a whole number of records, so a file cut in the
middle of a word, an event or a packet is reported as truncated instead of read short.
"""

from __future__ import annotations

import re
import struct
import xml.etree.ElementTree as ElementTree
from dataclasses import dataclass, field
from pathlib import Path
from typing import BinaryIO, Dict, Optional, Tuple

from .errors import RecordingError, TruncatedFileError, UnsupportedFormatError

SensorSize = Tuple[int, int]

#: Sensor (width, height) of the Prophesee HAL plugins that wrote RAW files before headers stated a
#: geometry, by exact ``plugin_name``: OpenEB's table for such files (``plugins_map`` of its
#: legacy RAW constants, hal_psee_plugins), with which Metavision opens them. A RAW file without a
#: geometry line takes its plugin's size from here (``--sensor-size`` / ``sensor_size`` overrides it).
PLUGIN_GEOMETRY: Dict[str, SensorSize] = {
    "hal_plugin_gen3_fx3": (640, 480), "hal_plugin_gen31_fx3": (640, 480), "hal_plugin_gen31_evk2": (640, 480),
    "hal_plugin_gen31_evk3": (640, 480), "hal_plugin_gen4_fx3": (1280, 720), "hal_plugin_gen4_evk2": (1280, 720),
    "hal_plugin_gen41_evk2": (1280, 720), "hal_plugin_gen41_evk3": (1280, 720),
}


def _header_lines(data: bytes, marker: bytes, end: str = "end") -> Tuple[int, Dict[str, str], bool]:
    """Byte length of the leading lines that start with ``marker`` (up to and including the line
    ``end``, after which even a ``marker`` byte is payload), their ``key value`` pairs, and whether
    the last of them runs to the end of the file without a newline."""
    pos, fields = 0, {}
    unterminated = False
    while pos < len(data) and data[pos:pos + len(marker)] == marker:
        nl = data.find(b"\n", pos)
        if nl < 0:
            line, pos, unterminated = data[pos + len(marker):], len(data), True
        else:
            line, pos = data[pos + len(marker):nl], nl + 1
        text = line.decode("latin-1").strip()
        if text:
            key, _, value = text.partition(" ")
            fields.setdefault(key.rstrip(":").lower(), value.strip())
        if text.lower() == end.lower():
            break
    return pos, fields, unterminated


def _header_size(path: Path, line: str, width: str, height: str) -> SensorSize:
    """A stated ``width``/``height`` pair as positive integers, or an error naming the file and line."""
    try:
        size = int(width), int(height)
    except ValueError:
        raise RecordingError(path, f"the header line {line!r} gives a sensor size that is not two integers") from None
    if min(size) <= 0:
        raise RecordingError(path, f"the header line {line!r} gives an empty {size[0]} x {size[1]} sensor")
    return size


def _geometry(path: Path, marker: str, text: str) -> SensorSize:
    """A ``geometry WxH`` statement; a malformed one is an error, not a file without geometry."""
    line = f"{marker} geometry {text}"
    m = re.fullmatch(r"\s*(\S+?)\s*[xX]\s*(\S+)\s*", text)
    if not m:
        raise RecordingError(path, f"the header line {line!r} is not WIDTHxHEIGHT")
    return _header_size(path, line, m.group(1), m.group(2))


@dataclass(frozen=True)
class RawHeader:
    """Header of a Prophesee ``.raw`` file."""

    encoding: str  # "evt2", "evt3" or "evt21"
    geometry: Optional[SensorSize]
    header_bytes: int
    payload_bytes: int
    fields: Dict[str, str] = field(default_factory=dict)

    @property
    def word_bytes(self) -> int:
        return {"evt2": 4, "evt21": 8, "evt3": 2}[self.encoding]

    def plugin_geometry(self) -> Optional[Tuple[SensorSize, str]]:
        """``(size, why)`` of the sensor the header's ``plugin_name`` implies (:data:`PLUGIN_GEOMETRY`),
        for a header that states no geometry; else None."""
        plugin = self.fields.get("plugin_name", "")
        size = PLUGIN_GEOMETRY.get(plugin) if self.geometry is None else None
        if size is None:
            return None
        return size, (f"the header states no geometry; its plugin {plugin} is a {size[0]} x {size[1]} sensor "
                      "(Prophesee's table of RAW plugins), so that size is used")


#: The longest ``%`` header a RAW file may have; longer is taken for a damaged or non-RAW file.
RAW_HEADER_LIMIT = 16 << 20


def _read_marked_header(path: Path, marker: bytes, head: int, limit: int) -> Tuple[int, Dict[str, str], bool]:
    """Reads the leading bytes of a file in growing blocks (``head``, then doubling) until its
    ``marker`` header has ended (its end line, or a first line without the marker) or the file
    has, and returns ``_header_lines``' result on them. A header longer than ``limit`` bytes is an error."""
    with open(path, "rb") as f:
        head = max(1, head)
        data = f.read(head)
        eof = len(data) < head
        while True:
            n, fields, unterminated = _header_lines(data, marker)
            if n < len(data) or eof:  # a byte past the header was read, or the whole file was
                return n, fields, unterminated
            if len(data) > limit:
                raise RecordingError(path, f"its '{marker.decode()}' header runs past {limit:,} bytes without ending "
                                           "(no '% end' line and no payload byte): it is not a RAW header, or the file is damaged")
            want = min(len(data), limit + 1 - len(data))  # one byte past the limit tells a header of exactly `limit` bytes
            more = f.read(want)
            data += more
            eof = len(more) < want


def read_raw_header(path: Path, head: int = 1 << 16, limit: int = RAW_HEADER_LIMIT) -> RawHeader:
    """Parses the ``%`` header of a Prophesee RAW file and checks the payload length. The header
    is read in growing blocks from ``head`` bytes, so its length is bounded only by ``limit``."""
    n, fields, unterminated = _read_marked_header(path, b"%", head, limit)
    size = path.stat().st_size
    if unterminated:
        raise TruncatedFileError(path, "the file ends inside its '%' header")
    fmt = fields.get("format", "")
    evt = fields.get("evt", "")
    encoding = None
    if evt in ("2.0", "2"):
        encoding = "evt2"
    elif evt in ("3.0", "3"):
        encoding = "evt3"
    elif evt == "2.1":
        encoding = "evt21"
    elif fmt:
        name = fmt.split(";")[0].strip().upper()
        encoding = {"EVT2": "evt2", "EVT3": "evt3", "EVT21": "evt21", "EVT2.1": "evt21"}.get(name)
    if encoding is None:
        raise UnsupportedFormatError(path, f"the RAW header names no known encoding (evt={evt!r}, format={fmt!r}); EVT 2.0, 2.1 and 3.0 are read")
    geometry = _geometry(path, "%", fields["geometry"]) if "geometry" in fields else None
    if geometry is None and fmt:
        opts = dict(kv.split("=", 1) for kv in fmt.split(";")[1:] if "=" in kv)
        if "width" in opts and "height" in opts:
            geometry = _header_size(path, f"% format {fmt}", opts["width"], opts["height"])
    header = RawHeader(encoding, geometry, n, size - n, fields)
    rest = header.payload_bytes % header.word_bytes
    if rest:
        raise TruncatedFileError(path, f"the {encoding.upper()} payload of {header.payload_bytes} bytes ends {rest} byte(s) into a "
                                       f"{header.word_bytes}-byte word: the file is truncated")
    return header


@dataclass(frozen=True)
class DatHeader:
    """Header of a Prophesee ``.dat`` file (CD events, 8 bytes each)."""

    geometry: Optional[SensorSize]
    header_bytes: int  # including the event type and event size bytes
    event_bytes: int
    n_events: int
    fields: Dict[str, str] = field(default_factory=dict)


def read_dat_header(path: Path) -> DatHeader:
    with open(path, "rb") as f:
        data = f.read(1 << 16)
    size = path.stat().st_size
    n, fields, unterminated = _header_lines(data, b"%")
    if n == 0:
        raise UnsupportedFormatError(path, f"not a Prophesee DAT file: it has no '%' header (it starts with {data[:20]!r})")
    if unterminated or len(data) < n + 2:
        raise TruncatedFileError(path, "the file ends inside its DAT header")
    event_bytes = data[n + 1]  # data[n] is the event type (0 = CD)
    if event_bytes == 0:
        raise RecordingError(path, "the DAT header gives an event size of 0 bytes")
    geometry = _geometry(path, "%", fields["geometry"]) if "geometry" in fields else None
    if geometry is None and "width" in fields and "height" in fields:
        geometry = _header_size(path, f"% Width {fields['width']} / % Height {fields['height']}", fields["width"], fields["height"])
    payload = size - n - 2
    if payload % event_bytes:
        raise TruncatedFileError(path, f"the DAT payload of {payload} bytes ends {payload % event_bytes} byte(s) into a "
                                       f"{event_bytes}-byte event: the file is truncated")
    return DatHeader(geometry, n + 2, event_bytes, payload // event_bytes, fields)


@dataclass(frozen=True)
class Aedat4Header:
    geometry: Optional[SensorSize]
    compression: int
    data_table_position: int
    packets: int


def _fb_table(buf: bytes, table: int) -> Tuple[int, Tuple[int, ...]]:
    """A FlatBuffers table's position and its field offsets (0 = absent)."""
    vtable = table - struct.unpack_from("<i", buf, table)[0]
    vlen = struct.unpack_from("<H", buf, vtable)[0]
    return table, tuple(struct.unpack_from("<H", buf, vtable + 4 + 2 * i)[0] for i in range((vlen - 4) // 2))


def read_aedat4_header(path: Path) -> Aedat4Header:
    """Parses the AEDAT 4.0 ``IOHeader`` (a FlatBuffers table: compression, dataTablePosition,
    infoNode) and walks the packet headers, so a file cut inside a packet is caught up front."""
    size = path.stat().st_size
    with open(path, "rb") as f:
        magic = f.read(14)
        if magic != b"#!AER-DAT4.0\r\n":
            if len(magic) < 14 and b"#!AER-DAT4.0\r\n".startswith(magic):
                raise TruncatedFileError(path, "the file ends inside its AEDAT 4.0 magic line")
            raise UnsupportedFormatError(path, f"not an AEDAT 4.0 file (starts with {magic!r})")
        raw = f.read(4)
        if len(raw) < 4:
            raise TruncatedFileError(path, "the file ends inside its AEDAT 4.0 header")
        hsize = struct.unpack("<i", raw)[0]
        if hsize < 0:
            raise RecordingError(path, f"the AEDAT 4.0 header size field is {hsize}: the file is damaged or not AEDAT 4.0")
        buf = f.read(hsize)
        if len(buf) < hsize or hsize < 8:
            raise TruncatedFileError(path, "the file ends inside its AEDAT 4.0 header")
        try:
            table, offs = _fb_table(buf, struct.unpack_from("<I", buf, 0)[0])
            compression = struct.unpack_from("<i", buf, table + offs[0])[0] if len(offs) > 0 and offs[0] else 0
            dtp = struct.unpack_from("<q", buf, table + offs[1])[0] if len(offs) > 1 and offs[1] else -1
            info = ""
            if len(offs) > 2 and offs[2]:
                at = table + offs[2]
                sat = at + struct.unpack_from("<I", buf, at)[0]
                n = struct.unpack_from("<I", buf, sat)[0]
                info = buf[sat + 4:sat + 4 + n].decode("utf-8", "replace")
        except (struct.error, IndexError):
            raise RecordingError(path, "the AEDAT 4.0 header is not a valid FlatBuffers IOHeader") from None
        geometry = _aedat4_geometry(info)
        # Walk the packets: each is (int32 stream id, int32 size, payload).
        pos, end, packets = 18 + hsize, (dtp if dtp >= 0 else size), 0
        if dtp >= 0 and dtp > size:
            raise TruncatedFileError(path, f"the header places the packet table at byte {dtp} but the file has {size} bytes: it is truncated")
        while pos < end:
            f.seek(pos)
            head = f.read(8)
            if len(head) < 8:
                raise TruncatedFileError(path, f"the file ends inside the header of packet {packets} (byte {pos})")
            psize = struct.unpack("<ii", head)[1]
            if psize < 0 or pos + 8 + psize > end:
                raise TruncatedFileError(path, f"packet {packets} at byte {pos} declares {psize} bytes but only {end - pos - 8} remain: "
                                               "the file is truncated")
            pos += 8 + psize
            packets += 1
        if 0 <= dtp < size and not _aedat4_table_whole(f, dtp, size, compression):
            raise TruncatedFileError(path, f"the file ends inside its packet data table (from byte {dtp} of {size}): it is truncated")
    return Aedat4Header(geometry, compression, dtp, packets)


def _aedat4_table_whole(f: BinaryIO, start: int, size: int, compression: int) -> bool:
    """Whether the trailing data table (a size-prefixed FlatBuffer, compressed as the packets are)
    ends within the file. Only its framing is walked (block sizes, end marks), nothing is
    decompressed; a table that does not look like its compression's frame is left to the decoder."""
    def at(pos: int, n: int) -> bytes:
        f.seek(pos)
        return f.read(n)

    if compression == 0:  # uncompressed: uint32 size prefix
        head = at(start, 4)
        return len(head) == 4 and start + 4 + struct.unpack("<I", head)[0] <= size
    if compression in (1, 2):  # LZ4 frame: magic, FLG, BD, [content size], [dict id], HC, blocks, end mark, [checksum]
        head = at(start, 6)
        if len(head) < 6 or head[:4] != b"\x04\x22\x4d\x18":
            return len(head) == 6
        flg = head[4]
        pos = start + 7 + (8 if flg & 0x08 else 0) + (4 if flg & 0x01 else 0)
        while True:
            word = at(pos, 4)
            if len(word) < 4:
                return False
            block = struct.unpack("<I", word)[0] & 0x7FFFFFFF
            pos += 4
            if block == 0:
                return pos + (4 if flg & 0x04 else 0) <= size
            pos += block + (4 if flg & 0x10 else 0)
    if compression in (3, 4):  # Zstandard frame: magic, header, blocks (3-byte headers, last-block bit), [checksum]
        head = at(start, 5)
        if len(head) < 5 or head[:4] != b"\x28\xb5\x2f\xfd":
            return len(head) == 5
        fhd = head[4]
        single = (fhd >> 5) & 1
        pos = start + 5 + (0 if single else 1) + (0, 1, 2, 4)[fhd & 3] + ((1 if single else 0), 2, 4, 8)[fhd >> 6]
        while True:
            word = at(pos, 3)
            if len(word) < 3:
                return False
            h = int.from_bytes(word, "little")
            pos += 3 + (1 if (h >> 1) & 3 == 1 else h >> 3)  # an RLE block stores one byte
            if h & 1:
                return pos + (4 if (fhd >> 2) & 1 else 0) <= size
    return True


def _aedat4_geometry(info: str) -> Optional[SensorSize]:
    """``sizeX``/``sizeY`` of the first polarity-event (``EVTS``) output in the info XML."""
    if not info:
        return None
    try:
        root = ElementTree.fromstring(info)
    except ElementTree.ParseError:
        return None
    for node in root.iter("node"):
        attrs = {a.get("key"): (a.text or "") for a in node.findall("attr")}
        if attrs.get("typeIdentifier") == "EVTS":
            for child in node.findall("node"):
                sub = {a.get("key"): (a.text or "") for a in child.findall("attr")}
                if "sizeX" in sub and "sizeY" in sub:
                    return int(sub["sizeX"]), int(sub["sizeY"])
    return None


@dataclass(frozen=True)
class Aedat2Header:
    version: str
    header_bytes: int
    n_events: int
    chip: Optional[str]


def read_aedat2_header(path: Path) -> Aedat2Header:
    """jAER AEDAT 2.0 header (``#`` lines); the payload is 8-byte (address, timestamp) records.

    The header ends at its ``#End Of ASCII Header`` line: an event after it may start with a
    ``#`` byte. A file without that line ends its header at the first line without a ``#``. A
    header whose last line is whole and runs to the end of the file is a file without events (the
    shared sample is one); one cut inside a line is truncated."""
    with open(path, "rb") as f:
        data = f.read(1 << 20)
    size = path.stat().st_size
    first = data.split(b"\n", 1)[0].strip()
    if not first.startswith(b"#!AER-DAT"):
        raise UnsupportedFormatError(path, f"not an AEDAT file (starts with {first[:20]!r})")
    version = first[len(b"#!AER-DAT"):].decode("latin-1")
    if not version.startswith("2"):
        raise UnsupportedFormatError(path, f"AEDAT {version} files are not read; AEDAT 2.0 and 4.0 are")
    n, fields, unterminated = _header_lines(data, b"#", end="End Of ASCII Header")
    if unterminated and len(data) < size:
        raise RecordingError(path, f"the AEDAT 2.0 header runs past the first {len(data)} bytes read for it")
    if unterminated:
        raise TruncatedFileError(path, "the file ends inside its AEDAT 2.0 '#' header")
    payload = size - n
    if payload % 8:
        raise TruncatedFileError(path, f"the AEDAT 2.0 payload of {payload} bytes ends {payload % 8} byte(s) into an 8-byte event: "
                                       "the file is truncated")
    return Aedat2Header(version, n, payload // 8, fields.get("aechip"))
