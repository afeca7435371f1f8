"""Streams: places of images, and how one image becomes a uint8 accumulate frame.

A :class:`Stream` is a list of files and, per place, the files that show it. Its input is one of

* ``frames``: event frames as ``megaevent convert`` writes them (PNG; JPEG works too);
* ``events``: ``.npz`` event streams (``x, y, t, p, resolution``) rendered on the fly;
* ``rgb``: intensity images (JPEG / PNG) resized to ``frame_size`` (bicubic, as ``convert``
  does) and turned into events by the Rust I2E on the fly, seeded by the draw, so every draw of
  an image gets a fresh micro-saccade: the conversion is itself an augmentation, and no
  converted copy of the dataset is written.

``input: auto`` reads ``manifest.jsonl`` of a ``megaevent convert`` output (PNG or npz), else
takes ``.npz`` files as events, else tests the pixels of a few images: accumulate frames have
``G == B`` wherever ``R == 255`` and ``G == R`` wherever ``B == 255`` (countmask frames: G is
0 or 255, black where 0), which photographs never satisfy.

The generic stream (``kind: generic``) groups files by ``layout``: ``folders`` (a folder per
place, the subfolder's name is the place), ``csv`` (a CSV with ``image`` and ``place`` columns,
paths relative to the CSV), or ``utm`` (VPR-style ``@utm_east@utm_north@...`` names binned into
``cell_m`` UTM cells). ``auto`` picks ``csv`` for a ``.csv`` path or a ``places.csv`` in the
folder, ``folders`` when the images sit in subfolders, else ``utm``. The six dataset streams of
the released recipe are in :mod:`megaevent.train.datasets`.
"""

from __future__ import annotations

import csv
import functools
import json
import logging
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Dict, List, Optional, Sequence, Tuple

import numpy as np

from .. import _core, frames, i2e
from .._numbers import seeds
from ..convert import IMAGE_SUFFIXES
from .config import ConfigError, StreamConfig
from .._checks import PERCENTILE

log = logging.getLogger("megaevent.train")

FILE_SUFFIXES = IMAGE_SUFFIXES + (".npz",)
CSV_NAME = "places.csv"
MANIFEST_NAME = "manifest.jsonl"
_IMAGE_COLUMNS = ("image", "path", "file", "filename")
_PLACE_COLUMNS = ("place", "place_id", "label", "class")


class StreamError(ValueError):
    """A stream that cannot be read or grouped; the message names the stream and its folder."""


class LoadError(Exception):
    """One image that could not be read (the sampler replaces it by another of its place)."""


