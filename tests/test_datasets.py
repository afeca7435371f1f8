"""Dataset adapters on small copies of each dataset's file layout, written here: they find the
files, window the recordings, geo-tag the windows and build the protocol's pairs."""

from __future__ import annotations

import datetime as dt
import json
from functools import reduce
from pathlib import Path

import h5py
import numpy as np
import pytest
import utm

from megaevent import frames
from megaevent.datasets import Brisbane, DatasetFileError, Generic, Nsavp, Nyc, Springfield, detect, open_dataset
from megaevent.datasets.brisbane import TRAVERSES, VIDEO_BEGINNING
from megaevent.events import make_events
from megaevent.gps import geodetic_to_ecef
from megaevent.io import read_events

pytest.importorskip("rosbags", reason="rosbags (io extra) is not installed")
from tests.test_io_rosbag import write_dvs_bag  # noqa: E402


def nmea_line(body: str) -> str:
    return f"${body}*{reduce(lambda a, c: a ^ ord(c), body, 0):02X}"


def dm(v: float, lat: bool) -> str:
    a, d = abs(v), int(abs(v))
    return (f"{d:02d}" if lat else f"{d:03d}") + f"{(a - d) * 60:09.6f}," + (("N" if v >= 0 else "S") if lat else ("E" if v >= 0 else "W"))


def write_nmea(path: Path, start: dt.datetime, lats, lon: float, gga_first: bool = False) -> None:
    """One RMC a second (or, with ``gga_first``, a GGA then an RMC, as many receivers write)."""
    lines = []
    for k, lat in enumerate(lats):
        t = start + dt.timedelta(seconds=k)
        hms, date = t.strftime("%H%M%S.00"), t.strftime("%d%m%y")
        if gga_first:
            lines.append(nmea_line(f"GPGGA,{hms},{dm(lat, True)},{dm(lon, False)},1,08,0.9,10.0,M,0.0,M,,"))
        lines.append(nmea_line(f"GPRMC,{hms},A,{dm(lat, True)},{dm(lon, False)},010.0,000.0,{date},,,A"))
        lines.append(nmea_line("GPGSA,A,3,04,05,,09,12,,,24,,,,,2.5,1.3,2.1"))
    path.write_text("\n".join(lines) + "\n")


LAT0, LON0 = -27.4698, 152.9500
START = dt.datetime(2020, 4, 21, 7, 0, 0, tzinfo=dt.timezone.utc)


def brisbane_tree(root: Path, names=("sunset1", "daytime"), gga_first: bool = False) -> None:
    for name in names:
        bag_id, nmea = TRAVERSES[name]
        vb = VIDEO_BEGINNING[name]
        # events from 1 s before the video's first frame to about 4.5 s after it
        write_dvs_bag(root / f"{bag_id}.bag", messages=30, per_msg=200, seed=len(name), t0_s=int(vb) - 1, step_ns=1_800_000)
        (root / "gps").mkdir(exist_ok=True)
        write_nmea(root / "gps" / nmea, START, LAT0 + np.arange(4) * 1e-4, LON0, gga_first)


def test_brisbane_bags_are_windowed_from_the_video_clock_and_geotagged(tmp_path: Path):
    brisbane_tree(tmp_path)
    ds = Brisbane(tmp_path, ["sunset1", "daytime"])
    assert detect(tmp_path) == "brisbane"
    sets = ds.window_sets()
    s1 = sets["sunset1"]
    vb_us = VIDEO_BEGINNING["sunset1"] * 1e6
    centre = (s1.t_start + s1.t_end) / 2
    # GPS covers 0..3 s after the video began: exactly the windows centred in that span are kept
    assert np.all(centre >= vb_us - 1) and np.all(centre <= vb_us + 3e6 + 1)
    assert len(s1) > 40 and s1.dropped > 0 and np.all(s1.t_end - s1.t_start == 50_000)
    e0, n0, _, _ = utm.from_latlon(LAT0, LON0, 56, "J")
    e3, n3, _, _ = utm.from_latlon(LAT0 + 3e-4, LON0, 56, "J")
    frac = (centre - vb_us) / 3e6
    np.testing.assert_allclose(s1.northing, n0 + frac * (n3 - n0), atol=0.05)
    assert str(s1.zone) == "56J" and sets["daytime"].zone == s1.zone
    (pair,) = ds.pairs()
    assert pair.name == "sunset1-vs-daytime" and pair.reference is s1 and pair.query is sets["daytime"]


