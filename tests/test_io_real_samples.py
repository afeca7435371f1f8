"""Every real sample of ../shared/data/events reads with the count, sensor size and first event its
README asserts (quoting the owning projects' tests), and with faery's digests where the README
gives them. The EVT 3.0 sample is where decoders disagree on timestamps; see test_evt3_sample_*."""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import pytest

from megaevent.io import SensorSizeError, open_recording, read_events


def digest(column: np.ndarray, dtype: str) -> str:
    """faery's digest: SHA3-224 of the little-endian column in faery's EVENTS_DTYPE field type."""
    return hashlib.sha3_224(np.ascontiguousarray(column.astype(dtype)).tobytes()).hexdigest()


def digests(ev: np.ndarray) -> dict:
    return {"t": digest(ev["t"], "<u8"), "x": digest(ev["x"], "<u2"), "y": digest(ev["y"], "<u2"), "on": digest(ev["p"] > 0, "?")}


# (file, sensor size to pass or None when the header states it, expected size, count, ON count, first (t, x, y, p))
CASES = [
    ("prophesee_evt3/expelliarmus_evt3_sample.raw", (1280, 720), (1280, 720), 219596, 115532, (11718656, 874, 200, 0)),
    ("prophesee_evt3/expelliarmus_evt3_pedestrians_5000.raw", (1280, 720), (1280, 720), 5000, 2894, (5840504, 707, 297, 0)),
    ("prophesee_evt2/sparklers_evt2.raw", (640, 480), (640, 480), 521252, 185861, (913716224, 35, 443, 1)),
    ("prophesee_evt2/expelliarmus_evt2_sample.raw", (640, 480), (640, 480), 539481, 367855, (1317888, 237, 121, 1)),
    ("prophesee_dat/ncars_obj_004397_td.dat", (120, 100), (120, 100), 4407, 1671, (0, 6, 18, 1)),
    ("prophesee_dat/tonic_sample_ncars.dat", (304, 240), (304, 240), 2009, 1350, (0, 25, 8, 0)),
    ("aedat4/aestream_sample_davis346.aedat4", None, (346, 260), 117667, 72363, (1633953690975950, 218, 15, 1)),
    ("aedat4/tonic_sample_dvxplorer.aedat4", None, (320, 240), 111954, 55023, (1605537493718345, 154, 204, 0)),
    ("aedat2/tonic_sample_aedat_header_only.aedat", None, (346, 260), 0, 0, None),
    ("rosbag_event_camera_msgs/event_camera_py_test_events_1.bag", None, (640, 480), 343474, 125183, (7139845, 479, 441, 0)),
]

FAERY = {
    "prophesee_evt2/sparklers_evt2.raw": {
        "t": "9855ba39c1baea316ae623b72466e420df60a7510248391856eb4eaf", "x": "93fc6cff19b483fd48ca53345c6c1cf05123681d7b7272a1717e9303",
        "y": "07cfaef58e5fa71ce9910ed5b88fb7e9fcf71e4a8654cc2c4666f1ae", "on": "d2b5e9c4047f4c431937b24cd46c8b504e055372b0ded1df77f0ffa1"},
    "prophesee_evt2/expelliarmus_evt2_sample.raw": {
        "t": "88cd1934f5fac4a512fa8c5a54785afd9059bb2edffdc0a7d258c96d", "x": "a59ce9d8a440e327400618b09b067e0721ff69301a20df082c7ad8ac",
        "y": "e8caba01c078762fc5a6cc823ef5c91548d80dfd33cc80787e6e8231", "on": "ba98b38db72347c528b25aa16650556c0e7613d4278bcd34db30f818"},
    "prophesee_evt3/expelliarmus_evt3_pedestrians_5000.raw": {
        "t": "7d1b44401e130ec6735fd52146e35355d746869191e167df6d32573b", "x": "7d7f46a98be713c067a59c57e16569113b5fafd4f1b9d9fceb197445",
        "y": "ef897c0b57dabcc965184d3129bf8d9e09c52efb3835ef969dded27f", "on": "fc1401ec29e6cf54350c5df77c5462c1a2b61c3ceb47adaea5e12b3c"},
    "aedat4/aestream_sample_davis346.aedat4": {
        "t": "ebed07d353abc54a127fa9550023ef3ab8bce9da26c57b40c37fad7f", "x": "78e9f0df6914a855ec4c6525bcde4adcd54a07f649919dad215fe831",
        "y": "98908141721839846f1128521308058a1ce08eee89d627c4cce08ca0", "on": "4318f8b9c89bd3b9e8f309013a796616d11e8f01964d65806fc9df59"},
    "aedat4/tonic_sample_dvxplorer.aedat4": {
        "t": "62babba75adb644c1a390a129f185ec7dd8e4b5ddf2445773e17b08b", "x": "d30db8c4094672ff5dff96b2190efe281c83b9a4ed72a6948b3e26b2",
        "y": "9a23d782312d57731e62ef555f6d3ab038500d486214a4decb724596", "on": "52d62ed5ceee1c03257a1ac4af726ddf0150dc726000a0d404ea01a2"},
}

