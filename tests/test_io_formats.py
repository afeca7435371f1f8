"""Format corners the readers get right where eventcv alone would not: AEDAT 2.0 headers, chips
and sensors, AEDAT 4.0 named .aedat or cut in its data table, RAW payloads that start with '%',
NumPy columns and sensor sizes, malformed header numbers and damaged HDF5 chunks."""

from __future__ import annotations

import shutil
import struct
from pathlib import Path

import h5py
import numpy as np
import pytest

from megaevent.io import RecordingError, SensorSizeError, TruncatedFileError, open_recording, read_events
from megaevent.io.errors import UnsupportedFormatError
from megaevent.io.headers import read_aedat4_header, read_raw_header

DAVIS346 = "eu.seebetter.ini.chips.davis.Davis346red"
END = b"#End Of ASCII Header\r\n"


def aedat2(path: Path, addr, ts, chip: str = DAVIS346, end: bool = True) -> Path:
    """A jAER AEDAT 2.0 file: '#' header lines, then big-endian (address, timestamp) records."""
    head = b"#!AER-DAT2.0\r\n# This is a raw AE data file - do not edit\r\n" + (f"# AEChip: {chip}\r\n".encode() if chip else b"")
    rec = np.zeros(len(addr), [("a", ">u4"), ("t", ">u4")])
    rec["a"], rec["t"] = addr, ts
    path.write_bytes(head + (END if end else b"") + rec.tobytes())
    return path


def dvs(x, y, p):
    """DAVIS polarity-event addresses: y (from the bottom) in bits 22-30, x in 12-21, polarity in 11."""
    return (np.asarray(y, np.uint32) << 22) | (np.asarray(x, np.uint32) << 12) | (np.asarray(p, np.uint32) << 11)


def rows(ev: np.ndarray) -> list:
    return [tuple(int(v) for v in r) for r in zip(ev["x"], ev["y"], ev["t"], ev["p"])]


# AEDAT 2.0 ---------------------------------------------------------------------------------


def test_aedat2_header_ends_at_its_end_line_even_when_an_event_starts_with_hash(tmp_path: Path):
    # The first address byte is 0x23 ('#') and the first timestamp (2560 = 0x00000A00) holds a
    # newline byte: read as one more header line, it would eat that event.
    addr = dvs([1, 2, 3], [141, 5, 6], [0, 1, 0])
    assert (int(addr[0]) >> 24) == ord("#")
    f = aedat2(tmp_path / "hash.aedat", addr, [2560, 2600, 2700])
    ev, size = read_events(f)
    assert size == (346, 260)
    assert rows(ev) == [(1, 259 - 141, 2560, 0), (2, 254, 2600, 1), (3, 253, 2700, 0)]


def test_aedat2_first_of_many_events_starting_with_hash_is_kept(tmp_path: Path):
    rng = np.random.default_rng(0)
    x, y, p = rng.integers(0, 346, 50), rng.integers(0, 260, 50), rng.integers(0, 2, 50)
    y[0] = 141
    ev, _ = read_events(aedat2(tmp_path / "many.aedat", dvs(x, y, p), np.arange(50) * 10))
    assert len(ev) == 50 and rows(ev)[0] == (int(x[0]), 259 - 141, 0, int(p[0]))
    np.testing.assert_array_equal(ev["y"], 259 - y)


