"""What an evaluation describes: sets of frames with UTM positions.

A :class:`FrameSet` is a list of places to describe, each with a position, a label for reports
and a way to produce its uint8 ``H x W x 3`` frame. Three kinds exist, as users hold their data:

- a ``megaevent frames`` export (a set folder with ``frames.csv`` and ``NNNNNN.png``/``.npz``);
- an image folder whose names carry VPR-style ``@utm_east@utm_north@zone@band@...`` positions,
  holding event frames (as ``megaevent convert`` writes them) or, with ``i2e``, intensity images
  turned into frames by the Rust I2E when they are loaded;
- a dataset window set (:class:`megaevent.datasets.WindowSet`), rendered from its recordings, or
  (Real2Sim, :func:`intensity_set`) as the Rust I2E of the intensity frames recorded beside them.

``load(rows)`` is what DataLoader workers call; it is picklable and opens files lazily, so a
forked worker never shares a parent's open recording. ``fingerprint`` keys the descriptor cache:
it changes when the files, their order or the frame options change.
"""

from __future__ import annotations

import csv
import hashlib
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Dict, List, Optional, Sequence, Union

import numpy as np

from .. import _core
from ..convert import IMAGE_SUFFIXES
from .._checks import PERCENTILE

PathLike = Union[str, Path]
EXPORT_CSV = "frames.csv"
EXPORT_MANIFEST = "manifest.json"


class SetError(ValueError):
    """A set that cannot be evaluated; the message names the set (its folder) and what is wrong."""


@dataclass
class FrameSet:
    """Frames with positions. ``positions`` is ``(N, 2)`` float64 UTM metres; ``zone`` e.g. ``"56J"``."""

    name: str
    source: str
    positions: np.ndarray
    labels: List[str]
    zone: Optional[str]
    fingerprint: str
    options: Dict[str, Any] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.labels)

    def load(self, rows: Sequence[int]) -> List[np.ndarray]:
        """uint8 ``H x W x 3`` frames of ``rows``."""
        raise NotImplementedError

    def describe(self) -> str:
        return f"{self.name} ({len(self)} frames from {self.source})"


def _digest(*parts: Any) -> str:
    h = hashlib.sha256()
    for p in parts:
        h.update(p if isinstance(p, bytes) else json.dumps(p, sort_keys=True, default=str).encode())
        h.update(b"\0")
    return h.hexdigest()


def _check_frame(frame: np.ndarray, where: str) -> np.ndarray:
    if frame.dtype != np.uint8 or frame.ndim != 3 or frame.shape[2] != 3:
        raise SetError(f"{where}: expected a uint8 H x W x 3 event frame (accumulate or countmask), "
                       f"got {frame.dtype} of shape {frame.shape}")
    return frame


def _decode(path: Path) -> np.ndarray:
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise SetError(f"{path}: cannot read: {exc.strerror or exc}") from None
    try:
        return _core.decode_image(data)
    except ValueError as exc:
        raise SetError(f"{path}: cannot decode: {exc}") from None


def _stat_key(paths: Sequence[Path]) -> List[Any]:
    out = []
    for p in paths:
        st = p.stat()
        out.append((p.name, st.st_size, st.st_mtime_ns))
    return out


class FileSet(FrameSet):
    """One file per frame: PNG/JPEG event frames, ``.npz`` frames (key ``frame``) or, with
    ``options["i2e"]``, intensity images converted by the Rust I2E (variant ``options["variant"]``,
    seeded by the row so the same image gives the same frame in every run and worker)."""

    files: List[Path]

    def load(self, rows: Sequence[int]) -> List[np.ndarray]:
        out = []
        for r in rows:
            path = self.files[int(r)]
            if self.options.get("i2e"):
                from ..i2e import to_frames

                img = _decode(path)
                out.append(to_frames(img, "accumulate", self.options.get("variant", "saccade"),
                                     seed=int(self.options.get("seed", 0)), first_index=int(r)))
            elif path.suffix.lower() == ".npz":
                try:
                    with np.load(path, allow_pickle=False) as z:
                        frame = np.asarray(z["frame"])
                except (OSError, ValueError, KeyError) as exc:
                    raise SetError(f"{path}: cannot read the frame: {exc}") from None
                out.append(_check_frame(frame, str(path)))
            else:
                out.append(_check_frame(_decode(path), str(path)))
        return out