LAST = {  # last events the README gives, (t, x, y, p)
    "prophesee_evt2/sparklers_evt2.raw": (913812095, 12, 471, 0),
    "prophesee_evt2/expelliarmus_evt2_sample.raw": (1367888, 210, 142, 1),
    "prophesee_evt3/expelliarmus_evt3_pedestrians_5000.raw": (5885714, 598, 260, 0),
    "prophesee_dat/ncars_obj_004397_td.dat": (99937, 48, 47, 1),
    "prophesee_dat/tonic_sample_ncars.dat": (99952, 75, 28, 1),
    "aedat4/aestream_sample_davis346.aedat4": (1633953691105949, 137, 56, 0),
    "aedat4/tonic_sample_dvxplorer.aedat4": (1605537494308262, 88, 237, 1),
}


@pytest.mark.parametrize("name, given, size, count, on, first", CASES, ids=[c[0].split("/")[1] for c in CASES])
def test_sample_reads_with_asserted_count_sensor_size_and_first_event(events_dir: Path, name, given, size, count, on, first):
    ev, sensor = read_events(events_dir / name, given)
    assert sensor == size
    assert len(ev) == count
    assert int((ev["p"] > 0).sum()) == on
    assert np.all(np.diff(ev["t"]) >= 0)
    if count:
        assert ev["x"].max() < size[0] and ev["y"].max() < size[1]
        assert tuple(int(v) for v in (ev["t"][0], ev["x"][0], ev["y"][0], ev["p"][0])) == first
    if name in LAST:
        assert tuple(int(v) for v in (ev["t"][-1], ev["x"][-1], ev["y"][-1], ev["p"][-1])) == LAST[name]
    if name in FAERY:
        assert digests(ev) == FAERY[name]


@pytest.mark.parametrize("name", ["prophesee_dat/ncars_obj_004397_td.dat", "prophesee_dat/tonic_sample_ncars.dat"])
def test_file_without_stated_geometry_needs_sensor_size_and_names_no_guess(events_dir: Path, name):
    with pytest.raises(SensorSizeError, match="states no sensor size") as err:
        read_events(events_dir / name)
    assert str(events_dir / name) in str(err.value)


def test_evt3_without_geometry_keeps_given_720_rows_not_the_699_its_events_span(events_dir: Path):
    # The pedestrians cut only fires up to row 698: a size taken from the events would be 1280 x 699.
    rec = open_recording(events_dir / "prophesee_evt3/expelliarmus_evt3_pedestrians_5000.raw", (1280, 720))
    assert rec.sensor_size == (1280, 720) and int(rec.read()["y"].max()) == 698


def test_aedat4_header_size_disagreeing_with_given_size_is_an_error(events_dir: Path):
    with pytest.raises(SensorSizeError, match="states a 346 x 260 sensor"):
        read_events(events_dir / "aedat4/aestream_sample_davis346.aedat4", (640, 480))


