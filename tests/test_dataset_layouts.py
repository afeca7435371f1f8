"""The evaluation datasets in the layouts users download (``shared/docs/datasets.md``): miniature
copies with the real names, headers, attributes and units, exported through ``megaevent frames``.
Expected windows, counts and positions are computed here from the files themselves (pyarrow,
h5py, NumPy, utm), not taken from the adapters."""

from __future__ import annotations

import csv
import datetime as dt
import json
import os
import subprocess
import sys
import tempfile
import zipfile
from pathlib import Path

import h5py
import numpy as np
import pytest
import utm

import megaevent
from megaevent import frames
from megaevent.cli import main
from megaevent.datasets import detect
from megaevent.datasets.brisbane import TRAVERSES, VIDEO_BEGINNING
from megaevent.events import EVENT_DTYPE
from megaevent.gps import geodetic_to_ecef

pa = pytest.importorskip("pyarrow")
pq = pytest.importorskip("pyarrow.parquet")
from tests.test_datasets import springfield_session, write_nmea  # noqa: E402

W, H = 346, 260
LAT0, LON0 = -27.4698, 152.9500
NMEA_START = dt.datetime(2020, 4, 21, 7, 0, 0, tzinfo=dt.timezone.utc)


def rows(path: Path) -> list:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def davis_events(seed: int, t0_us: int, span_us: int, n: int = 6000) -> dict:
    """tonic's DAVIS reading: t int64 µs, x and y int16, p bool, sorted by t."""
    rng = np.random.default_rng(seed)
    return {"t": np.sort(rng.integers(t0_us, t0_us + span_us, n)).astype(np.int64), "x": rng.integers(0, W, n).astype(np.int16),
            "y": rng.integers(0, H, n).astype(np.int16), "p": rng.integers(0, 2, n).astype(bool)}


def expected_windows(t: np.ndarray, window_us: int = 50_000) -> np.ndarray:
    """[t0 + k w, t0 + (k + 1) w) complete windows from the first event (the last event + 1 is the stop)."""
    k = (int(t[-1]) + 1 - int(t[0])) // window_us
    starts = int(t[0]) + window_us * np.arange(k)
    return np.stack([starts, starts + window_us], 1)


def nmea_track(lats) -> tuple:
    """(µs UTC of each 1 Hz fix, northing) of the fixes write_nmea writes from NMEA_START."""
    t = NMEA_START.timestamp() * 1e6 + np.arange(len(lats)) * 1e6
    return t, np.array([utm.from_latlon(la, LON0, 56, "J")[1] for la in lats])


def check_export(out: Path, name: str, ev: dict, gps_time, lats, *, hot=None) -> list:
    """Every frames.csv row of ``name`` against the events and the NMEA: the windows the GPS covers,
    their event counts and their northing; returns the rows."""
    table = rows(out / name / "frames.csv")
    t = ev["t"]
    keep = np.ones(len(t), bool) if hot is None else ~((ev["x"] == hot[0]) & (ev["y"] == hot[1]))
    wins = expected_windows(t)
    gt, north = nmea_track(lats)
    g = gps_time((wins[:, 0] + wins[:, 1]) / 2)
    covered = (g >= gt[0]) & (g <= gt[-1])
    wins, g = wins[covered], g[covered]
    assert len(table) == len(wins) > 10
    for r, (s, e), gk in zip(table, wins, g):
        sel = (t >= s) & (t < e)
        assert (int(r["t_start"]), int(r["t_end"])) == (s, e)
        assert int(r["events"]) == int((sel & keep).sum())  # the frame's events after hot pixels
        assert float(r["northing"]) == pytest.approx(np.interp(gk, gt, north), abs=2e-3)
    return table


# Brisbane-Event-VPR ---------------------------------------------------------------------------

LATS = LAT0 + np.arange(5) * 1e-4


def write_parquet_release(root: Path, traverse: str, seed: int, *, statistics: bool = True) -> dict:
    bag_id, _ = TRAVERSES[traverse]
    vb = int(VIDEO_BEGINNING[traverse] * 1e6)
    ev = davis_events(seed, vb - 500_000, 4_000_000)
    # fastparquet writes a pandas frame of tonic's reading: its index column comes along
    table = pa.table({"t": ev["t"], "x": ev["x"], "y": ev["y"], "p": ev["p"], "index": np.arange(len(ev["t"]))})
    pq.write_table(table, root / f"{bag_id}_no_hot_pixels_nobursts_denoised.parquet", row_group_size=997, write_statistics=statistics)
    write_nmea(root / f"{bag_id}.nmea", NMEA_START, LATS, LON0)
    return ev


