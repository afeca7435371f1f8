"""``megaevent frames``: frames on disk equal the rendered windows, with a CSV row per frame."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest

from megaevent import frames
from megaevent.cli import main
from megaevent.io import open_recording
from PIL import Image

HEADER = ["frame", "recording", "t_start", "t_end", "events", "easting", "northing"]


def rows(path: Path) -> list:
    with open(path, newline="") as f:
        return list(csv.reader(f))


def test_png_export_of_a_real_recording_matches_accumulate_frames(tmp_path: Path, events_dir: Path, capsys):
    src = events_dir / "aedat4/tonic_sample_dvxplorer.aedat4"
    assert main(["frames", str(src), str(tmp_path / "out"), "--no-progress"]) == 0
    folder = tmp_path / "out" / src.stem
    table = rows(folder / "frames.csv")
    assert table[0] == HEADER
    with open_recording(src) as rec:
        ev, wins = rec.read(), rec.windows(50_000)
    assert len(table) - 1 == len(wins) == 11
    for k, (s, e) in enumerate(wins):
        sel = ev[(ev["t"] >= s) & (ev["t"] < e)]
        assert table[k + 1][:5] == [str(k), src.name, str(s), str(e), str(len(sel))] and table[k + 1][5:] == ["", ""]
        png = np.asarray(Image.open(folder / f"{k:06d}.png"))
        np.testing.assert_array_equal(png, frames.accumulate(sel, (320, 240)))
    manifest = json.loads((tmp_path / "out" / "manifest.json").read_text())
    assert manifest["representation"] == "accumulate" and manifest["convention"] == "centre" and manifest["sensor_size"] == [320, 240]
    assert "wrote 11 accumulate frames" in capsys.readouterr().err


def test_npz_export_keeps_time_surface_values(tmp_path: Path, events_dir: Path):
    src = events_dir / "prophesee_evt2/expelliarmus_evt2_sample.raw"
    code = main(["frames", str(src), str(tmp_path / "o"), "-r", "timesurface", "-f", "npz", "--window-ms", "10",
                 "--sensor-size", "640", "480", "--no-progress"])
    assert code == 0
    with open_recording(src, (640, 480)) as rec:
        ev, wins = rec.read(), rec.windows(10_000)
    for k, (s, e) in enumerate(wins):
        data = np.load(tmp_path / "o" / src.stem / f"{k:06d}.npz")
        sel = ev[(ev["t"] >= s) & (ev["t"] < e)]
        np.testing.assert_array_equal(data["frame"], frames.render(sel, (640, 480), "timesurface", t_end=int(e)))
        assert int(data["t_start"]) == s and int(data["events"]) == len(sel)


def test_gps_csv_and_clock_offset_fill_positions_and_leave_uncovered_rows_empty(tmp_path: Path, events_dir: Path):
    src = events_dir / "aedat4/tonic_sample_dvxplorer.aedat4"
    t0 = 1605537493718345
    # GPS time = recording time - t0 + 100 s: the track covers the first 0.3 s of the recording
    (tmp_path / "gps.csv").write_text("t,lat,lon\n100.0,-27.47,153.02\n100.3,-27.4703,153.02\n")
    code = main(["frames", str(src), str(tmp_path / "o"), "--gps", str(tmp_path / "gps.csv"), "--clock-offset-s", str(100 - t0 / 1e6),
                 "--no-progress"])
    assert code == 0
    table = rows(tmp_path / "o" / src.stem / "frames.csv")[1:]
    filled = [r for r in table if r[5]]
    assert len(filled) == 6 and all(r[5] == "" for r in table[6:])  # centres at 25 .. 275 ms lie inside 0 .. 300 ms
    n = [float(r[6]) for r in filled]
    assert np.allclose(np.diff(n), np.diff(n)[0], atol=1e-3) and n[1] < n[0]  # moving south at a constant speed


def test_dataset_folder_exports_each_window_set_and_the_pairs(tmp_path: Path):
    from tests.test_datasets import generic_tree

    generic_tree(tmp_path / "ds")
    assert main(["frames", str(tmp_path / "ds"), str(tmp_path / "o"), "-r", "histogram", "-f", "npz", "--no-progress"]) == 0
    manifest = json.loads((tmp_path / "o" / "manifest.json").read_text())
    assert manifest["pairs"] == [{"name": "reference-vs-query", "reference": "reference", "query": "query"}]
    for s in ("reference", "query"):
        table = rows(tmp_path / "o" / s / "frames.csv")[1:]
        assert len(table) == manifest["sets"][s]["frames"] == 19 and all(r[5] and r[6] for r in table)
        assert sorted(p.name for p in (tmp_path / "o" / s).glob("*.npz"))[-1] == "000018.npz"


def test_dataset_folder_with_splits_that_make_no_pair_still_exports_them(tmp_path: Path, capsys):
    from tests.test_datasets import generic_tree

    generic_tree(tmp_path / "ds")
    csv_path = tmp_path / "ds" / "positions.csv"
    csv_path.write_text(csv_path.read_text().replace(",reference", ",day").replace(",query", ",night"))
    assert main(["frames", str(tmp_path / "ds"), str(tmp_path / "o"), "-f", "npz", "--no-progress"]) == 0
    assert "note: no reference/query pair" in capsys.readouterr().err
    manifest = json.loads((tmp_path / "o" / "manifest.json").read_text())
    assert manifest["pairs"] == [] and sorted(manifest["sets"]) == ["day", "night"]


def test_file_without_sensor_size_fails_with_the_reason(tmp_path: Path, events_dir: Path, capsys):
    code = main(["frames", str(events_dir / "prophesee_dat/tonic_sample_ncars.dat"), str(tmp_path / "o"), "--no-progress"])
    err = capsys.readouterr().err
    assert code == 1 and "states no sensor size; pass --sensor-size W H" in err and "sensor_size=" not in err
    assert not (tmp_path / "o").exists()


def test_dataset_with_a_missing_file_fails_naming_it(tmp_path: Path, capsys):
    from tests.test_datasets import generic_tree

    generic_tree(tmp_path / "ds")
    (tmp_path / "ds" / "ref" / "a.npz").unlink()
    assert main(["frames", str(tmp_path / "ds"), str(tmp_path / "o"), "--no-progress"]) == 1
    err = capsys.readouterr().err
    assert "ref/a.npz" in err and "missing" in err


@pytest.mark.parametrize("rep", ["voxel", "histogram"])
def test_png_preview_of_multichannel_frames_puts_channels_side_by_side(tmp_path: Path, events_dir: Path, rep: str):
    src = events_dir / "prophesee_dat/tonic_sample_ncars.dat"
    assert main(["frames", str(src), str(tmp_path / "o"), "-r", rep, "--window-ms", "20", "--sensor-size", "304", "240",
                 "--no-progress"]) == 0
    img = np.asarray(Image.open(tmp_path / "o" / src.stem / "000000.png"))
    channels = 5 if rep == "voxel" else 2
    assert img.shape == (240, 304 * channels) and img.dtype == np.uint8
