"""The six dataset streams group their images as ``docs/train.md`` says, each on a tiny generated layout."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("torch")
pytest.importorskip("pytorch_metric_learning")

from megaevent import _core  # noqa: E402
from megaevent.train import PKSampler, StreamConfig, StreamError, open_stream  # noqa: E402
from megaevent.train.datasets import GSV_CITY_OFFSET, eigenplaces_views, gsv_name  # noqa: E402

PIXELS = _core.encode_png(np.full((16, 16, 3), 128, np.uint8), "fast")


def _touch(path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(PIXELS)


def _open(kind: str, root: Path, **kw) -> "object":
    return open_stream(StreamConfig(kind=kind, path=str(root), input="rgb", frame_size=28, **kw), 0, min_images=4)


def test_gsv_cities_place_ids_per_city(tmp_path: Path) -> None:
    for city, places in (("Boston", 3), ("London", 2)):
        rows = []
        for pid in range(places):
            for k in range(4 + pid):
                row = {"place_id": str(pid), "year": "2019", "month": str(k + 1), "northdeg": str(10 * k),
                       "city_id": city, "lat": f"{42.1 + pid:.4f}", "lon": "-71.05", "panoid": f"p{pid}{k}"}
                rows.append(row)
                _touch(tmp_path / "Images" / city / (gsv_name(row) + ".jpg"))
        (tmp_path / "Dataframes").mkdir(exist_ok=True)
        with (tmp_path / "Dataframes" / f"{city}.csv").open("w", newline="") as fh:
            w = csv.DictWriter(fh, fieldnames=list(rows[0]))
            w.writeheader()
            w.writerows(rows + [dict(rows[0], panoid="gone")])  # a row without its image
    s = _open("gsv_cities", tmp_path)
    assert s.place_names == [str(v) for v in [0, 1, 2, GSV_CITY_OFFSET, GSV_CITY_OFFSET + 1]]
    assert [len(p) for p in s.places] == [4, 5, 6, 4, 5] and s.skipped["CSV rows without an image"] == 2
    assert gsv_name(rows[0]) == "London_0000000_2019_01_000_42.1_-71.05_p00"


def _sfxl_name(east: float, north: float, pano: str, heading: float) -> str:
    return f"@{east:.2f}@{north:.2f}@10@S@37.7@-122.4@{pano}@0@{heading:.0f}@0@@@@@@.jpg"


def test_sfxl_frontal_and_lateral_views_and_groups(tmp_path: Path) -> None:
    # cells of 20 m; a class: 6 panoramas along a road running east, 4 headings each (24 images)
    for cell_e, cell_n in ((0, 0), (1, 0), (0, 1), (5, 5)):
        for k in range(6):
            e, n = 550_000 + 20 * cell_e + 2 + 3 * k, 4_180_000 + 20 * cell_n + 10
            for h in (0, 90, 180, 270):
                _touch(tmp_path / _sfxl_name(e, n, f"pano{cell_e}{cell_n}{k}", h))
    _touch(tmp_path / _sfxl_name(550_500, 4_180_500, "lonely", 0))  # a class of one image: dropped
    front, side = _open("sfxl_frontal", tmp_path), _open("sfxl_lateral", tmp_path)
    assert len(front) == len(side) == 4 and front.skipped["classes with < 10 images"] == 1
    assert all(len(p) == 6 for p in front.places)  # one view kept per panorama
    heads = lambda s: {int(s.files[int(f)].split("@")[9]) for p in s.places for f in p}  # noqa: E731
    assert heads(front) <= {90, 270} and heads(side) <= {0, 180}  # along the road / across it
    assert len(front.groups) == 25 and sorted(len(g) for g in front.groups if len(g)) == [1, 1, 2]
    # cells (0,0) and (5,5) share group (0, 0): one epoch draws from one group only
    s = PKSampler(front, 1, 2, 4, seed=0)
    assert len(s.groups) == 1 and set(s.places_at(0).tolist()) == set(s.groups[0].tolist())
    # the focal-point rule itself: a north-south road; frontal views look along it (north), lateral across (west)
    pos = np.array([[0.0, 0.0], [0.0, 5.0]] * 4)
    heading = np.repeat([0.0, 90.0, 180.0, 270.0], 2)
    assert eigenplaces_views(pos, heading, ["a", "b"] * 4, 10.0, False) == [0, 1]
    assert eigenplaces_views(pos, heading, ["a", "b"] * 4, 10.0, True) == [6, 7]


def test_msls_clusters_heading_bins_and_test_cities(tmp_path: Path) -> None:
    for city in ("cph", "sf"):
        for sub in ("database", "query"):
            folder = tmp_path / city / sub
            raw, post = [], []
            for k in range(10):
                key = f"{city}{sub}{k}"
                _touch(folder / "images" / f"{key}.jpg")
                raw.append({"key": key, "ca": str(10 + 90 * (k % 2))})
                post.append({"key": key, "unique_cluster": str(k // 5)})
            for name, rows in (("raw.csv", raw), ("postprocessed.csv", post)):
                with (folder / name).open("w", newline="") as fh:
                    w = csv.DictWriter(fh, fieldnames=list(rows[0]))
                    w.writeheader()
                    w.writerows(rows)
    s = _open("msls", tmp_path, max_images=4)
    # per city: 2 clusters x 2 heading bins, database and query together (6 or 4 images), capped at 4
    assert len(s) == 8 and all(len(p) == 4 for p in s.places)
    assert s.place_names[0] == str(("cph", "0", 0))
    (tmp_path / "miami").mkdir()
    with pytest.raises(StreamError, match="test cities.*miami"):
        _open("msls", tmp_path)


def test_megascenes_reconstructions_and_scannet_runs(tmp_path: Path) -> None:
    for scene, recs in (("Eiffel", 2), ("Louvre", 1)):
        for r in range(recs):
            for k in range(70 if r == 0 else 5):
                _touch(tmp_path / "mega" / scene / str(r) / f"{k:03d}.jpg")
    m = _open("megascenes", tmp_path / "mega", max_images=64)
    assert m.place_names == ["Eiffel/0", "Eiffel/1", "Louvre/0"] and [len(p) for p in m.places] == [64, 5, 70][:2] + [64]
    for k in range(80):
        _touch(tmp_path / "scannet" / "scene0000_00" / "color" / f"{k}.jpg")
    sc = _open("scannet", tmp_path / "scannet")
    assert len(sc) == 3 and [len(p) for p in sc.places] == [32, 32, 8]
    first = sorted(int(Path(sc.files[int(f)]).stem) for f in sc.places[0])
    second = sorted(int(Path(sc.files[int(f)]).stem) for f in sc.places[1])
    assert first == list(range(32)) and second == list(range(36, 68))  # 4 frames skipped between runs