def test_evt3_sample_xyp_equal_reference_npy_and_faery_digests(events_dir: Path):
    ev, _ = read_events(events_dir / "prophesee_evt3/expelliarmus_evt3_sample.raw", (1280, 720))
    ref = np.load(events_dir / "prophesee_evt3/expelliarmus_evt3_sample.npy")
    for f in "xyp":
        np.testing.assert_array_equal(ev[f].astype(np.int64), ref[f].astype(np.int64))
    d = digests(ev)
    assert d["x"] == "c88bf5a9cd91ad9dc2782e11659e2bd6cfcd97ae77f4db347ede4d3f"
    assert d["y"] == "2581d0ac206d0b7d9e58a51baf0601c0f7460559b44246fd4aec9b15"
    assert d["on"] == "9966c54546959e2c31e538e9f5c851bfcd059fbf7e913b296775c621"


def test_evt3_sample_timestamps_follow_the_spec_reading_not_expelliarmus(events_dir: Path):
    """The README: expelliarmus (so the .npy) is off by whole TIME_HIGH steps of 4096 µs for
    199,475 events; faery keeps the larger of two TIME_LOWs and ends at 11727467; a plain spec
    reading (eventcv's, and so ours) differs from faery by 1-11 µs on 1,455 events."""
    ev, _ = read_events(events_dir / "prophesee_evt3/expelliarmus_evt3_sample.raw", (1280, 720))
    ref = np.load(events_dir / "prophesee_evt3/expelliarmus_evt3_sample.npy")
    diff = ref["t"].astype(np.int64) - ev["t"]
    assert np.all(diff % 4096 == 0) and int(np.count_nonzero(diff)) == 199475
    assert ev["t"][0] == 11718656 and np.all(np.diff(ev["t"]) >= 0)
    assert 11727467 - 11 <= int(ev["t"][-1]) < 11727467  # faery's last t, less the TIME_LOW it kept
    assert digests(ev)["t"] != "8df1a088a2cf8322b8aee77c2d2eff226e169be7823d1677e58b1327"  # faery's: the known disagreement


def test_pedestrians_npy_differs_from_raw_only_by_expelliarmus_time_high_steps(events_dir: Path):
    ev, _ = read_events(events_dir / "prophesee_evt3/expelliarmus_evt3_pedestrians_5000.raw", (1280, 720))
    ref, _ = read_events(events_dir / "prophesee_evt3/expelliarmus_evt3_pedestrians_5000.npy", (1280, 720))
    diff = ref["t"] - ev["t"]
    assert np.all(diff % 4096 == 0) and int(np.count_nonzero(diff)) == 4954 and int(diff[-1]) == 45056
    assert np.array_equal(ref[["x", "y", "p"]], ev[["x", "y", "p"]])


def test_dat_reference_npy_equals_decoded_dat(events_dir: Path):
    dat, _ = read_events(events_dir / "prophesee_dat/ncars_obj_004397_td.dat", (120, 100))
    npy, _ = read_events(events_dir / "prophesee_dat/ncars_obj_004397_td.npy", (120, 100))
    assert np.array_equal(dat, npy)


def test_event_camera_msgs_bag_matches_its_projects_counters(events_dir: Path):
    """event_camera_py's test: 125,183 ON + 218,291 OFF CD events, first sensor time 7,139,845 µs."""
    with open_recording(events_dir / "rosbag_event_camera_msgs/event_camera_py_test_events_1.bag") as rec:
        assert rec.format == "bag-evt3" and rec.sensor_size == (640, 480)
        ev = rec.read()
        assert int((ev["p"] == 0).sum()) == 218291 and int((ev["p"] == 1).sum()) == 125183
        assert rec.time_range()[0] == 7139845  # type: ignore[index]
        part = rec.read(8_000_000, 8_100_000)  # lazily, by time, through eventcv's index of the spooled payload
        np.testing.assert_array_equal(part, ev[(ev["t"] >= 8_000_000) & (ev["t"] < 8_100_000)])


def test_header_only_aedat2_has_no_events_and_no_windows(events_dir: Path):
    with open_recording(events_dir / "aedat2/tonic_sample_aedat_header_only.aedat") as rec:
        assert rec.time_range() is None and rec.n_events == 0
        assert rec.windows(50_000).shape == (0, 2)
        assert list(rec.iter_windows(50_000)) == []
