"""The six streams of the released recipe and how each groups its images into places (``docs/train.md``).

Each reads the dataset as it is distributed (or its ``megaevent convert`` mirror: names and
folders are kept, only the extension may change, so files are matched by stem):

``gsv_cities``
    ``Dataframes/<City>.csv`` (place_id, year, month, northdeg, city_id, lat, lon, panoid) and
    ``Images/<City>/``; the image of a row is named as GSV-Cities names it; place =
    ``place_id + 10^7 x city index`` (cities in sorted order).
``sfxl_frontal`` / ``sfxl_lateral`` (EigenPlaces)
    ``@utm_east@utm_north@zone@band@lat@lon@pano@tile@heading@...`` names. Class = the
    ``cell_m`` (M = 20 m) UTM cell; group = ``(cell_east mod N, cell_north mod N)``, N = 5, so 25
    groups, one group per epoch. A class needs >= 10 images (``min_images``). Its focal point
    lies ``focal_m`` (10 m) from the class centre along the principal direction of its
    positions (frontal) or across it (lateral); of each panorama (``pano`` field, else its
    position) the view whose heading points nearest the focal point is kept, and a class needs
    >= ``min_views`` (4) kept views.
``msls``
    ``<city>/{database,query}/{raw.csv,postprocessed.csv,images/}``: heading from ``raw.csv``
    (``ca``), cluster from ``postprocessed.csv`` (``unique_cluster``, else the ``cell_m`` cell of
    ``easting, northing``); place = (city, cluster, heading bin of 360 / ``heading_bins``);
    MSLS test cities are refused; at most ``max_images`` (64) a place.
``megascenes``
    class = reconstruction: every folder holding images directly is one (its relative path);
    at most ``max_images`` (64) a class.
``scannet``
    every folder of numbered frames (``scene0000_00/color/0.jpg``, ...) is cut in frame order
    into runs of ``run_length`` (32) frames with ``run_gap`` (4) frames skipped between runs;
    place = run.
"""

from __future__ import annotations

import csv
import math
import os
import re
from pathlib import Path
from typing import Callable, Dict, List, Optional, Tuple

import numpy as np

from .config import StreamConfig
from .streams import Stream, StreamError, _root, group, list_files, utm_of

#: MSLS's test split (its images carry no public ground truth): training on them is refused.
MSLS_TEST_CITIES = ("miami", "athens", "buenosaires", "stockholm", "bengaluru", "kampala")
GSV_CITY_OFFSET = 10_000_000


def _stream(cfg: StreamConfig, index: int, root: Path, files: List[str], keys: List, **kw) -> Stream:
    places, names = group(files, keys)
    s = Stream(cfg.name or cfg.kind, root, list(files), places, "frames", cfg.variant, cfg.frame_size,
               cfg.percentile, names, **kw)
    s.skipped["ungrouped files"] = sum(k is None for k in keys)
    return s


def _by_stem(root: Path, sub: str) -> Dict[str, str]:
    return {Path(f).stem: os.path.join(sub, f) for f in list_files(root / sub)}


# ---------------------------------------------------------------------------- GSV-Cities


def gsv_name(row: Dict[str, str]) -> str:
    """The image stem GSV-Cities gives a CSV row (its ``get_img_name``)."""
    return "_".join([row["city_id"], f"{int(row['place_id']) % 10**5:07d}", f"{int(row['year']):04d}",
                     f"{int(row['month']):02d}", f"{int(row['northdeg']):03d}", str(float(row["lat"])),
                     str(float(row["lon"])), row["panoid"]])


def gsv_cities(cfg: StreamConfig, index: int) -> Stream:
    root = _root(cfg, index)
    frames = Path(cfg.csv) if cfg.csv else root / "Dataframes"
    csvs = sorted(frames.glob("*.csv"))
    if not csvs:
        raise StreamError(f"stream {cfg.name or cfg.kind}: no city CSV in {frames} (GSV-Cities keeps them in Dataframes/)")
    files, keys, missing = [], [], 0
    for ci, path in enumerate(csvs):
        listing = _by_stem(root, os.path.join("Images", path.stem))
        with path.open(newline="") as fh:
            for row in csv.DictReader(fh):
                try:
                    rel = listing.get(gsv_name(row))
                    key = ci * GSV_CITY_OFFSET + int(row["place_id"])
                except (KeyError, ValueError) as exc:
                    raise StreamError(f"stream {cfg.name or cfg.kind}: {path}: bad row {row} ({exc})") from None
                if rel is None:
                    missing += 1
                    continue
                files.append(rel)
                keys.append(key)
    s = _stream(cfg, index, root, files, keys)
    s.skipped["CSV rows without an image"] = missing
    return s


# ---------------------------------------------------------------------------- SF-XL (EigenPlaces)


def _field(name: str, i: int) -> Optional[str]:
    parts = os.path.basename(name).split("@")
    return parts[i] if len(parts) > i and parts[i] != "" else None


def _bearing(de: np.ndarray, dn: np.ndarray) -> np.ndarray:
    """Compass bearing (degrees clockwise from north) of an offset east / north."""
    return np.degrees(np.arctan2(de, dn)) % 360.0


def eigenplaces_views(pos: np.ndarray, heading: np.ndarray, pano: List[str], focal_m: float, lateral: bool) -> List[int]:
    """Indices of the kept views of one class: per panorama, the view heading nearest the focal point."""
    centre = pos.mean(axis=0)
    if len(np.unique(pos, axis=0)) > 1:
        direction = np.linalg.svd(pos - centre, full_matrices=False)[2][0]
        direction = direction * np.sign(direction[np.argmax(np.abs(direction))])  # a sign SVD does not fix
    else:
        direction = np.array([0.0, 1.0])
    if lateral:
        direction = np.array([-direction[1], direction[0]])
    focal = centre + focal_m * direction
    want = _bearing(focal[0] - pos[:, 0], focal[1] - pos[:, 1])
    off = np.abs((heading - want + 180.0) % 360.0 - 180.0)
    best: Dict[str, int] = {}
    for i, p in enumerate(pano):
        if not math.isnan(off[i]) and (p not in best or off[i] < off[best[p]]):
            best[p] = i
    return sorted(best.values())