def test_brisbane_nmea_with_gga_before_each_rmc_gives_the_same_windows_and_positions(tmp_path: Path):
    # GGA then RMC each second: the leading GGA once dated the GPS clock's zero 1970, which put
    # every window at one position
    (tmp_path / "rmc").mkdir()
    (tmp_path / "gga").mkdir()
    brisbane_tree(tmp_path / "rmc")
    brisbane_tree(tmp_path / "gga", gga_first=True)
    want = Brisbane(tmp_path / "rmc", ["sunset1", "daytime"]).window_sets()
    got = Brisbane(tmp_path / "gga", ["sunset1", "daytime"]).window_sets()
    for name in ("sunset1", "daytime"):
        g, w = got[name], want[name]
        assert g.meta["clock_offset_us"] == w.meta["clock_offset_us"]
        np.testing.assert_array_equal(g.t_start, w.t_start)
        np.testing.assert_allclose(g.northing, w.northing, atol=1e-6)
        assert len(g) == 60 and np.ptp(g.northing) > 30


def test_brisbane_clock_offset_override_moves_the_covered_windows(tmp_path: Path):
    brisbane_tree(tmp_path, ("sunset1",))
    base = Brisbane(tmp_path, ["sunset1"]).window_sets()["sunset1"]
    later = Brisbane(tmp_path, ["sunset1"], clock_offsets_s={"sunset1": VIDEO_BEGINNING["sunset1"] + 1.0}).window_sets()["sunset1"]
    assert later.t_start.min() - base.t_start.min() == pytest.approx(1_000_000, abs=50_000)


def test_brisbane_clock_offset_that_misses_the_gps_entirely_is_an_error(tmp_path: Path):
    from megaevent.gps import GpsCoverageError

    brisbane_tree(tmp_path, ("sunset1",))
    with pytest.raises(GpsCoverageError, match="covers none of the .* windows of 'sunset1'"):
        Brisbane(tmp_path, ["sunset1"], clock_offsets_s={"sunset1": 0.0}).window_sets()


def test_brisbane_hdf5_rerelease_with_ns_timestamps_and_hot_pixel_list(tmp_path: Path):
    bag_id, nmea = TRAVERSES["sunset1"]
    vb = int(VIDEO_BEGINNING["sunset1"] * 1e6)
    rng = np.random.default_rng(0)
    n = 6000
    t = np.sort(rng.integers(vb, vb + 3_000_000, n))
    x, y = rng.integers(0, 346, n), rng.integers(0, 260, n)
    x[::10], y[::10] = 7, 9  # a hot pixel
    with h5py.File(tmp_path / f"{bag_id}.hdf5", "w") as f:
        g = f.create_group("events")
        g["x"], g["y"], g["t"], g["p"] = x.astype("u2"), y.astype("u2"), (t * 1000).astype("i8"), rng.integers(0, 2, n).astype("u1")
    (tmp_path / f"{bag_id}_hot_pixels.txt").write_text("7,9\n")
    write_nmea(tmp_path / nmea, START, LAT0 + np.arange(4) * 1e-4, LON0)
    ws = Brisbane(tmp_path, ["sunset1"]).window_sets()["sunset1"]
    assert ws.recordings[0].options["time_unit"] == "ns"
    hist = np.concatenate([b.frames for b, _ in ws.iter_frames("histogram")])
    assert hist[:, :, 9, 7].sum() == 0 and hist.sum() > 0
    assert len(ws) == 59  # 3 s of events: 59 complete windows (the last event is before vb + 3 s)