def video_clock(traverse: str, extra_s: float = 0.0):
    offset = NMEA_START.timestamp() * 1e6 - VIDEO_BEGINNING[traverse] * 1e6 + extra_s * 1e6
    return lambda t: t + offset


def test_brisbane_huggingface_parquet_release_with_only_two_traverses_exports_them(tmp_path: Path, capsys):
    data = tmp_path / "brisbane-event-vpr"
    data.mkdir()
    evs = {"sunset1": write_parquet_release(data, "sunset1", 1), "daytime": write_parquet_release(data, "daytime", 2, statistics=False)}
    assert detect(data) == "brisbane"
    out = tmp_path / "out"
    assert main(["frames", str(data), str(out), "--dataset", "brisbane", "--sets", "sunset1,daytime", "-f", "npz", "--no-progress"]) == 0, \
        capsys.readouterr().err
    manifest = json.loads((out / "manifest.json").read_text())
    assert sorted(manifest["sets"]) == ["daytime", "sunset1"]
    assert manifest["pairs"] == [{"name": "sunset1-vs-daytime", "reference": "sunset1", "query": "daytime"}]
    for name, ev in evs.items():
        check_export(out, name, ev, video_clock(name), LATS)
        entry = manifest["sets"][name]
        assert entry["clock"] == "video" and entry["video_beginning_s"] == VIDEO_BEGINNING[name]
        assert entry["clock_offset_us"] == pytest.approx(NMEA_START.timestamp() * 1e6 - VIDEO_BEGINNING[name] * 1e6)
        assert entry["events_file"].endswith("_no_hot_pixels_nobursts_denoised.parquet")
    # one frame against the plain NumPy render of the same events, read back with pyarrow
    table = pq.read_table(data / f"{TRAVERSES['sunset1'][0]}_no_hot_pixels_nobursts_denoised.parquet").to_pydict()
    t = np.asarray(table["t"])
    r = rows(out / "sunset1" / "frames.csv")[7]
    sel = (t >= int(r["t_start"])) & (t < int(r["t_end"]))
    ev = np.zeros(int(sel.sum()), EVENT_DTYPE)
    for k in "xytp":
        ev[k] = np.asarray(table[k])[sel]
    got = np.load(out / "sunset1" / f"{int(r['frame']):06d}.npz")["frame"]
    np.testing.assert_array_equal(got, frames.render(ev, (W, H), "accumulate"))
    # by default, the traverses present are the sets: the same two
    assert main(["frames", str(data), str(tmp_path / "o2"), "--no-progress", "--limit", "1"]) == 0
    assert sorted(json.loads((tmp_path / "o2" / "manifest.json").read_text())["sets"]) == ["daytime", "sunset1"]


def test_brisbane_parquet_reads_match_pyarrow_for_any_time_range(tmp_path: Path):
    from megaevent.io import open_recording

    for stats in (True, False):
        folder = tmp_path / str(stats)
        folder.mkdir()
        write_parquet_release(folder, "sunset1", 5, statistics=stats)
        path = next(folder.glob("*.parquet"))
        t = pq.read_table(path, columns=["t"]).column("t").to_numpy()
        rng = np.random.default_rng(0)
        with open_recording(path, (W, H)) as rec:
            assert rec.time_range() == (int(t[0]), int(t[-1])) and rec.format == "parquet"
            for _ in range(20):
                a, b = np.sort(rng.integers(int(t[0]) - 10, int(t[-1]) + 10, 2))
                np.testing.assert_array_equal(rec.read(int(a), int(b))["t"], t[(t >= a) & (t < b)])


def test_brisbane_parquet_windows_decode_each_row_group_once(tmp_path: Path):
    from megaevent.io import open_recording

    ev = write_parquet_release(tmp_path, "sunset1", 7)
    path = next(tmp_path.glob("*.parquet"))
    with open_recording(path, (W, H)) as rec:
        decoded = []
        real = rec.source._read_groups
        rec.source._read_groups = lambda groups, columns: decoded.extend(groups) or real(groups, columns)
        counts = np.concatenate([b.n_events for b in rec.iter_windows(50_000, "accumulate", batch_size=1)])
    wins = expected_windows(ev["t"])
    np.testing.assert_array_equal(counts, [((ev["t"] >= s) & (ev["t"] < e)).sum() for s, e in wins])
    md = pq.ParquetFile(path).metadata
    span = [(md.row_group(g).column(0).statistics.min, md.row_group(g).column(0).statistics.max) for g in range(md.num_row_groups)]
    overlapping = [g for g, (lo, hi) in enumerate(span) if hi >= wins[0, 0] and lo < wins[-1, 1]]
    assert len(wins) > 70 and len(overlapping) > 4
    assert decoded == overlapping  # each row group the windows overlap decoded once, in order