def parse_vpr_name(name: str) -> Optional[tuple]:
    """``(easting, northing, zone or None)`` of a ``@east@north@zone@band@...`` name, else None."""
    fields = name.split("@")
    if len(fields) < 3:
        return None
    try:
        east, north = float(fields[1]), float(fields[2])
    except ValueError:
        return None
    if not (math.isfinite(east) and math.isfinite(north)):
        return None
    zone = f"{fields[3]}{fields[4]}".upper() if len(fields) > 4 and fields[3].isdigit() and fields[4].isalpha() else None
    return east, north, zone


def image_folder(path: PathLike, *, name: Optional[str] = None, i2e: bool = False, variant: str = "saccade",
                 seed: int = 0) -> FileSet:
    """Images below ``path`` (sorted by relative path) named ``@utm_east@utm_north@...``."""
    root = Path(path)
    files = sorted((p for p in root.rglob("*") if p.suffix.lower() in IMAGE_SUFFIXES + (".npz",) and p.is_file()
                    and not any(part.startswith(".") for part in p.relative_to(root).parts)),
                   key=lambda p: str(p.relative_to(root)))
    if not files:
        raise SetError(f"{root}: no images ({', '.join(IMAGE_SUFFIXES)}) found below it")
    if i2e and any(p.suffix.lower() == ".npz" for p in files):
        raise SetError(f"{root}: --i2e converts intensity images, but the folder holds .npz frames")
    pos, zones, bad = [], set(), []
    for p in files:
        parsed = parse_vpr_name(p.name)
        if parsed is None:
            bad.append(p)
            continue
        pos.append(parsed[:2])
        if parsed[2]:
            zones.add(parsed[2])
    if bad:
        raise SetError(f"{root}: {len(bad)} of {len(files)} images have no @utm_east@utm_north@ position in their name "
                       f"(first: {bad[0].relative_to(root)}); name them the VPR way, e.g. @0552000.00@4182000.00@10@S@.jpg")
    if len(zones) > 1:
        raise SetError(f"{root}: images lie in different UTM zones {sorted(zones)}; evaluate one zone at a time")
    options = {"i2e": bool(i2e), "variant": variant, "seed": int(seed)} if i2e else {"i2e": False}
    s = FileSet(name or root.name, str(root), np.asarray(pos, np.float64).reshape(-1, 2),
                [str(p.relative_to(root)) for p in files], zones.pop() if zones else None,
                _digest("images", str(root.resolve()), _stat_key(files), options), options)
    s.files = files
    return s


def export_set(path: PathLike, *, name: Optional[str] = None) -> FileSet:
    """A ``megaevent frames`` set folder (``frames.csv`` + frames); the UTM zone comes from the
    export's ``manifest.json`` one folder up. Rows without a position are an error."""
    folder = Path(path)
    table = folder / EXPORT_CSV
    try:
        text = table.read_bytes()
    except OSError as exc:
        raise SetError(f"{table}: cannot read: {exc.strerror or exc}") from None
    rows = list(csv.DictReader(text.decode("utf-8-sig").splitlines()))
    need = {"frame", "easting", "northing"}
    if not rows:
        raise SetError(f"{table}: lists no frames")
    if not need <= set(rows[0]):
        raise SetError(f"{table}: needs the columns {sorted(need)}, has {list(rows[0])}")
    fmt, zone = None, None
    manifest = folder.parent / EXPORT_MANIFEST
    if manifest.is_file():
        try:
            data = json.loads(manifest.read_text())
            fmt = data.get("format")
            zone = ((data.get("sets") or {}).get(folder.name) or {}).get("zone")
        except (OSError, ValueError, AttributeError):
            pass
    files, pos, labels, missing = [], [], [], []
    for i, r in enumerate(rows):
        try:
            e, n = float(r["easting"] or "nan"), float(r["northing"] or "nan")
            frame = int(r["frame"])
        except ValueError:
            raise SetError(f"{table}: row {i + 2} is not a frame number and a position: {r}") from None
        if not (math.isfinite(e) and math.isfinite(n)):
            missing.append(i)
        exts = (fmt,) if fmt in ("png", "npz") else ("png", "npz")
        f = next((folder / f"{frame:06d}.{x}" for x in exts if (folder / f"{frame:06d}.{x}").is_file()), folder / f"{frame:06d}.{exts[0]}")
        files.append(f)
        pos.append((e, n))
        labels.append(f"{r.get('recording', '')}@{r.get('t_start', frame)}" if r.get("recording") else f.name)
    if missing:
        raise SetError(f"{table}: {len(missing)} of {len(rows)} windows have no position (first at frame "
                       f"{rows[missing[0]]['frame']}); export with --gps, or drop them, to evaluate this set")
    absent = [f for f in files if not f.is_file()]
    if absent:
        raise SetError(f"{folder}: {len(absent)} frame files listed in {EXPORT_CSV} are missing (first: {absent[0].name})")
    s = FileSet(name or folder.name, str(folder), np.asarray(pos, np.float64), labels, zone,
                _digest("export", str(folder.resolve()), text, _stat_key(files[:1] + files[-1:])), {"i2e": False})
    s.files = files
    return s