def test_aedat2_decodes_as_eventcv_does(tmp_path: Path):
    """Parity with eventcv's AEDAT 2.0 reader where it reads right (no '#' first byte): APS/IMU
    (bit 31) and external (bit 10) records skipped, y flipped, the 32-bit counter unwrapped."""
    import eventcv

    addr = np.concatenate([dvs([1, 2, 3, 4, 5, 345, 0], [4, 5, 6, 7, 8, 0, 259], [1, 0, 1, 1, 0, 0, 1]),
                           [int(dvs(9, 9, 1)) | 1 << 31, int(dvs(9, 9, 1)) | 1 << 10, int(dvs(7, 7, 0)) | 0x1FF]])
    ts = [100, 200, 4294967000, 50, 60, 70, 80, 90, 95, 99]  # wraps once, after 4294967000
    f = aedat2(tmp_path / "mix.aedat", addr, ts)
    ours, _ = read_events(f)
    theirs = eventcv.load(str(f)).numpy().astype(np.int64)
    np.testing.assert_array_equal(np.stack([ours["x"], ours["y"], ours["t"], ours["p"]], 1).astype(np.int64), theirs)
    assert len(ours) == 8 and int(ours["t"][3]) == 50 + (1 << 32)


def test_aedat2_from_a_chip_eventcv_does_not_know_reads_with_the_given_size(tmp_path: Path):
    f = aedat2(tmp_path / "d640.aedat", dvs([1, 639, 3], [0, 5, 479], [1, 0, 1]), [10, 20, 30], chip="eu.seebetter.ini.chips.davis.Davis640")
    with pytest.raises(SensorSizeError, match="Davis640.*pass sensor_size"):
        read_events(f)
    ev, size = read_events(f, (640, 480))
    assert size == (640, 480) and rows(ev) == [(1, 479, 10, 1), (639, 474, 20, 0), (3, 0, 30, 1)]
    g = aedat2(tmp_path / "base.aedat", dvs([7], [8], [1]), [5], chip="eu.seebetter.ini.chips.davis.DavisBaseCamera")
    assert rows(read_events(g, (64, 32))[0]) == [(7, 23, 5, 1)]


def test_aedat2_known_chip_disagreeing_with_the_given_size_is_an_error(tmp_path: Path):
    f = aedat2(tmp_path / "d346.aedat", dvs([1], [1], [1]), [1])
    with pytest.raises(SensorSizeError, match="states a 346 x 260 sensor"):
        read_events(f, (640, 480))


@pytest.mark.parametrize("x, y", [(346, 6), (400, 5), (3, 260), (3, 300)])
def test_aedat2_event_off_the_chips_sensor_raises(tmp_path: Path, x: int, y: int):
    f = aedat2(tmp_path / "off.aedat", dvs([1, 2, x, 3], [4, 5, y, 7], [1, 0, 1, 0]), [1, 2, 3, 4])
    with pytest.raises(SensorSizeError, match=rf"off.aedat: an event at t=3 µs \(x={x}, y={y}.*outside the 346 x 260 sensor"):
        read_events(f)


def test_aedat2_dvs128_is_refused_not_misread_with_a_davis_layout(tmp_path: Path):
    f = aedat2(tmp_path / "dvs128.aedat", [2, 4], [1, 2], chip="ch.unizh.ini.jaer.chip.retina.DVS128")
    with pytest.raises(UnsupportedFormatError, match="DVS128"):
        read_events(f, (128, 128))


def test_aedat2_cut_inside_its_header_is_truncated(tmp_path: Path, events_dir: Path):
    src = events_dir / "aedat2/tonic_sample_aedat_header_only.aedat"  # ends with a whole line: no events, not cut
    (tmp_path / "cut.aedat").write_bytes(src.read_bytes()[:-1])
    with pytest.raises(TruncatedFileError, match="cut.aedat: the file ends inside its AEDAT 2.0 '#' header"):
        read_events(tmp_path / "cut.aedat")
    (tmp_path / "short.aedat").write_bytes(src.read_bytes()[:300])
    with pytest.raises(TruncatedFileError, match="inside its AEDAT 2.0"):
        read_events(tmp_path / "short.aedat", (346, 260))
    assert len(read_events(src)[0]) == 0


# AEDAT 4.0 ---------------------------------------------------------------------------------