def test_brisbane_parquet_without_the_event_columns_is_named(tmp_path: Path, capsys):
    bag_id, _ = TRAVERSES["sunset1"]
    pq.write_table(pa.table({"ts": np.arange(5), "x": np.arange(5)}), tmp_path / f"{bag_id}_no_hot_pixels_nobursts_denoised.parquet")
    write_nmea(tmp_path / f"{bag_id}.nmea", NMEA_START, LATS, LON0)
    assert main(["frames", str(tmp_path), str(tmp_path / "o"), "--no-progress"]) == 1
    err = capsys.readouterr().err
    assert "_no_hot_pixels_nobursts_denoised.parquet: no column(s) ['y', 't', 'p']" in err and "Traceback" not in err


def write_event_lab(root: Path, traverse: str, seed: int, hot=(7, 9)) -> dict:
    folder = root / "brisbane_event" / traverse
    folder.mkdir(parents=True)
    vb = int(VIDEO_BEGINNING[traverse] * 1e6)
    ev = davis_events(seed, vb - 300_000, 4_000_000)
    ev["x"][::10], ev["y"][::10] = hot
    with h5py.File(folder / f"{traverse}.hdf5", "w") as f:  # the re-release's HDF5: ns timestamps
        g = f.create_group("events")
        g["x"], g["y"], g["t"], g["p"] = ev["x"].astype("u2"), ev["y"].astype("u2"), ev["t"] * 1000, ev["p"].astype("u1")
    (folder / f"{traverse}_hot_pixels.txt").write_text(f"{hot[0]},{hot[1]}\n")
    write_nmea(folder / f"{traverse}_ground_truth.nmea", NMEA_START, LATS, LON0)
    return ev


def test_brisbane_event_lab_layout_exports_sunset2_and_night_without_their_hot_pixels(tmp_path: Path, capsys):
    evs = {"sunset2": write_event_lab(tmp_path, "sunset2", 3), "night": write_event_lab(tmp_path, "night", 4)}
    out = tmp_path / "out"
    assert main(["frames", str(tmp_path), str(out), "--sets", "sunset2,night", "--no-progress"]) == 0, capsys.readouterr().err
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["pairs"] == []  # neither is in the paper's pairs
    for name, ev in evs.items():
        check_export(out, name, ev, video_clock(name), LATS, hot=(7, 9))
        assert manifest["sets"][name]["hot_pixels_file"] == f"{name}_hot_pixels.txt"


def test_brisbane_utc_clock_and_per_traverse_offsets_from_the_cli(tmp_path: Path, capsys):
    # the MegaEvent authors' convention: NMEA = UTC = the event clock, plus a fitted offset
    bag_id, _ = TRAVERSES["morning"]
    t0 = int(NMEA_START.timestamp() * 1e6) - 2_500_000
    ev = davis_events(6, t0, 5_000_000)
    pq.write_table(pa.table(ev), tmp_path / f"{bag_id}_no_hot_pixels_nobursts_denoised.parquet", row_group_size=500)
    write_nmea(tmp_path / f"{bag_id}.nmea", NMEA_START, LATS, LON0)
    out = tmp_path / "out"
    assert main(["frames", str(tmp_path), str(out), "--clock", "utc", "--clock-offsets", "morning=1.5", "--no-progress"]) == 0, \
        capsys.readouterr().err
    check_export(out, "morning", ev, lambda t: t + 1.5e6, LATS)
    entry = json.loads((out / "manifest.json").read_text())["sets"]["morning"]
    assert (entry["clock"], entry["clock_user_offset_s"], entry["clock_offset_us"]) == ("utc", 1.5, 1.5e6)
    assert "video_beginning_s" not in entry


def test_brisbane_offsets_shift_the_video_clock_too(tmp_path: Path, capsys):
    ev = write_parquet_release(tmp_path, "sunrise", 8)
    out = tmp_path / "out"
    assert main(["frames", str(tmp_path), str(out), "--clock-offsets", "sunrise=-0.75", "--no-progress"]) == 0, capsys.readouterr().err
    check_export(out, "sunrise", ev, video_clock("sunrise", -0.75), LATS)
    entry = json.loads((out / "manifest.json").read_text())["sets"]["sunrise"]
    assert entry["clock"] == "video" and entry["clock_user_offset_s"] == -0.75