def open_set(path: PathLike, *, name: Optional[str] = None, i2e: bool = False, variant: str = "saccade", seed: int = 0) -> FileSet:
    """A reference or query set on the command line: a ``megaevent frames`` set folder, an export
    with one set, or an image folder with VPR-style names."""
    p = Path(path)
    if not p.is_dir():
        raise SetError(f"{p}: not a folder (expected a megaevent frames export or an image folder)")
    if (p / EXPORT_CSV).is_file():
        if i2e:
            raise SetError(f"{p}: --i2e converts intensity images, but this is an export of event frames")
        return export_set(p, name=name)
    subsets = sorted(d for d in p.iterdir() if d.is_dir() and (d / EXPORT_CSV).is_file())
    if (p / EXPORT_MANIFEST).is_file() and subsets:
        if len(subsets) > 1:
            raise SetError(f"{p}: this export holds several sets ({', '.join(d.name for d in subsets)}); name one, "
                           f"e.g. {subsets[0]}")
        return export_set(subsets[0], name=name)
    return image_folder(p, name=name, i2e=i2e, variant=variant, seed=seed)


class WindowFrames(FrameSet):
    """A dataset's window set, rendered from its recordings (one open recording per process)."""

    windows: Any  # megaevent.datasets.WindowSet

    def __getstate__(self) -> Dict[str, Any]:
        state = dict(self.__dict__)
        state.pop("_open", None)
        return state

    def load(self, rows: Sequence[int]) -> List[np.ndarray]:
        ws = self.windows
        rows = np.asarray(rows, np.int64)
        out: Dict[int, np.ndarray] = {}
        render = {k: v for k, v in self.options.items() if k in ("percentile",)}
        for r in np.unique(ws.recording[rows]):
            mine = rows[ws.recording[rows] == r]
            mine = mine[np.argsort(ws.t_start[mine], kind="stable")]
            table = np.stack([ws.t_start[mine], ws.t_end[mine]], axis=1)
            with ws.recordings[int(r)].open(**{k: v for k, v in self.options.items() if k.startswith("hot_pixel")}) as rec:
                for batch in rec.iter_windows(representation="accumulate", windows=table, prefetch=False, **render):
                    for k, idx in enumerate(batch.index):
                        out[int(mine[idx])] = batch.frames[k]
        return [out[int(r)] for r in rows]


def _recording_keys(paths: Sequence[Any]) -> List[Any]:
    """What identifies each file for the cache: resolved path, size and modification time."""
    keys = []
    for path in paths:
        try:
            st = Path(path).stat()
            keys.append((str(Path(path).resolve()), st.st_size, st.st_mtime_ns))
        except OSError:
            keys.append((str(path), None, None))
    return keys


def _checked_windows(ws: Any, stride: int) -> Any:
    if stride > 1:
        ws = subsample(ws, stride)
    if len(ws) == 0:
        raise SetError(f"window set {ws.name!r} has no windows with a position")
    return ws


def window_set(ws: Any, *, percentile: float = PERCENTILE, stride: int = 1, hot_pixel_filter: bool = False) -> WindowFrames:
    """A :class:`~megaevent.datasets.WindowSet` as a frame set (every ``stride``-th window)."""
    ws = _checked_windows(ws, stride)
    options: Dict[str, Any] = {"percentile": float(percentile)}
    if hot_pixel_filter:
        options["hot_pixel_filter"] = True
    labels = [f"{ws.recordings[int(r)].name}@{int(t)}" for r, t in zip(ws.recording, ws.t_start)]
    fp = _digest("windows", _recording_keys([r.path for r in ws.recordings]), ws.recording.tobytes(), ws.t_start.tobytes(),
                 ws.t_end.tobytes(), options)
    s = WindowFrames(ws.name, ", ".join(str(r.path) for r in ws.recordings), ws.positions().astype(np.float64), labels,
                     str(ws.zone) if ws.zone else None, fp, options)
    s.windows = ws
    s.windows_meta = dict(ws.meta)  # how the windows were placed (a dataset's clock, offsets, files): the report says it
    return s