def test_brisbane_missing_nmea_names_the_file_and_where_it_was_expected(tmp_path: Path):
    brisbane_tree(tmp_path, ("sunset1",))
    nmea = TRAVERSES["sunset1"][1]
    (tmp_path / "gps" / nmea).rename(tmp_path / "gps" / nmea.replace("concat", "concatt"))
    with pytest.raises(DatasetFileError) as err:
        Brisbane(tmp_path, ["sunset1"]).window_sets()
    msg = str(err.value)
    assert nmea in msg and str(tmp_path) in msg and "NMEA" in msg


def test_brisbane_missing_recording_names_every_accepted_name(tmp_path: Path):
    brisbane_tree(tmp_path, ("sunset1",))
    with pytest.raises(DatasetFileError, match=r"daytime.*dvs_vpr_2020-04-24-15-12-03\.bag or .*\.hdf5"):
        Brisbane(tmp_path, ["sunset1", "daytime"]).window_sets()


# NSAVP ----------------------------------------------------------------------------------------

def nsavp_tree(root: Path, seqs=("R0_FS0", "R0_FA0")) -> None:
    rng = np.random.default_rng(3)
    t0 = 1_700_000_000_000_000  # µs TAI
    for k, seq in enumerate(seqs):
        n = 4000
        with h5py.File(root / f"{seq}_dvxplorer_left.h5", "w") as f:
            g = f.create_group("events")
            g.attrs["width"], g.attrs["height"] = 640, 480
            g["x_coordinates"] = rng.integers(0, 640, n).astype("u2")
            g["y_coordinates"] = rng.integers(0, 480, n).astype("u2")
            g["timestamps"] = (np.sort(rng.integers(t0, t0 + 2_000_000, n)) * 1000).astype("u8")
            g["polarities"] = rng.integers(0, 2, n).astype("u1")
        lat = 42.30 + np.arange(11) * 1e-4 * (1 + k)
        with h5py.File(root / f"{seq}_applanix.h5", "w") as f:
            g = f.create_group("pose_base_link")
            g["positions"] = geodetic_to_ecef(lat, np.full(11, -83.70), np.full(11, 250.0))
            g["timestamps"] = ((t0 + 500_000 + np.arange(11) * 100_000) * 1000).astype("u8")  # poses cover 0.5..1.5 s


def test_nsavp_windows_are_geotagged_from_ecef_poses_in_tai(tmp_path: Path):
    nsavp_tree(tmp_path)
    ds = open_dataset(tmp_path)
    assert isinstance(ds, Nsavp)
    ds.protocol = (("R0_FS0", "R0_FA0"),)
    ref = ds.window_sets()["R0_FS0"]
    t0 = 1_700_000_000_000_000
    centre = (ref.t_start + ref.t_end) / 2
    assert np.all((centre >= t0 + 500_000) & (centre <= t0 + 1_500_000)) and len(ref) >= 19
    _, n0, _, _ = utm.from_latlon(42.30, -83.70)
    _, n1, _, _ = utm.from_latlon(42.30 + 1e-3, -83.70)
    np.testing.assert_allclose(ref.northing, n0 + (centre - t0 - 500_000) / 1e6 * (n1 - n0), atol=0.01)
    assert [p.name for p in ds.pairs()] == ["R0_FS0-vs-R0_FA0"]


def test_nsavp_missing_pose_file_is_named(tmp_path: Path):
    nsavp_tree(tmp_path)
    (tmp_path / "R0_FA0_applanix.h5").unlink()
    with pytest.raises(DatasetFileError, match="R0_FA0_applanix.h5"):
        Nsavp(tmp_path, pairs=[("R0_FS0", "R0_FA0")]).window_sets()


# NYC-Event-VPR --------------------------------------------------------------------------------