@pytest.mark.parametrize("extra, message", [
    (["--clock-offsets", "sunsett1=2"], "--clock-offsets: unknown Brisbane traverse(s) ['sunsett1']"),
    (["--clock-offsets", "sunset1:2"], "'sunset1:2' is not NAME=SECONDS"),
    (["--camera", "right"], "--camera applies to the nsavp dataset(s), not brisbane"),
    (["--sets", "dusk"], "--sets: unknown Brisbane traverse(s) ['dusk']"),
])
def test_brisbane_selections_that_do_not_fit_exit_2_with_the_reason(tmp_path: Path, capsys, extra, message):
    write_parquet_release(tmp_path, "sunset1", 1)
    code = main(["frames", str(tmp_path), str(tmp_path / "o"), "--no-progress", *extra])
    err = capsys.readouterr().err
    assert code == 2 and message in err and "Traceback" not in err and not (tmp_path / "o").exists()


def _pooled(data: Path, dataset: str, out: Path, capsys, protocol: str = "pooled") -> tuple:
    code = main(["eval", str(data), "--dataset", dataset, "--protocol", protocol, "--baseline", "thumbnail", str(out), "--no-figures",
                 "--no-progress"])
    return code, capsys.readouterr().err


def test_pooled_protocols_name_every_missing_traverse_and_sequence(tmp_path: Path, capsys):
    pytest.importorskip("faiss")
    b = tmp_path / "b"
    b.mkdir()
    for k, name in enumerate(("sunset1", "daytime", "morning")):
        write_parquet_release(b, name, k)
    code, err = _pooled(b, "brisbane", tmp_path / "ob", capsys)
    assert code == 1 and "the event recording of traverse sunset2, night, sunrise is not there" in err
    assert "the HuggingFace parquet release has no night traverse" in err and "Traceback" not in err
    n = tmp_path / "n"
    nsavp_release(n, ("R0_FA0", "R0_FS0"))
    code, err = _pooled(n, "nsavp", tmp_path / "on", capsys)
    assert code == 1 and "the event recording of sequence R0_FN0, R0_RA0, R0_RN0, R0_RS0 is not there" in err


def test_eval_metrics_record_the_clock_of_each_set(tmp_path: Path, capsys):
    pytest.importorskip("faiss")
    (tmp_path / "b").mkdir()
    for k, name in enumerate(("sunset1", "daytime")):
        write_parquet_release(tmp_path / "b", name, k)
    code, err = _pooled(tmp_path / "b", "brisbane", tmp_path / "o", capsys, "paper")
    assert code == 0, err
    assert "sunset1-vs-morning (missing morning)" in err and "sunset1-vs-sunrise (missing sunrise)" in err
    (pair,) = json.loads((tmp_path / "o" / "metrics.json").read_text())["pairs"].values()
    for side, name in (("reference", "sunset1"), ("query", "daytime")):
        w = pair[side]["windows"]
        assert w["clock"] == "video" and w["video_beginning_s"] == VIDEO_BEGINNING[name]
        assert w["clock_offset_us"] == pytest.approx(NMEA_START.timestamp() * 1e6 - VIDEO_BEGINNING[name] * 1e6)


# NSAVP ----------------------------------------------------------------------------------------

T0_TAI_NS = 1_700_000_000_000_000_000


def nsavp_events(path: Path, seed: int) -> dict:
    rng = np.random.default_rng(seed)
    n = 5000
    ev = {"x": rng.integers(0, 640, n).astype("u2"), "y": rng.integers(0, 480, n).astype("u2"),
          "t": np.sort(rng.integers(T0_TAI_NS, T0_TAI_NS + 2_000_000_000, n)).astype("u8"), "p": rng.integers(0, 2, n).astype("u1")}
    with h5py.File(path, "w") as f:
        g = f.create_group("events")
        g.attrs["height"], g.attrs["width"] = 480, 640
        g["x_coordinates"], g["y_coordinates"], g["timestamps"], g["polarities"] = ev["x"], ev["y"], ev["t"], ev["p"]
        g["timestamps"].attrs["units"] = "ns"
    return ev


def nsavp_poses(path: Path, k: int) -> tuple:
    lat = 42.30 + np.arange(21) * 1e-4 * (1 + k)
    t = T0_TAI_NS + 200_000_000 + np.arange(21) * 80_000_000  # poses cover 0.2 .. 1.8 s
    with h5py.File(path, "w") as f:
        g = f.create_group("pose_base_link")
        g["positions"] = geodetic_to_ecef(lat, np.full(21, -83.70), np.full(21, 250.0))
        g["quaternions"] = np.tile([0.0, 0.0, 0.0, 1.0], (21, 1))
        g["timestamps"] = t.astype("u8")
    return t // 1000, np.array([utm.from_latlon(la, -83.70, 17, "T")[1] for la in lat])