class IntensityWindows(FrameSet):
    """Real2Sim: a window set's places as I2E frames of the intensity frames recorded beside the
    events. Row ``i`` is the frame of ``recordings[recording[i]]`` at ``frame_time[i]`` (µs)."""

    recordings: List[Any]  # megaevent.datasets.RecordingRef
    recording: np.ndarray
    frame_time: np.ndarray

    #: Frames wanted less than this far apart (µs) are read in one pass over the recording.
    RUN_GAP_US = 2_000_000

    def __getstate__(self) -> Dict[str, Any]:
        state = dict(self.__dict__)
        state.pop("_videos", None)
        return state

    def _video(self, r: int) -> Any:
        videos = self.__dict__.setdefault("_videos", {})
        if r not in videos:
            videos[r] = self.recordings[r].open_intensity()
        return videos[r]

    def load(self, rows: Sequence[int]) -> List[np.ndarray]:
        from ..i2e import to_frames

        rows = np.asarray(rows, np.int64)
        images: Dict[int, np.ndarray] = {}
        for r in np.unique(self.recording[rows]):
            mine = rows[self.recording[rows] == r]
            wanted = np.unique(self.frame_time[mine])
            video = self._video(int(r))
            starts = np.flatnonzero(np.diff(wanted, prepend=wanted[0] - self.RUN_GAP_US - 1) > self.RUN_GAP_US)
            for a, b in zip(starts, list(starts[1:]) + [len(wanted)]):
                stamps, imgs = video.read(int(wanted[a]), int(wanted[b - 1]) + 1)
                images.update({int(t): im for t, im in zip(stamps, imgs)})
        out = []
        for row in rows:
            t = int(self.frame_time[row])
            if t not in images:
                raise SetError(f"{self.recordings[int(self.recording[row])].intensity.get('path', '')}: the intensity frame at "
                               f"{t} µs listed when the set was made is no longer there")
            out.append(to_frames(images[t], "accumulate", self.options["variant"], percentile=self.options["percentile"],
                                 seed=self.options["seed"], first_index=int(row)))
        return out


def intensity_set(ws: Any, *, variant: str = "saccade", seed: int = 0, percentile: float = PERCENTILE, stride: int = 1,
                  max_gap_us: Optional[float] = None) -> IntensityWindows:
    """Real2Sim frames of a :class:`~megaevent.datasets.WindowSet` (every ``stride``-th window):
    each window takes the intensity frame of its recording nearest its time (the set's position
    convention), within ``max_gap_us`` (default: the window's length), converted by the Rust I2E
    (``variant``, seeded by row). Windows without such a frame are left out and counted
    (``options["dropped"]``). The positions stay the windows' own."""
    from ..gps import window_times

    ws = _checked_windows(ws, stride)
    at = window_times(ws.t_start, ws.t_end, ws.convention)
    gap = (ws.t_end - ws.t_start).astype(np.float64) if max_gap_us is None else np.full(len(ws), float(max_gap_us))
    frame_time = np.zeros(len(ws), np.int64)
    keep = np.zeros(len(ws), bool)
    for r in np.unique(ws.recording):
        mine = np.flatnonzero(ws.recording == r)
        lo, hi = at[mine] - gap[mine], at[mine] + gap[mine]
        with ws.recordings[int(r)].open_intensity() as video:
            times = video.times(int(math.floor(lo.min())), int(math.ceil(hi.max())) + 1)
        if len(times) == 0:
            continue
        i = np.searchsorted(times, at[mine])
        before, after = times[np.clip(i - 1, 0, len(times) - 1)], times[np.clip(i, 0, len(times) - 1)]
        near = np.where(np.abs(at[mine] - before) <= np.abs(after - at[mine]), before, after)  # ties: the earlier frame
        frame_time[mine] = near
        keep[mine] = np.abs(near - at[mine]) <= gap[mine]
    if not keep.any():
        paths = sorted({str(ref.intensity.get("path", ref.path)) for ref in ws.recordings})
        raise SetError(f"{', '.join(paths)}: no intensity frame lies within {gap.max() / 1000:g} ms of any of the {len(ws)} windows "
                       f"of {ws.name!r}: Real2Sim needs the intensity (APS) frames recorded beside the events")
    rows = np.flatnonzero(keep)
    options: Dict[str, Any] = {"i2e": True, "variant": variant, "seed": int(seed), "percentile": float(percentile),
                               "dropped": int(len(ws) - len(rows))}
    refs = ws.recordings
    labels = [f"{refs[int(ws.recording[k])].name}@{int(frame_time[k])}" for k in rows]
    sources = [ref.intensity.get("path", ref.path) for ref in refs]
    fp = _digest("intensity", _recording_keys(sources), ws.recording[rows].tobytes(), frame_time[rows].tobytes(),
                 {k: v for k, v in options.items() if k != "dropped"})
    s = IntensityWindows(ws.name, ", ".join(str(p) for p in sources), ws.positions()[rows].astype(np.float64), labels,
                         str(ws.zone) if ws.zone else None, fp, options)
    s.recordings, s.recording, s.frame_time = list(refs), ws.recording[rows], frame_time[rows]
    s.windows_meta = dict(ws.meta)
    return s