def nyc_tree(root: Path, sessions=2) -> None:
    import eventcv

    rng = np.random.default_rng(7)
    for s in range(sessions):
        folder = root / "NYC-Event-VPR_raw_data" / f"sensor_data_2022-12-0{6 + s}_18-27-21"
        folder.mkdir(parents=True)
        n = 20_000
        t = np.sort(rng.integers(5_000_000, 15_000_000, n))
        rows = np.stack([rng.integers(0, 1280, n), rng.integers(0, 720, n), t, rng.integers(0, 2, n)], 1)
        stream = eventcv.from_numpy(rows.astype(np.int64), sensor_size=(1280, 720), time_unit="us")
        stream.save(str(folder / f"data_2022-12-0{6 + s}_18-27-24.raw"))
        lines = ["Longitude,Latitude,HeadMotion,Timestamp"]
        for k in range(20):  # 1 Hz from 18:27:22, two seconds before logging started
            lines.append(f"{-73.98 + s * 0.01},{40.75 + k * 1e-4},0.0,2022-12-0{6 + s} 18:27:{22 + k:02d}.000000")
        lines.append(f"0.0,0.0,0.0,2022-12-0{6 + s} 18:27:29.500000")  # a fix-less row, not a place
        (folder / f"GPS_data_2022-12-0{6 + s}_18-27-22.csv").write_text("\n".join(lines) + "\n")


def test_nyc_places_are_gps_fixes_inside_recordings_split_10_percent_by_seed(tmp_path: Path):
    nyc_tree(tmp_path)
    ds = Nyc(tmp_path, seed=0)
    sets = ds.window_sets()
    db, q = sets["database"], sets["queries"]
    # fixes at 18:27:24 .. 18:27:33 fall inside each 10 s recording: 10 places per session
    assert len(db) + len(q) == 20 and len(q) == 2
    centre = (np.concatenate([db.t_start, q.t_start]) + 25_000)
    assert set(np.round((centre - centre.min()) / 1e6, 3)) <= set(float(k) for k in range(10))
    again = Nyc(tmp_path, seed=0).window_sets()["queries"]
    np.testing.assert_array_equal(again.t_start, q.t_start)
    other = Nyc(tmp_path, seed=1).window_sets()["queries"]
    assert not (np.array_equal(other.t_start, q.t_start) and np.array_equal(other.recording, q.recording))
    # positions are the fixes themselves: the fix k seconds after logging started (18:27:24, the
    # third fix) sits at the first event + k s
    rec = read_events(db.recordings[db.recording[0]].path)[0]
    k = np.round((db.t_start[0] + 25_000 - int(rec["t"][0])) / 1e6)
    _, n_k, _, _ = utm.from_latlon(40.75 + (k + 2) * 1e-4, -73.98 + 0.01 * db.recording[0], 18, "T")
    assert abs(db.northing[0] - n_k) < 0.01
    assert ds.pairs()[0].name == "database-vs-queries"


def test_nyc_session_with_a_damaged_zip_names_it(tmp_path: Path):
    # the archives are read in place now (no "extract them" message); one that is not a zip is named
    folder = tmp_path / "sensor_data_2022-12-06_18-27-21"
    folder.mkdir()
    (folder / "GPS_data_2022-12-06_18-27-22.csv").write_text("Longitude,Latitude,HeadMotion,Timestamp\n")
    (folder / "data_2022-12-06_18-27-24.zip").write_bytes(b"PK")
    with pytest.raises(DatasetFileError, match=r"data_2022-12-06_18-27-24\.zip is not a readable zip archive"):
        Nyc(tmp_path).window_sets()


# Springfield-Event-VPR ------------------------------------------------------------------------

ALPHA, BETA_NS, DELTA_NS = 1.0001, 1_650_000_000_000_000_000, 250_000_000