def nsavp_release(root: Path, seqs) -> dict:
    """nsavp_tools' layout: a folder per sequence with both cameras, the poses and the YAML."""
    out = {}
    for k, seq in enumerate(seqs):
        folder = root / seq
        folder.mkdir(parents=True)
        left = nsavp_events(folder / f"{seq}_dvxplorer_left.h5", 2 * k)
        right = nsavp_events(folder / f"{seq}_dvxplorer_right.h5", 2 * k + 1)
        track = nsavp_poses(folder / f"{seq}_applanix.h5", k)
        (folder / f"{seq}_dvxplorer_left_calibration.yaml").write_text("camera_model: pinhole\n")
        out[seq] = (left, right, track)
    return out


def check_nsavp(out: Path, seq: str, ev: dict, track: tuple) -> None:
    t_us = (ev["t"] // 1000).astype(np.int64)
    wins = expected_windows(t_us)
    centre = (wins[:, 0] + wins[:, 1]) / 2
    pt, north = track
    wins, centre = wins[(centre >= pt[0]) & (centre <= pt[-1])], centre[(centre >= pt[0]) & (centre <= pt[-1])]
    table = rows(out / seq / "frames.csv")
    assert len(table) == len(wins) > 10
    for r, (s, e), c in zip(table, wins, centre):
        assert (int(r["t_start"]), int(r["t_end"])) == (s, e)
        assert int(r["events"]) == int(((t_us >= s) & (t_us < e)).sum())
        assert float(r["northing"]) == pytest.approx(np.interp(c, pt, north), abs=2e-3)


def test_nsavp_right_camera_of_any_sequence_exports_with_only_it_needed(tmp_path: Path, capsys):
    seqs = nsavp_release(tmp_path, ("R0_RN0", "R0_FA0"))
    (tmp_path / "R0_FA0" / "R0_FA0_dvxplorer_right.h5").unlink()  # not asked for: not needed
    out = tmp_path / "out"
    assert detect(tmp_path) == "nsavp"
    assert main(["frames", str(tmp_path), str(out), "--sets", "R0_RN0", "--camera", "right", "--no-progress"]) == 0, capsys.readouterr().err
    left, right, track = seqs["R0_RN0"]
    check_nsavp(out, "R0_RN0", right, track)
    entry = json.loads((out / "manifest.json").read_text())["sets"]["R0_RN0"]
    assert entry["camera"] == "right" and entry["events_file"] == "R0_RN0_dvxplorer_right.h5"
    # the left camera by default, every sequence present
    assert main(["frames", str(tmp_path), str(tmp_path / "o2"), "--no-progress"]) == 0
    check_nsavp(tmp_path / "o2", "R0_FA0", seqs["R0_FA0"][0], seqs["R0_FA0"][2])
    assert sorted(json.loads((tmp_path / "o2" / "manifest.json").read_text())["sets"]) == ["R0_FA0", "R0_RN0"]


def test_nsavp_event_lab_layout(tmp_path: Path, capsys):
    folder = tmp_path / "nsavp" / "R0_FS0"
    folder.mkdir(parents=True)
    ev = nsavp_events(folder / "R0_FS0.hdf5", 9)
    track = nsavp_poses(folder / "R0_FS0_ground_truth.h5", 0)
    assert detect(tmp_path) == "nsavp"
    out = tmp_path / "out"
    assert main(["frames", str(tmp_path), str(out), "--no-progress"]) == 0, capsys.readouterr().err
    check_nsavp(out, "R0_FS0", ev, track)
    # Event-LAB ships one camera: the right one is asked of nsavp_tools' files only
    assert main(["frames", str(tmp_path), str(tmp_path / "o2"), "--camera", "right", "--no-progress"]) == 1
    assert "no sequence's right event file" in capsys.readouterr().err


# NYC-Event-VPR --------------------------------------------------------------------------------

NYC_W, NYC_H = 1280, 720


def evk4_raw(path: Path, seed: int, span_us: int = 8_000_000) -> np.ndarray:
    import eventcv

    rng = np.random.default_rng(seed)
    n = 15_000
    t = np.sort(rng.integers(3_000_000, 3_000_000 + span_us, n))
    rows_ = np.stack([rng.integers(0, NYC_W, n), rng.integers(0, NYC_H, n), t, rng.integers(0, 2, n)], 1).astype(np.int64)
    path.parent.mkdir(parents=True, exist_ok=True)
    eventcv.from_numpy(rows_, sensor_size=(NYC_W, NYC_H), time_unit="us").save(str(path))
    return t


def nyc_gps(path: Path, day: str, logging_start: dt.datetime, lon: float, *, cut: bool = False) -> list:
    """1 Hz fixes from 2 s before logging started, after two rows of 0,0 without a fix; returns
    (wall time, lat) of the fixes."""
    lines = ["Longitude,Latitude,HeadMotion,Timestamp"]
    fixes = []
    for k in range(-4, 12):
        w = logging_start + dt.timedelta(seconds=k)
        stamp = w.strftime("%Y-%m-%d_%H-%M-%S_%f")
        if k < -2:
            lines.append(f"0,0,0,{stamp}")
            continue
        lat = 40.75 + (k + 2) * 1e-4
        fixes.append((w, lat))
        lines.append(f"{lon},{lat},12.5,{stamp}")
    if cut:
        lines.append(f"{lon},40.76,12.")  # the logger stopped mid-row
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines) + ("" if cut else "\n"))
    return fixes