@dataclass
class Stream:
    """Files grouped into places. ``groups`` (SF-XL) lists, per group, the places it holds; a
    sampler then draws one group per epoch. ``skipped`` counts what the grouping left out."""

    name: str
    root: Path
    files: List[str]
    places: List[np.ndarray]
    input: str
    variant: str = "saccade"
    frame_size: int = 224
    percentile: float = PERCENTILE
    place_names: List[str] = field(default_factory=list)
    groups: Optional[List[np.ndarray]] = None
    skipped: Dict[str, int] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.places)

    def describe(self) -> str:
        n = sum(len(p) for p in self.places)
        extra = f", {len(self.groups)} groups" if self.groups is not None else ""
        skipped = "".join(f", {v} {k}" for k, v in self.skipped.items() if v)
        return f"{self.name}: {len(self)} places, {n} images ({self.input}{extra}{skipped}) from {self.root}"

    def path(self, index: int) -> Path:
        return self.root / self.files[index]

    # ------------------------------------------------------------------ loading

    def read(self, index: int) -> np.ndarray:
        """The decoded file: an RGB image (``frames`` / ``rgb``) or an accumulate frame (``events``)."""
        path = self.path(index)
        try:
            if self.input == "events":
                return _render_npz(path, self.percentile)
            img = _core.decode_image(path.read_bytes())
        except (OSError, ValueError, KeyError) as exc:
            raise LoadError(f"{path}: {getattr(exc, 'strerror', None) or exc}") from None
        if self.input == "rgb" and img.shape[:2] != (self.frame_size, self.frame_size):
            img = _core.resize_image(img, self.frame_size, self.frame_size, "bicubic")
        return img

    def to_frames(self, decoded: Sequence[np.ndarray], first_sample: int, seed: int) -> List[np.ndarray]:
        """Frames of images read by :meth:`read` for consecutive draws ``first_sample + i``."""
        if self.input != "rgb" or not decoded:
            return list(decoded)
        batch = np.stack(decoded)
        return list(i2e.to_frames(batch, "accumulate", self.variant, seed=seed, first_index=first_sample))

    def rgb_frames(self, indices: Sequence[int], samples: Sequence[int], seed: int) -> Tuple[np.ndarray, List[Optional[str]]]:
        """``rgb`` input: the frames of files ``indices`` for draws ``samples``, ``(N, S, S, 3)``
        uint8, in one Rust call parallel over the images (read, decode, bicubic resize to
        ``frame_size``, I2E, accumulate: what :meth:`read` then :meth:`to_frames` give, without
        the GIL); per file None, or why it could not be read (its frame is then zeros)."""
        samples = [int(v) for v in samples]
        seed, _ = seeds(seed, min(samples, default=0), max(samples, default=0) - min(samples, default=0) + 1)
        options = _rgb_options(self.variant, self.frame_size, self.percentile, seed)
        frames, reasons = _core.convert_frames([self.path(int(i)) for i in indices], samples, options)
        return frames, [None if r is None else f"{self.path(int(i))}: {r}" for i, r in zip(indices, reasons)]

    def load(self, index: int, sample: int, seed: int) -> np.ndarray:
        """One frame of file ``index`` for draw ``sample``; LoadError when unreadable."""
        if self.input == "rgb":
            frames, reasons = self.rgb_frames([index], [sample], seed)
            if reasons[0] is not None:
                raise LoadError(reasons[0])
            return frames[0]
        return self.to_frames([self.read(index)], sample, seed)[0]


@functools.lru_cache(maxsize=16)
def _rgb_options(variant: str, size: int, percentile: float, seed: int) -> "_core.ConvertOptions":
    return _core.ConvertOptions(size=(size, size), filter="bicubic", **i2e._convert_options(variant), seed=seed, output="png",
                                representation="accumulate", percentile=percentile)


def _render_npz(path: Path, percentile: float) -> np.ndarray:
    with np.load(path, allow_pickle=False) as z:
        h, w = (int(v) for v in np.asarray(z["resolution"]).reshape(-1)[:2])
        events = {k: np.asarray(z[k]) for k in ("x", "y", "t", "p")}
    return frames.accumulate(events, (w, h), percentile=percentile)


# ---------------------------------------------------------------------------- listing and detection


def list_files(root: Path, suffixes: Sequence[str] = FILE_SUFFIXES) -> List[str]:
    """Relative paths of the files below ``root`` with those suffixes, sorted, hidden entries skipped."""
    out: List[str] = []
    for folder, dirs, names in os.walk(root, followlinks=True):
        dirs[:] = sorted(d for d in dirs if not d.startswith("."))
        rel = os.path.relpath(folder, root)
        for n in sorted(names):
            if not n.startswith(".") and n.lower().endswith(tuple(suffixes)):
                out.append(n if rel == "." else os.path.join(rel, n))
    return sorted(out)


def is_event_frame(img: np.ndarray) -> bool:
    """Whether ``img`` has the pixel structure of an accumulate or countmask frame."""
    r, g, b = (img[..., c].astype(np.int16) for c in range(3))
    accumulate = ((r == 255) & (g == b)) | ((b == 255) & (g == r))
    countmask = ((g == 0) & (r == 0) & (b == 0)) | (g == 255)
    return bool(accumulate.mean() >= 0.99 or countmask.mean() >= 0.99)