def subsample(ws: Any, stride: int) -> Any:
    """Every ``stride``-th window of a window set (the authors' pooled Brisbane uses stride 5)."""
    from ..datasets.base import WindowSet

    keep = np.arange(0, len(ws), int(stride))
    return WindowSet(ws.name, ws.recordings, ws.recording[keep], ws.t_start[keep], ws.t_end[keep], ws.easting[keep],
                     ws.northing[keep], ws.zone, ws.convention, ws.dropped, dict(ws.meta))


class Subset(FrameSet):
    """Rows of another frame set: described once as the whole, then indexed (leave-one-out protocols)."""

    parent: FrameSet
    rows: np.ndarray

    def load(self, rows: Sequence[int]) -> List[np.ndarray]:
        return self.parent.load(self.rows[np.asarray(rows, np.int64)])


def subset(parent: FrameSet, rows: Any, name: str) -> Subset:
    """The frame set of ``parent``'s ``rows`` (an index array or a boolean mask), called ``name``."""
    rows = np.asarray(rows)
    rows = np.flatnonzero(rows) if rows.dtype == bool else rows.astype(np.int64)
    if len(rows) == 0:
        raise SetError(f"{parent.source}: the subset {name!r} has no frames")
    s = Subset(name, parent.source, parent.positions[rows], [parent.labels[int(r)] for r in rows], parent.zone,
               _digest("subset", parent.fingerprint, rows.tobytes()), dict(parent.options))
    s.parent, s.rows = parent, rows
    return s


def pool(name: str, sets: Sequence[Any]) -> Any:
    """Window sets of one dataset concatenated into one (a pooled reference database)."""
    from ..datasets.base import WindowSet

    recordings, cols = [], {k: [] for k in ("recording", "t_start", "t_end", "easting", "northing")}
    for s in sets:
        cols["recording"].append(s.recording + len(recordings))
        recordings.extend(s.recordings)
        for k in ("t_start", "t_end", "easting", "northing"):
            cols[k].append(getattr(s, k))
    zones = {str(s.zone) for s in sets if s.zone is not None}
    if len(zones) > 1:
        raise SetError(f"cannot pool {[s.name for s in sets]}: they lie in different UTM zones {sorted(zones)}")
    return WindowSet(name, recordings, *(np.concatenate(cols[k]) for k in cols), sets[0].zone, sets[0].convention,
                     sum(s.dropped for s in sets), {"pooled": [s.name for s in sets], "members": {s.name: dict(s.meta) for s in sets}})


def check_pair(reference: FrameSet, query: FrameSet) -> None:
    """Both sets in one UTM zone (where they say), else positions would not compare in metres."""
    if reference.zone and query.zone and reference.zone != query.zone:
        raise SetError(f"the reference {reference.source} lies in UTM zone {reference.zone} and the query {query.source} "
                       f"in {query.zone}: positions in different zones do not compare in metres")
    for s in (reference, query):
        bad = np.flatnonzero(~np.isfinite(s.positions).all(axis=1))
        if len(bad):
            raise SetError(f"{s.source}: {len(bad)} of {len(s)} frames have no position (first: {s.labels[bad[0]]})")


__all__ = ["FileSet", "FrameSet", "IntensityWindows", "SetError", "Subset", "WindowFrames", "check_pair", "export_set", "image_folder",
           "intensity_set", "open_set", "parse_vpr_name", "pool", "subsample", "subset", "window_set"]