def test_aedat4_content_named_aedat_reads_like_the_aedat4_file(tmp_path: Path, events_dir: Path):
    src = events_dir / "aedat4/tonic_sample_dvxplorer.aedat4"
    shutil.copy(src, tmp_path / "dv.aedat")
    want, size = read_events(src)
    with open_recording(tmp_path / "dv.aedat") as rec:
        assert rec.format == "aedat4" and rec.sensor_size == size == (320, 240)
        got = rec.read()
        t = got["t"]
        part = rec.read(int(t[1000]), int(t[50_000]))
        tmp = Path(rec.source._cleanup.args[0])  # type: ignore[attr-defined]  # the folder of the .aedat4 link
        assert (tmp / "dv.aedat4").is_symlink()
    np.testing.assert_array_equal(got, want)
    np.testing.assert_array_equal(part, want[1000:50_000])
    assert not tmp.exists()  # the link is removed on close


@pytest.mark.parametrize("extra", [1, 6, 100, -1])
def test_aedat4_cut_inside_its_data_table_is_truncated(tmp_path: Path, events_dir: Path, extra: int):
    src = events_dir / "aedat4/tonic_sample_dvxplorer.aedat4"
    data = src.read_bytes()
    dtp = read_aedat4_header(src).data_table_position
    keep = len(data) + extra if extra < 0 else dtp + extra
    (tmp_path / "t.aedat4").write_bytes(data[:keep])
    with pytest.raises(TruncatedFileError, match="t.aedat4: the file ends inside its packet data table"):
        read_events(tmp_path / "t.aedat4")


def test_aedat4_without_any_data_table_still_reads_its_whole_packets(tmp_path: Path, events_dir: Path):
    src = events_dir / "aedat4/tonic_sample_dvxplorer.aedat4"
    (tmp_path / "t.aedat4").write_bytes(src.read_bytes()[: read_aedat4_header(src).data_table_position])
    assert len(read_events(tmp_path / "t.aedat4")[0]) == 111954


# RAW and bags whose payload starts with '%' --------------------------------------------------


def test_raw_payload_starting_with_percent_after_end_is_decoded_from_its_first_byte(tmp_path: Path, events_dir: Path):
    src = events_dir / "prophesee_evt3/expelliarmus_evt3_pedestrians_5000.raw"
    data = src.read_bytes()
    n = read_raw_header(src).header_bytes
    (tmp_path / "end.raw").write_bytes(data[:n] + b"% end\n" + data[n:])
    np.testing.assert_array_equal(read_events(tmp_path / "end.raw", (1280, 720))[0], read_events(src, (1280, 720))[0])
    # 0x0025 is an EVT 3.0 EVT_ADDR_Y word (no event), but its first byte is '%': eventcv read it as
    # one more header line; the core's decoder starts at the payload the header parser found.
    (tmp_path / "pct.raw").write_bytes(data[:n] + b"% end\n" + b"\x25\x00" + data[n:])
    np.testing.assert_array_equal(read_events(tmp_path / "pct.raw", (1280, 720))[0], read_events(src, (1280, 720))[0])


def _raw_with_long_header(src: Path, length: int, end: bool) -> bytes:
    """``src``'s payload behind a '%' header of exactly ``length`` bytes whose geometry line comes
    last (so a reader that stops early misses it), closed by '% end' or by the payload itself."""
    data = src.read_bytes()
    n = read_raw_header(src).header_bytes
    tail = b"% geometry 1280x720\n" + (b"% end\n" if end else b"")
    head, line = b"% evt 3.0\n", b"% comment " + b"x" * 60 + b"\n"
    full, rest = divmod(length - len(head) - len(tail), len(line))
    if rest == 1:  # no '%' line is one byte long
        full, rest = full - 1, rest + len(line)
    header = head + line * full + (b"%" + b"c" * (rest - 2) + b"\n" if rest else b"") + tail
    assert len(header) == length and data[n:n + 1] != b"%"
    return header + data[n:]