def nyc_release(root: Path) -> dict:
    """Two sessions with zipped EVT 3.0 pieces; a third with GPS and images only (as the release's
    sensor_data_2022-12-09_19-40-27)."""
    sessions = {}
    for s, (stamp, lon) in enumerate((("2022-12-06_18-27-21", -73.98), ("2022-12-07_10-02-05", -73.97))):
        folder = root / "NYC-Event-VPR_raw_data" / f"sensor_data_{stamp}"
        start = dt.datetime.strptime(stamp, "%Y-%m-%d_%H-%M-%S") + dt.timedelta(seconds=3)
        fixes = nyc_gps(folder / f"GPS_data_{stamp}.csv", stamp, start, lon, cut=s == 1)
        piece = start.strftime("%Y-%m-%d_%H-%M-%S")
        raw = root / "build" / f"event_{piece}.raw"
        t = evk4_raw(raw, s)
        with zipfile.ZipFile(folder / f"data_{stamp}.zip", "w", zipfile.ZIP_DEFLATED) as z:
            z.write(raw, f"data_{stamp}/event_{piece}.raw")
        sessions[f"sensor_data_{stamp}"] = (start, fixes, t, lon)
    empty = root / "NYC-Event-VPR_raw_data" / "sensor_data_2022-12-09_19-40-27"
    nyc_gps(empty / "GPS_data_2022-12-09_19-40-27.csv", "", dt.datetime(2022, 12, 9, 19, 40, 30), -73.99)
    with zipfile.ZipFile(empty / "img_2022-12-09_19-40-27.zip", "w") as z:
        z.writestr("img_2022-12-09_19-40-27/0001.jpg", b"\xff\xd8\xff\xd9")
    return sessions


def nyc_places(sessions: dict) -> dict:
    """(session, centre µs) -> northing of every fix inside its recording."""
    out = {}
    for name, (start, fixes, t, lon) in sessions.items():
        for w, lat in fixes:
            c = int(t[0]) + int(round((w - start).total_seconds() * 1e6))
            if t[0] <= c < t[-1]:
                out[(name, c)] = utm.from_latlon(lat, lon, 18, "T")[1]
    return out


def exported_places(out: Path) -> dict:
    got = {}
    for s in ("database", "queries"):
        for r in rows(out / s / "frames.csv"):
            got[(r["recording"].split("/")[0], int(r["t_start"]) + 25_000)] = (float(r["northing"]), int(r["events"]), r["recording"])
    return got