def detect_input(root: Path, files: Sequence[str], name: str, probe: int = 8) -> str:
    """``frames``, ``events`` or ``rgb`` for ``input: auto`` (see the module docstring)."""
    manifest = root / MANIFEST_NAME
    if manifest.is_file():
        try:
            with manifest.open() as fh:
                for line in fh:
                    rec = json.loads(line)
                    if rec.get("status") == "ok" and rec.get("output"):
                        return "events" if str(rec["output"]).lower().endswith(".npz") else "frames"
        except (OSError, ValueError) as exc:
            log.warning("stream %s: %s unreadable (%s); detecting the input from the files", name, manifest, exc)
    if files and all(f.lower().endswith(".npz") for f in files):
        return "events"
    if any(f.lower().endswith(".npz") for f in files):
        raise StreamError(f"stream {name} ({root}): mixes .npz event streams and images; set input for it")
    picks = [files[int(i)] for i in np.linspace(0, len(files) - 1, min(probe, len(files)))] if files else []
    looks = []
    for f in picks:
        try:
            looks.append(is_event_frame(_core.decode_image((root / f).read_bytes())))
        except (OSError, ValueError):
            continue
    if not looks:
        raise StreamError(f"stream {name} ({root}): none of {len(picks)} probed images could be decoded")
    return "frames" if all(looks) else "rgb"


def group(files: Sequence[str], keys: Sequence, names: Optional[Callable] = None) -> Tuple[List[np.ndarray], List[str]]:
    """Places from a key per file (None: left out), in sorted key order."""
    by: Dict = {}
    for i, k in enumerate(keys):
        if k is not None:
            by.setdefault(k, []).append(i)
    order = sorted(by, key=lambda k: (str(type(k)), k))
    return [np.asarray(by[k], np.int64) for k in order], [names(k) if names else str(k) for k in order]


def utm_of(name: str) -> Optional[Tuple[float, float]]:
    """``(east, north)`` of a VPR-style ``@east@north@...`` file name, else None."""
    parts = os.path.basename(name).split("@")
    if len(parts) < 3:
        return None
    try:
        east, north = float(parts[1]), float(parts[2])
    except ValueError:
        return None
    return (east, north) if math.isfinite(east) and math.isfinite(north) else None