@pytest.mark.parametrize("length", [(1 << 16) - 1, 1 << 16, (1 << 16) + 1, 300_000, 3_000_000])
@pytest.mark.parametrize("end", [True, False])
def test_raw_header_longer_than_64_kib_is_read_to_its_end(tmp_path: Path, events_dir: Path, length: int, end: bool):
    # The header used to be parsed from its first 64 KiB only: "the file ends inside its '%' header".
    src = events_dir / "prophesee_evt3/expelliarmus_evt3_pedestrians_5000.raw"
    (tmp_path / "long.raw").write_bytes(_raw_with_long_header(src, length, end))
    header = read_raw_header(tmp_path / "long.raw")
    assert header.header_bytes == length and header.geometry == (1280, 720) and ("end" in header.fields) == end
    ev, size = read_events(tmp_path / "long.raw")
    assert size == (1280, 720)
    np.testing.assert_array_equal(ev, read_events(src, (1280, 720))[0])


def test_raw_header_past_the_16_mib_bound_is_an_error_naming_the_file(tmp_path: Path, events_dir: Path):
    from megaevent.io.headers import RAW_HEADER_LIMIT

    src = events_dir / "prophesee_evt3/expelliarmus_evt3_pedestrians_5000.raw"
    assert RAW_HEADER_LIMIT == 16 << 20
    (tmp_path / "huge.raw").write_bytes(_raw_with_long_header(src, RAW_HEADER_LIMIT + 100, end=True))
    with pytest.raises(RecordingError, match=r"huge.raw: its '%' header runs past 16,777,216 bytes"):
        read_events(tmp_path / "huge.raw")
    # A header of exactly the bound still reads; so does a small bound's growth from a small block.
    (tmp_path / "edge.raw").write_bytes(_raw_with_long_header(src, 5000, end=False))
    assert read_raw_header(tmp_path / "edge.raw", head=7, limit=5000).header_bytes == 5000
    with pytest.raises(RecordingError, match="edge.raw: its '%' header runs past 4,999 bytes"):
        read_raw_header(tmp_path / "edge.raw", head=7, limit=4999)


def test_header_only_raw_longer_than_64_kib_has_no_events(tmp_path: Path):
    lines = b"% evt 3.0\n% geometry 640x480\n" + b"% comment " + b"y" * 100 + b"\n"
    (tmp_path / "only.raw").write_bytes(lines + b"% comment\n" * 10_000)
    assert read_raw_header(tmp_path / "only.raw").payload_bytes == 0
    (tmp_path / "cut.raw").write_bytes(lines + b"% comment\n" * 10_000 + b"% unterminated")
    with pytest.raises(TruncatedFileError, match="cut.raw: the file ends inside its '%' header"):
        read_raw_header(tmp_path / "cut.raw")


def test_event_packet_bag_whose_payload_starts_with_percent_decodes_right(tmp_path: Path, events_dir: Path):
    pytest.importorskip("rosbags", reason="rosbags (io extra) is not installed")
    from rosbags.rosbag1 import Reader, Writer
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    src = events_dir / "rosbag_event_camera_msgs/event_camera_py_test_events_1.bag"
    store = get_typestore(Stores.ROS1_NOETIC)
    with Reader(src) as r, Writer(tmp_path / "pct.bag") as w:
        conn = r.connections[0]
        store.register(get_types_from_msg(conn.msgdef.data, conn.msgtype))
        out = w.add_connection(conn.topic, conn.msgtype, typestore=store)
        for k, (c, stamp, raw) in enumerate(r.messages()):
            msg = store.deserialize_ros1(raw, c.msgtype)
            if k == 0:  # lead with an EVT_ADDR_Y word whose first byte is '%'
                msg.events = np.concatenate([np.array([0x25, 0x00], np.uint8), msg.events])
            w.write(out, stamp, store.serialize_ros1(msg, c.msgtype))
    np.testing.assert_array_equal(read_events(tmp_path / "pct.bag")[0], read_events(src)[0])


# NumPy -------------------------------------------------------------------------------------