def test_nyc_release_zips_read_in_place_session_without_events_and_cut_gps_row_skipped(tmp_path: Path, capsys, monkeypatch):
    sessions = nyc_release(tmp_path / "nyc")
    (tmp_path / "nyc" / "build").rename(tmp_path / "built")  # only the archives stay in the dataset
    spool = tmp_path / "spool"
    spool.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(spool))
    out = tmp_path / "out"
    assert detect(tmp_path / "nyc") == "nyc"
    assert main(["frames", str(tmp_path / "nyc"), str(out), "--dataset", "nyc", "--no-progress"]) == 0
    err = capsys.readouterr().err
    assert "sensor_data_2022-12-09_19-40-27 has no event data" in err and "skipped" in err
    assert "GPS_data_2022-12-07_10-02-05.csv: the last row (line 18" in err and "is cut short; skipped" in err
    assert list(spool.iterdir()) == []  # no spool left behind
    want = nyc_places(sessions)
    got = exported_places(out)
    assert set(got) == set(want) and len(want) == 16
    for key, north in want.items():
        name, c = key
        t = sessions[name][2]
        assert got[key][0] == pytest.approx(north, abs=2e-3)
        assert got[key][1] == int(((t >= c - 25_000) & (t < c + 25_000)).sum())
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["sets"]["database"]["sessions_skipped"] == 1 and manifest["sets"]["database"]["sessions"] == 2
    # a session filter reads only the sessions named
    assert main(["frames", str(tmp_path / "nyc"), str(tmp_path / "o2"), "--sessions", "sensor_data_2022-12-07_10-02-05",
                 "--no-progress"]) == 0
    assert {k[0] for k in exported_places(tmp_path / "o2")} == {"sensor_data_2022-12-07_10-02-05"}
    assert main(["frames", str(tmp_path / "nyc"), str(tmp_path / "o3"), "--sessions", "sensor_data_2023", "--no-progress"]) == 2
    assert "session folder(s) ['sensor_data_2023'] not found" in capsys.readouterr().err


def test_nyc_event_lab_split_layout_gives_the_same_places(tmp_path: Path, capsys):
    sessions = nyc_release(tmp_path / "rel")
    lab = tmp_path / "nyc_event"
    for name in sessions:
        src = tmp_path / "rel" / "NYC-Event-VPR_raw_data" / name
        hub = lab / "hub" / "NYC-Event-VPR_raw_data" / name
        hub.mkdir(parents=True)
        gps = next(src.glob("GPS_data_*.csv"))
        (hub / gps.name).write_bytes(gps.read_bytes())
        with zipfile.ZipFile(next(src.glob("data_*.zip"))) as z:
            for m in z.namelist():
                events = lab / "raw" / name / "events"
                events.mkdir(parents=True)
                (events / m.rsplit("/", 1)[-1]).write_bytes(z.read(m))
    assert detect(lab) == "nyc"
    assert main(["frames", str(lab), str(tmp_path / "out"), "--no-progress"]) == 0, capsys.readouterr().err
    got = exported_places(tmp_path / "out")
    want = nyc_places(sessions)
    assert set(got) == set(want)
    assert all(got[k][0] == pytest.approx(v, abs=2e-3) for k, v in want.items())


# Springfield-Event-VPR ------------------------------------------------------------------------

def test_springfield_event_lab_raw_folder_from_its_parent_with_the_night_sweep(tmp_path: Path, capsys):
    lab = tmp_path / "springfield_event"
    raw = lab / "raw"
    springfield_session(raw / "database" / "front_1", [("events_p0000_-27.60000_153.00000.h5", 1_000_000, 3_020_000, False)], -27.60)
    springfield_session(raw / "queries" / "query_night" / "walk_n", [("events_p0000_-27.60000_153.00000.h5", 1_000_000, 6_000_000, False)],
                        -27.60)
    springfield_session(raw / "queries" / "query_day" / "walk_d", [("events_p0000_-27.60000_153.00000.h5", 1_000_000, 6_000_000, False)],
                        -27.60)
    for gps in raw.rglob("gps_interp.csv"):  # the real header carries alt
        lines = gps.read_text().splitlines()
        gps.write_text("\n".join(["time_laptop_ns,lat,lon,alt,in_gap"] + [",".join(ln.split(",")[:3] + ["12.0"] + ln.split(",")[3:])
                                                                           for ln in lines[1:]]) + "\n")
    (raw / "queries" / "query_slices.csv").write_text("session,sweep,slice_index,psi_deg,x_enu_m,y_enu_m\n"
                                                      "walk_d,day,0,90.0,0.0,0.0\nwalk_n,night,10,90.0,1.0,0.0\nwalk_n,night,20,90.0,2.0,0.0\n")
    (raw / "queries" / "sessions.txt").write_text("walk_d\nwalk_n\n")
    (lab / "manifests").mkdir()
    (lab / "manifests" / "database.json").write_text("{}")
    assert detect(lab) == "springfield"
    out = tmp_path / "out"
    assert main(["frames", str(lab), str(out), "--sweeps", "night", "--sets", "queries", "--no-progress"]) == 0, capsys.readouterr().err
    table = rows(out / "queries" / "frames.csv")
    # slice i = [t0 + 50 ms i, t0 + 50 ms (i + 1)), t0 = the session's first event
    assert [(int(r["t_start"]), int(r["t_end"])) for r in table] == [(1_500_000, 1_550_000), (2_000_000, 2_050_000)]
    assert all(r["recording"].startswith("queries/query_night/walk_n/") for r in table)
    with h5py.File(raw / "queries" / "query_night" / "walk_n" / "events_p0000_-27.60000_153.00000.h5") as f:
        t = f["events"]["t"][...]
    assert [int(r["events"]) for r in table] == [int(((t >= s) & (t < s + 50_000)).sum()) for s in (1_500_000, 2_000_000)]
    assert main(["frames", str(lab), str(tmp_path / "o2"), "--sweeps", "dusk", "--no-progress"]) == 2
    assert "unknown sweep(s) ['dusk']" in capsys.readouterr().err