def sfxl(cfg: StreamConfig, index: int, lateral: bool) -> Stream:
    root = _root(cfg, index)
    files = list_files(root)
    m, n = cfg.cell_m, cfg.groups_n
    classes: Dict[Tuple[int, int], List[int]] = {}
    for i, f in enumerate(files):
        pos = utm_of(f)
        if pos is not None:
            classes.setdefault((int(pos[0] // m), int(pos[1] // m)), []).append(i)
    keep_files: List[str] = []
    keys: List = []
    few_images = few_views = 0
    for cell, members in sorted(classes.items()):
        if len(members) < (cfg.min_images or 10):
            few_images += 1
            continue
        pos = np.array([utm_of(files[i]) for i in members])
        heading = np.array([float(_field(files[i], 9) or "nan") for i in members])
        pano = [_field(files[i], 7) or f"{pos[j][0]:.1f},{pos[j][1]:.1f}" for j, i in enumerate(members)]
        kept = eigenplaces_views(pos, heading, pano, cfg.focal_m, lateral) if not np.isnan(heading).all() else list(range(len(members)))
        if len(kept) < cfg.min_views:
            few_views += 1
            continue
        for j in kept:
            keep_files.append(files[members[j]])
            keys.append(cell)
    s = _stream(cfg, index, root, keep_files, keys)
    cells = sorted(set(keys))  # the places' order (group() sorts by key)
    gid = np.array([(c[0] % n) * n + (c[1] % n) for c in cells], np.int64)
    s.groups = [np.flatnonzero(gid == g) for g in range(n * n)]
    s.skipped.update({"classes with < 10 images": few_images, f"classes with < {cfg.min_views} views": few_views})
    return s


# ---------------------------------------------------------------------------- MSLS


def _rows(path: Path) -> Dict[str, Dict[str, str]]:
    if not path.is_file():
        return {}
    with path.open(newline="") as fh:
        return {row["key"]: row for row in csv.DictReader(fh) if row.get("key")}


def msls(cfg: StreamConfig, index: int) -> Stream:
    root = _root(cfg, index)
    cities = sorted(d.name for d in root.iterdir() if d.is_dir() and not d.name.startswith("."))
    test = sorted(c for c in cities if c.lower() in MSLS_TEST_CITIES)
    if test:
        raise StreamError(f"stream {cfg.name or cfg.kind}: {root} holds MSLS test cities {test}; train on train_val only")
    files, keys = [], []
    width = 360.0 / cfg.heading_bins
    for city in cities:
        for sub in ("database", "query"):
            folder = root / city / sub
            raw, post = _rows(folder / "raw.csv"), _rows(folder / "postprocessed.csv")
            for key, rel in sorted(_by_stem(root, os.path.join(city, sub, "images")).items()):
                r, p = raw.get(key, {}), post.get(key, {})
                try:
                    heading = float(r.get("ca") or p.get("ca"))
                    cluster = p.get("unique_cluster") or p.get("cluster")
                    if not cluster:
                        cluster = f"{int(float(p['easting']) // cfg.cell_m)},{int(float(p['northing']) // cfg.cell_m)}"
                except (TypeError, ValueError, KeyError):
                    keys.append(None)
                    files.append(rel)
                    continue
                files.append(rel)
                keys.append((city, str(cluster), int(heading % 360.0 // width)))
    if not files:
        raise StreamError(f"stream {cfg.name or cfg.kind}: no <city>/{{database,query}}/images/ below {root}")
    return _stream(cfg, index, root, files, keys)


# ---------------------------------------------------------------------------- MegaScenes, ScanNet


def megascenes(cfg: StreamConfig, index: int) -> Stream:
    root = _root(cfg, index)
    files = list_files(root)
    return _stream(cfg, index, root, files, [os.path.dirname(f) or None for f in files])


def _frame_number(name: str) -> Tuple[int, str]:
    digits = re.findall(r"\d+", Path(name).stem)
    return (int(digits[-1]) if digits else -1, name)


def scannet(cfg: StreamConfig, index: int) -> Stream:
    root = _root(cfg, index)
    by_folder: Dict[str, List[str]] = {}
    for f in list_files(root):
        by_folder.setdefault(os.path.dirname(f), []).append(f)
    files, keys = [], []
    period = cfg.run_length + cfg.run_gap
    for folder, members in sorted(by_folder.items()):
        for k, f in enumerate(sorted(members, key=_frame_number)):
            run, pos = divmod(k, period)
            files.append(f)
            keys.append((folder, run) if pos < cfg.run_length else None)
    return _stream(cfg, index, root, files, keys)


BUILDERS: Dict[str, Callable[[StreamConfig, int], Stream]] = {
    "gsv_cities": gsv_cities,
    "sfxl_frontal": lambda cfg, i: sfxl(cfg, i, lateral=False),
    "sfxl_lateral": lambda cfg, i: sfxl(cfg, i, lateral=True),
    "msls": msls,
    "megascenes": megascenes,
    "scannet": scannet,
}

__all__ = ["BUILDERS", "GSV_CITY_OFFSET", "MSLS_TEST_CITIES", "eigenplaces_views", "gsv_cities", "gsv_name", "megascenes",
           "msls", "scannet", "sfxl"]