def test_npz_columns_with_float_timestamps_are_refused_not_truncated(tmp_path: Path):
    np.savez(tmp_path / "tf.npz", x=[1, 2], y=[1, 2], t=np.array([10.7, 20.2]), p=[1, 0])
    with pytest.raises(RecordingError, match="tf.npz: t is floating point"):
        read_events(tmp_path / "tf.npz", (8, 8))


def test_npz_tonic_sensor_size_with_polarities_is_width_height(tmp_path: Path):
    np.savez(tmp_path / "tonic.npz", x=[1, 2], y=[1, 2], t=[10, 20], p=[1, 0], sensor_size=np.array([346, 260, 2]))
    assert read_events(tmp_path / "tonic.npz")[1] == (346, 260)
    assert read_events(tmp_path / "tonic.npz", (346, 260))[1] == (346, 260)
    with pytest.raises(SensorSizeError, match="states a 346 x 260 sensor"):
        read_events(tmp_path / "tonic.npz", (640, 480))
    np.savez(tmp_path / "bad.npz", x=[1], y=[1], t=[10], p=[1], sensor_size=np.array(346))
    with pytest.raises(RecordingError, match="bad.npz: sensor_size holds"):
        read_events(tmp_path / "bad.npz")


# Malformed header numbers, damaged HDF5 chunks -----------------------------------------------


@pytest.mark.parametrize("old, new, bad", [
    (b"% evt 3.0\n", b"% format EVT3;height=720;width=12x0\n", "width=12x0"),
    (b"% evt 3.0\n", b"% evt 3.0\n% geometry 0x0\n", "geometry 0x0"),
    (b"% evt 3.0\n", b"% evt 3.0\n% geometry 1280x\n", "geometry 1280x"),
])
def test_raw_malformed_header_numbers_name_the_file_and_line(tmp_path: Path, events_dir: Path, old: bytes, new: bytes, bad: str):
    data = (events_dir / "prophesee_evt3/expelliarmus_evt3_pedestrians_5000.raw").read_bytes()
    assert old in data
    (tmp_path / "bad.raw").write_bytes(data.replace(old, new, 1))
    with pytest.raises(RecordingError, match=f"bad.raw: the header line .*{bad}"):
        read_events(tmp_path / "bad.raw", (1280, 720))


def test_dat_malformed_width_names_the_file_and_line(tmp_path: Path, events_dir: Path):
    data = (events_dir / "prophesee_dat/tonic_sample_ncars.dat").read_bytes()
    old = b"% Version 2\n"
    assert old in data
    (tmp_path / "badw.dat").write_bytes(data.replace(old, old + b"% Width 30a\n% Height 240\n", 1))
    with pytest.raises(RecordingError, match="badw.dat: the header line .*Width 30a"):
        read_events(tmp_path / "badw.dat", (304, 240))


def test_prophesee_hdf5_with_a_damaged_chunk_names_the_file(tmp_path: Path):
    n = 40_000
    cd = np.zeros(n, np.dtype([("x", "<u2"), ("y", "<u2"), ("p", "<i2"), ("t", "<i8")]))
    cd["t"] = np.arange(n) * 5
    path = tmp_path / "damaged.hdf5"
    with h5py.File(path, "w") as f:
        f.attrs["geometry"] = "640x480"
        ds = f.create_group("CD").create_dataset("events", data=cd, chunks=(4096,), compression="gzip")
        info = ds.id.get_chunk_info(4)  # events 16384..20479
    with open(path, "r+b") as f:
        f.seek(info.byte_offset + 10)
        f.write(b"\xff" * 64)
    with open_recording(path) as rec:
        with pytest.raises(RecordingError, match="damaged.hdf5: reading"):
            rec.read()  # bisection reads single timestamps
        with pytest.raises(RecordingError, match="damaged.hdf5: reading events"):
            rec.source.read_index(0, n)  # type: ignore[attr-defined]
        assert len(rec.source.read_index(0, 4096)) == 4096  # type: ignore[attr-defined]  # intact chunks still read