# Help ----------------------------------------------------------------------------------------

def test_frames_help_names_the_layouts_and_selections_in_a_subprocess(tmp_path: Path):
    env = {**os.environ, "PYTHONPATH": str(Path(megaevent.__file__).resolve().parents[1])}
    res = subprocess.run([sys.executable, "-m", "megaevent", "frames", "--help"], capture_output=True, text=True, env=env, timeout=120)
    assert res.returncode == 0, res.stderr
    text = " ".join(res.stdout.split())
    for needle in ("_no_hot_pixels_nobursts_denoised.parquet", "_ground_truth.nmea", "_dvxplorer_right.h5", "_ground_truth.h5",
                   "data_<date-time>.zip", "raw/<session>/events/", "query_night", "raw/database", "--sessions", "--sweeps",
                   "--camera", "--clock-offsets"):
        assert needle in text, needle


def test_zip_members_are_spooled_once_while_read_and_within_the_budget(tmp_path: Path, monkeypatch):
    from megaevent.io import zipped as sources

    raws = {}
    with zipfile.ZipFile(tmp_path / "data.zip", "w", zipfile.ZIP_DEFLATED) as z:
        for k in range(2):
            raws[k] = evk4_raw(tmp_path / f"event_{k}.raw", k, span_us=1_000_000)
            z.write(tmp_path / f"event_{k}.raw", f"data/event_{k}.raw")
    spool = tmp_path / "spool"
    spool.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(spool))
    calls = []
    real = sources._spool_member
    monkeypatch.setattr(sources, "_spool_member", lambda a, m: calls.append(m) or real(a, m))
    sources._ZIP_SPOOL.clear()
    with sources.open_zip_member(tmp_path / "data.zip", "data/event_0.raw") as a:
        with sources.open_zip_member(tmp_path / "data.zip", "data/event_1.raw") as b:  # a stays readable: it is in use
            np.testing.assert_array_equal(b.read()["t"], raws[1])
        np.testing.assert_array_equal(a.read()["t"], raws[0])
        assert str(a.path) == str(tmp_path / "data.zip" / "data/event_0.raw")
    with sources.open_zip_member(tmp_path / "data.zip", "data/event_1.raw") as b:  # the last one opened: not spooled again
        assert b.time_range() == (int(raws[1][0]), int(raws[1][-1]))
    assert calls == ["data/event_0.raw", "data/event_1.raw"] and list(spool.iterdir()) == []
    with sources.open_zip_member(tmp_path / "data.zip", "data/event_0.raw"):  # by default only the last one is kept
        pass
    assert calls == ["data/event_0.raw", "data/event_1.raw", "data/event_0.raw"] and len(sources._ZIP_SPOOL.open) == 1
    monkeypatch.setenv("MEGAEVENT_ZIP_SPOOL_GB", "1")  # room for both: each is spooled once
    for m in ("data/event_1.raw", "data/event_0.raw", "data/event_1.raw"):
        with sources.open_zip_member(tmp_path / "data.zip", m):
            pass
    assert calls == ["data/event_0.raw", "data/event_1.raw", "data/event_0.raw", "data/event_1.raw"]
    with pytest.raises(megaevent.io.RecordingError, match=r"data\.zip: holds no data/event_9\.raw"):
        sources.open_zip_member(tmp_path / "data.zip", "data/event_9.raw")
    sources._ZIP_SPOOL.clear()


def test_dataset_selections_on_a_single_recording_exit_2(tmp_path: Path, capsys):
    path = tmp_path / "event_0.raw"
    evk4_raw(path, 0, span_us=500_000)
    assert main(["frames", str(path), str(tmp_path / "o"), "--camera", "right", "--clock", "utc", "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "--camera, --clock apply to a dataset folder" in err and not (tmp_path / "o").exists()