def utm_cells(files: Sequence[str], cell_m: float) -> List[Optional[Tuple[int, int]]]:
    cells: List[Optional[Tuple[int, int]]] = []
    for f in files:
        pos = utm_of(f)
        cells.append(None if pos is None else (int(pos[0] // cell_m), int(pos[1] // cell_m)))
    return cells


def _read_csv(path: Path, name: str) -> List[Tuple[str, str]]:
    try:
        with path.open(newline="") as fh:
            reader = csv.DictReader(fh)
            cols = {c.strip().lower(): c for c in (reader.fieldnames or [])}
            img = next((cols[c] for c in _IMAGE_COLUMNS if c in cols), None)
            place = next((cols[c] for c in _PLACE_COLUMNS if c in cols), None)
            if img is None or place is None:
                raise StreamError(f"stream {name}: {path} needs an image column ({'/'.join(_IMAGE_COLUMNS)}) and a place "
                                  f"column ({'/'.join(_PLACE_COLUMNS)}); it has {reader.fieldnames}")
            return [(row[img].strip(), row[place].strip()) for row in reader if row.get(img)]
    except OSError as exc:
        raise StreamError(f"stream {name}: cannot read {path}: {exc.strerror or exc}") from None


# ---------------------------------------------------------------------------- building


def _root(cfg: StreamConfig, index: int) -> Path:
    if not cfg.path:
        raise ConfigError(f"data.streams.{index}.path: stream {cfg.name or cfg.kind} has no path; set it "
                          f"(--stream DIR, or --set data.streams.{index}.path=DIR)")
    root = Path(cfg.path).expanduser()
    if not root.exists():
        raise StreamError(f"stream {cfg.name or cfg.kind}: {root} does not exist (data.streams.{index}.path)")
    return root


def generic(cfg: StreamConfig, index: int = 0) -> Stream:
    """A generic stream: a folder per place, a CSV of image -> place, or ``@utm@`` names in cells."""
    root = _root(cfg, index)
    name = cfg.name or (root.stem if root.is_file() else root.name) or f"stream{index}"
    layout = cfg.layout
    csv_path = Path(cfg.csv) if cfg.csv else (root if root.suffix.lower() == ".csv" else root / CSV_NAME)
    if not csv_path.is_absolute() and cfg.csv:
        csv_path = (root if root.is_dir() else root.parent) / csv_path
    if layout == "auto":
        if csv_path.is_file():
            layout = "csv"
        elif root.is_dir() and any(d.is_dir() and not d.name.startswith(".") for d in root.iterdir()) \
                and not any(f.suffix.lower() in FILE_SUFFIXES for f in root.iterdir() if f.is_file()):
            layout = "folders"
        else:
            layout = "utm"
    if layout == "csv":
        base = csv_path.parent
        rows = _read_csv(csv_path, name)
        files = [r[0] for r in rows]
        keys: List = [r[1] for r in rows]
        root = base
    else:
        if not root.is_dir():
            raise StreamError(f"stream {name}: {root} is not a folder (layout {layout})")
        files = list_files(root)
        if layout == "folders":
            keys = [f.split(os.sep, 1)[0] if os.sep in f else None for f in files]
        else:
            keys = utm_cells(files, cfg.cell_m)
            unnamed = sum(k is None for k in keys)
            if files and unnamed == len(files):
                raise StreamError(f"stream {name} ({root}): no file is in a place subfolder nor named "
                                  f"@utm_east@utm_north@...; lay it out as a folder per place, a {CSV_NAME}, or VPR names")
    places, names = group(files, keys)
    stream = Stream(name, root, list(files), places, "frames", cfg.variant, cfg.frame_size, cfg.percentile, names)
    stream.skipped["ungrouped files"] = sum(k is None for k in keys)
    return stream


def finish(stream: Stream, cfg: StreamConfig, min_images: int, seed: int) -> Stream:
    """Input detection, ``max_images`` (an even, seeded subsample) and ``min_images`` on any stream."""
    if not stream.files:
        raise StreamError(f"stream {stream.name}: no images ({', '.join(FILE_SUFFIXES)}) found below {stream.root}")
    stream.input = cfg.input if cfg.input != "auto" else detect_input(stream.root, stream.files, stream.name)
    keep, names, old_to_new = [], [], {}
    few = 0
    rng = np.random.default_rng([seed, 0x5EED])
    for i, (place, pname) in enumerate(zip(stream.places, stream.place_names or [str(i) for i in range(len(stream.places))])):
        if cfg.max_images and len(place) > cfg.max_images:
            place = np.sort(rng.choice(place, cfg.max_images, replace=False))
        if len(place) < min_images:
            few += 1
            continue
        old_to_new[i] = len(keep)
        keep.append(place)
        names.append(pname)
    if stream.groups is not None:
        stream.groups = [np.asarray([old_to_new[p] for p in g if p in old_to_new], np.int64) for g in stream.groups]
    stream.places, stream.place_names = keep, names
    stream.skipped[f"places with < {min_images} images"] = few
    return stream


def open_stream(cfg: StreamConfig, index: int, *, min_images: int, seed: int = 0) -> Stream:
    """The stream a config describes (any kind), grouped, filtered and with its input known."""
    from . import datasets

    builders: Dict[str, Callable[[StreamConfig, int], Stream]] = {"generic": generic, **datasets.BUILDERS}
    stream = builders[cfg.kind](cfg, index)
    return finish(stream, cfg, cfg.min_images or min_images, seed)


__all__ = ["LoadError", "Stream", "StreamError", "detect_input", "generic", "group", "is_event_frame", "list_files",
           "open_stream", "utm_cells", "utm_of"]