def springfield_session(folder: Path, parts, lat0: float) -> None:
    rng = np.random.default_rng(len(str(folder)))
    (folder / "derived").mkdir(parents=True)
    log = []
    for i, (name, first, last, discarded) in enumerate(parts):
        n = 3000
        t = np.sort(rng.integers(first, last + 1, n))
        t[0], t[-1] = first, last
        with h5py.File(folder / name, "w") as f:
            g = f.create_group("events")
            g["x"], g["y"] = rng.integers(0, 1280, n).astype("u2"), rng.integers(0, 720, n).astype("u2")
            g["t"], g["p"] = t.astype("i8"), rng.integers(0, 2, n).astype("u1")
            f.attrs["width"], f.attrs["height"] = 1280, 720
        log.append({"type": "open", "idx": i, "file": name})
        log.append({"type": "close", "idx": i, "file": name, "cam_t_first_us": first, "cam_t_last_us": last, "discarded": discarded})
    (folder / "partitions.jsonl").write_text("\n".join(json.dumps(r) for r in log) + "\n")
    (folder / "derived" / "sync.json").write_text(json.dumps({"camera": {"alpha": ALPHA, "beta_prime_ns": BETA_NS}, "anchor": {"delta_ns": DELTA_NS}}))
    laptop = lambda cam_us: ALPHA * 1000 * cam_us + BETA_NS + DELTA_NS  # noqa: E731
    rows = ["time_laptop_ns,lat,lon,in_gap"]
    for k in range(12):  # one fix per 0.5 s of camera time from 0.9 s; the 8th is in a gap
        cam = 900_000 + k * 500_000
        rows.append(f"{int(laptop(cam))},{lat0 + k * 1e-5},153.0,{1 if k == 7 else 0}")
    (folder / "derived" / "gps_interp.csv").write_text("\n".join(rows) + "\n")


def springfield_tree(root: Path) -> None:
    springfield_session(root / "database" / "front_1", [("p0.h5", 1_000_000, 3_020_000, False), ("p1.h5", 3_100_000, 5_000_000, False),
                                                       ("p2.h5", 5_000_001, 5_500_000, True)], -27.60)
    springfield_session(root / "queries" / "query_day" / "walk_a", [("q.h5", 1_000_000, 6_000_000, False)], -27.60)
    (root / "queries" / "query_slices.csv").write_text("sweep,session,slice_index\nday,walk_a,0\nday,walk_a,10\nday,walk_a,70\n"
                                                       "dawn,walk_b,3\n")


def test_springfield_database_counts_windows_as_eventcv_slices_and_drops_uncovered(tmp_path: Path):
    springfield_tree(tmp_path)
    ds = open_dataset(tmp_path, sweeps=("day",))
    assert isinstance(ds, Springfield)
    db = ds.window_sets()["database"]
    # p0: ceil(2.02 s / 50 ms) = 41 windows, p1: ceil(1.9 s / 50 ms) = 38; p2 is discarded.
    starts = np.concatenate([1_000_000 + 50_000 * np.arange(41), 3_100_000 + 50_000 * np.arange(38)])
    centre = starts + 25_000
    gps_cam = 900_000 + np.arange(12) * 500_000  # the camera times of the fixes (the clock maps them exactly)
    inside = (centre >= gps_cam[0]) & (centre <= gps_cam[-1])
    in_gap = (centre > gps_cam[6]) & (centre < gps_cam[8])  # next to the gap sample
    kept = starts[inside & ~in_gap]
    np.testing.assert_array_equal(db.t_start, kept)
    assert db.dropped == len(starts) - len(kept) and len(db.recordings) == 2
    # position: linear between fixes in camera time, through the alpha/beta/delta clock
    i = 5
    c = db.t_start[i] + 25_000
    lat = -27.60 + (c - 900_000) / 500_000 * 1e-5
    _, n_exp, _, _ = utm.from_latlon(lat, 153.0, 56, "J")
    assert abs(db.northing[i] - n_exp) < 0.01


def test_springfield_queries_are_the_listed_slices_of_their_sweeps(tmp_path: Path):
    springfield_tree(tmp_path)
    q = Springfield(tmp_path, sweeps=("day",)).window_sets()["queries"]
    # slice i = [t0 + 50 ms i, t0 + 50 ms (i + 1)) with t0 the session's first event; slice 70 lies past the GPS
    np.testing.assert_array_equal(q.t_start, [1_000_000, 1_500_000])
    assert q.dropped == 1
    with pytest.raises(DatasetFileError, match="walk_b"):
        Springfield(tmp_path).window_sets()  # the dawn session is listed but not there


def test_springfield_missing_partition_file_is_named(tmp_path: Path):
    springfield_tree(tmp_path)
    (tmp_path / "database" / "front_1" / "p1.h5").unlink()
    with pytest.raises(DatasetFileError, match=r"partition p1.h5 of front_1.*front_1/p1.h5"):
        Springfield(tmp_path, sweeps=("day",)).window_sets()


SPRINGFIELD_TEXT_FILES = ("query_slices.csv", "gps_interp.csv", "partitions.jsonl", "sync.json")


@pytest.mark.parametrize("names", [(n,) for n in SPRINGFIELD_TEXT_FILES] + [SPRINGFIELD_TEXT_FILES], ids=lambda n: "+".join(n))
def test_springfield_files_with_a_utf8_byte_order_mark(tmp_path: Path, names):
    # Excel saves CSVs as UTF-8 with a byte-order mark (and CRLF lines): read as plain UTF-8, the
    # first column is named "\ufefftime_laptop_ns" / "\ufeffsweep" and the first JSON line is invalid.
    springfield_tree(tmp_path / "plain")
    springfield_tree(tmp_path / "bom")
    marked = [p for p in (tmp_path / "bom").rglob("*") if p.name in names]
    assert {p.name for p in marked} == set(names)
    for p in marked:
        p.write_bytes(p.read_text().replace("\n", "\r\n").encode("utf-8-sig"))
    want = Springfield(tmp_path / "plain", sweeps=("day",)).window_sets()
    got = Springfield(tmp_path / "bom", sweeps=("day",)).window_sets()
    assert set(got) == set(want) == {"database", "queries"}
    for k in want:
        np.testing.assert_array_equal(got[k].t_start, want[k].t_start)
        np.testing.assert_allclose(got[k].northing, want[k].northing)
        assert got[k].dropped == want[k].dropped


# Generic --------------------------------------------------------------------------------------

def generic_tree(root: Path) -> None:
    rng = np.random.default_rng(11)
    rows = ["recording,t,lat,lon,split"]
    for name, split in (("ref/a.npz", "reference"), ("qry/b.npz", "query")):
        (root / name).parent.mkdir(parents=True, exist_ok=True)
        n = 3000
        t = np.sort(rng.integers(0, 1_000_000, n))
        np.savez(root / name, x=rng.integers(0, 64, n), y=rng.integers(0, 48, n), t=t, p=rng.integers(0, 2, n), sensor_size=[64, 48])
        for k in range(6):
            rows.append(f"{name},{k * 200_000},{51.5 + k * 1e-4},-0.12,{split}")
    (root / "positions.csv").write_text("\n".join(rows) + "\n")


def test_generic_folder_with_positions_csv_gives_reference_and_query_sets(tmp_path: Path):
    generic_tree(tmp_path)
    ds = open_dataset(tmp_path)
    assert isinstance(ds, Generic)
    sets = ds.window_sets()
    assert set(sets) == {"reference", "query"}
    (pair,) = ds.pairs()
    ref = pair.reference
    assert ref.name == "reference" and len(ref) == 19
    ev, size = read_events(tmp_path / "ref/a.npz")
    got = np.concatenate([b.frames for b, _ in ref.iter_frames("accumulate", batch_size=4)])
    t = ev["t"]
    want = np.stack([frames.render(ev[np.searchsorted(t, s):np.searchsorted(t, e)], size, "accumulate")
                     for s, e in zip(ref.t_start, ref.t_end)])
    np.testing.assert_array_equal(got, want)
    _, n0, _, _ = utm.from_latlon(51.5, -0.12)
    assert abs(ref.northing[0] - (n0 + (ref.t_start[0] + 25_000) / 200_000 * (utm.from_latlon(51.5001, -0.12)[1] - n0))) < 0.01


def test_generic_recording_listed_but_missing_is_named(tmp_path: Path):
    generic_tree(tmp_path)
    (tmp_path / "qry/b.npz").rename(tmp_path / "qry/b_.npz")
    with pytest.raises(DatasetFileError, match=r"recording 'qry/b.npz'.*qry/b.npz; found b_.npz there: misnamed\?"):
        Generic(tmp_path).window_sets()


def test_generic_utm_positions_are_interpolated_at_window_centres(tmp_path: Path):
    ev = make_events([1, 2, 3], [0, 0, 0], [0, 10, 20], [1, 0, 1])
    np.savez(tmp_path / "r.npz", x=ev["x"], y=ev["y"], t=ev["t"], p=ev["p"])
    (tmp_path / "positions.csv").write_text("recording,t,easting,northing\nr.npz,0,100,200\nr.npz,20,120,200\n")
    ws = Generic(tmp_path, sensor_size=(4, 1), zone=(30, "U"), window_us=10).window_sets()["all"]
    np.testing.assert_array_equal(ws.t_start, [0, 10])  # stop = last event + 1 = 21: two complete 10 µs windows
    np.testing.assert_allclose(ws.easting, [105.0, 115.0])


def test_unknown_folder_is_not_guessed(tmp_path: Path):
    (tmp_path / "notes.txt").write_text("hello")
    with pytest.raises(DatasetFileError, match="cannot tell which dataset"):
        detect(tmp_path)


def test_generic_non_numeric_coordinates_are_missing_fixes_like_nan(tmp_path: Path):
    generic_tree(tmp_path)
    text = (tmp_path / "positions.csv").read_text()
    row = "ref/a.npz,400000,51.5002,-0.12,reference"
    assert row in text
    (tmp_path / "positions.csv").write_text(text.replace(row, "ref/a.npz,400000,nan,-0.12,reference"))
    want = Generic(tmp_path).window_sets()["reference"]
    for missing in ("NA", "-", "n/a"):
        (tmp_path / "positions.csv").write_text(text.replace(row, f"ref/a.npz,400000,{missing},-0.12,reference"))
        got = Generic(tmp_path).window_sets()["reference"]
        assert len(got) == len(want) == 11 and got.dropped == want.dropped == 8
        np.testing.assert_array_equal(got.t_start, want.t_start)
        np.testing.assert_allclose(got.northing, want.northing)


def test_generic_positions_csv_with_a_utf8_byte_order_mark(tmp_path: Path):
    generic_tree(tmp_path)
    text = (tmp_path / "positions.csv").read_text()
    (tmp_path / "positions.csv").write_bytes(text.replace("\n", "\r\n").encode("utf-8-sig"))
    sets = Generic(tmp_path).window_sets()
    assert {k: len(v) for k, v in sets.items()} == {"reference": 19, "query": 19}


def test_generic_pairs_with_unrecognised_split_names_is_an_error(tmp_path: Path):
    generic_tree(tmp_path)
    text = (tmp_path / "positions.csv").read_text()
    (tmp_path / "positions.csv").write_text(text.replace(",query", ",night"))
    ds = Generic(tmp_path)
    assert set(ds.window_sets()) == {"reference", "night"}
    with pytest.raises(ValueError, match=r"positions\.csv: the split column names \['night', 'reference'\], without a query split.*"
                                         r"\['reference', 'database', 'ref'\].*\['query', 'queries'\]"):
        ds.pairs()
    # recognised names in another case pair up; without a split column there is no pair
    (tmp_path / "positions.csv").write_text(text.replace(",reference", ",Database").replace(",query", ",Queries"))
    (pair,) = Generic(tmp_path).pairs()
    assert pair.name == "Database-vs-Queries"
    (tmp_path / "positions.csv").write_text(text.replace(",split", "").replace(",reference", "").replace(",query", ""))
    assert Generic(tmp_path).pairs() == []


def test_generic_empty_time_cell_is_named_with_its_line(tmp_path: Path):
    generic_tree(tmp_path)
    text = (tmp_path / "positions.csv").read_text()
    (tmp_path / "positions.csv").write_text(text.replace("qry/b.npz,400000,", "qry/b.npz,,"))  # the 3rd b row: line 10
    with pytest.raises(ValueError, match=r"positions\.csv: the time cell of line 10 is empty") as err:
        Generic(tmp_path).window_sets()
    assert "time_unit='datetime'" not in str(err.value)
