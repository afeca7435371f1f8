"""What every dataset adapter produces: window sets (windows of recordings with UTM positions)
and the reference/query pairs of the evaluation protocols (``docs/protocols.md``).

A :class:`WindowSet` is a table of windows, one row each: which recording, ``[t_start, t_end)``
in that recording's clock (µs), easting/northing at the window time of the set's convention, and
the UTM zone shared by every set of a dataset. Rows are ordered by recording, then by start, so
frames render in one pass per recording (:meth:`WindowSet.iter_frames`).
"""

from __future__ import annotations

import difflib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Dict, Iterator, List, Optional, Sequence, Tuple

import numpy as np

from ..gps import Clock, GpsCoverageError, TimeConvention, Track, UtmZone, window_times
from ..io import EventRecording, FrameBatch
from ..io.headers import SensorSize
from ..io.intensity import IntensityVideo


class DatasetFileError(FileNotFoundError):
    """A file the dataset layout needs is missing (or misnamed); the message says which and where."""


class DatasetOptionError(ValueError):
    """A selection (sets, sessions, camera, clock) that does not apply to the dataset, or names what it does not have."""


def require(path: Path, dataset: str, what: str, *alternatives: Path) -> Path:
    """``path`` (or the first existing alternative); else a :class:`DatasetFileError` naming
    the file, where it was expected and, for a near miss, the file that is there instead."""
    for p in (path,) + alternatives:
        if p.is_file():
            return p
    folder = path.parent
    near: List[str] = []
    if folder.is_dir():
        near = difflib.get_close_matches(path.name, [q.name for q in folder.iterdir()], n=2, cutoff=0.6)
    where = " or ".join(str(p) for p in (path,) + alternatives)
    hint = f"; found {', '.join(near)} there: misnamed?" if near else ("" if folder.is_dir() else f"; the folder {folder} does not exist")
    raise DatasetFileError(f"{dataset}: {what} is missing: expected {where}{hint}")


def find_file(root: Path, names: Sequence[str], dataset: str, what: str) -> Path:
    """The first of ``names`` found in ``root`` or any folder below it."""
    for name in names:
        if (root / name).is_file():
            return root / name
    for name in names:
        hits = sorted(root.rglob(name))
        if hits:
            return hits[0]
    return require(root / names[0], dataset, what, *[root / n for n in names[1:]])


@dataclass(frozen=True)
class RecordingRef:
    """How to open one recording of a dataset."""

    path: Path
    name: str
    sensor_size: Optional[SensorSize] = None
    options: Dict[str, Any] = field(default_factory=dict)
    #: Where the intensity frames recorded beside the events are (Real2Sim): ``path`` (default:
    #: the recording itself; ``None``: the layout has none) and the bag's image ``topic``.
    intensity: Dict[str, Any] = field(default_factory=dict)
    #: The file inside the zip archive ``path`` that holds the events (NYC-Event-VPR), or None.
    member: Optional[str] = None

    def open(self, **overrides: Any) -> EventRecording:
        if self.member is not None:
            from ..io.zipped import open_zip_member

            return open_zip_member(self.path, self.member, self.sensor_size, name=self.name, **{**self.options, **overrides})
        return EventRecording(self.path, self.sensor_size, name=self.name, **{**self.options, **overrides})

    def open_intensity(self) -> IntensityVideo:
        path = self.intensity.get("path", self.path)
        if path is None:
            raise DatasetFileError(f"{self.name}: {self.intensity.get('missing') or f'{self.path} has no intensity frames beside it'}")
        return IntensityVideo(path, self.intensity.get("topic"))


@dataclass
class WindowSet:
    """Windows of one traverse, session or split, with positions."""

    name: str
    recordings: List[RecordingRef]
    recording: np.ndarray  # int32 index into recordings
    t_start: np.ndarray  # int64 µs
    t_end: np.ndarray  # int64 µs
    easting: np.ndarray
    northing: np.ndarray
    zone: Optional[UtmZone]
    convention: str = "centre"
    dropped: int = 0  # windows dropped for want of GPS
    meta: Dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        order = np.lexsort((self.t_start, self.recording))
        for name in ("recording", "t_start", "t_end", "easting", "northing"):
            setattr(self, name, np.asarray(getattr(self, name))[order])
        self.recording = self.recording.astype(np.int32)
        self.t_start = self.t_start.astype(np.int64)
        self.t_end = self.t_end.astype(np.int64)

    def __len__(self) -> int:
        return len(self.t_start)

    def positions(self) -> np.ndarray:
        return np.stack([self.easting, self.northing], axis=1)

    def recording_names(self) -> np.ndarray:
        return np.array([self.recordings[i].name for i in self.recording])

    def iter_frames(self, representation: str = "accumulate", *, limit: Optional[int] = None, **kwargs: Any) -> Iterator[Tuple[FrameBatch, np.ndarray]]:
        """``(batch, rows)`` for every window: ``rows`` are this set's row numbers of the
        batch's frames. Keyword arguments go to :meth:`EventRecording.iter_windows`, and
        ``hot_pixel_filter``/``hot_pixel_std`` to the recordings."""
        rec_kw = {k: kwargs.pop(k) for k in ("hot_pixel_filter", "hot_pixel_std") if k in kwargs}
        end = len(self) if limit is None else min(limit, len(self))
        for r in np.unique(self.recording[:end]):
            rows = np.flatnonzero(self.recording[:end] == r)
            with self.recordings[int(r)].open(**rec_kw) as rec:
                table = np.stack([self.t_start[rows], self.t_end[rows]], axis=1)
                for batch in rec.iter_windows(representation=representation, windows=table, **kwargs):
                    yield batch, rows[batch.index]


@dataclass
class Pair:
    """One evaluation protocol: queries to be matched against a reference set."""

    name: str
    reference: WindowSet
    query: WindowSet


def tile(ref_index: int, first: Optional[int], last: Optional[int], window_us: int, stride_us: Optional[int], track: Optional[Track],
         clock: Clock, convention: TimeConvention, *, keep_partial: bool = False, stop_rule: str = "exclusive",
         max_gap_us: Optional[float] = None) -> Tuple[np.ndarray, ...]:
    """Regular windows of one recording and their positions; windows whose time the track
    does not cover are dropped. Returns ``(recording, t_start, t_end, easting, northing, dropped)``.

    ``stop_rule="eventcv"`` counts windows as eventcv's ``n_slices`` does (``ceil((last -
    first) / window)``, the final partial window kept): Springfield's published counts use it."""
    from ..io import regular_windows

    if first is None or last is None:
        w = np.zeros((0, 2), np.int64)
    elif stop_rule == "eventcv":
        w = regular_windows(first, last, window_us, stride_us, stop_us=last, keep_partial=True)
    else:
        w = regular_windows(first, last, window_us, stride_us, keep_partial=keep_partial)
    return locate(ref_index, w, track, clock, convention, max_gap_us=max_gap_us)


def locate(ref_index: int, w: np.ndarray, track: Optional[Track], clock: Clock, convention: TimeConvention,
           max_gap_us: Optional[float] = None) -> Tuple[np.ndarray, ...]:
    if track is None:
        pos = np.full((len(w), 2), np.nan)
        keep = np.ones(len(w), bool)
    else:
        pos = track.at(clock(window_times(w[:, 0], w[:, 1], convention)), outside="nan", max_gap_us=max_gap_us)
        keep = np.isfinite(pos[:, 0])
    return (np.full(int(keep.sum()), ref_index, np.int32), w[keep, 0], w[keep, 1], pos[keep, 0], pos[keep, 1], int((~keep).sum()))


def assemble(name: str, recordings: List[RecordingRef], parts: Sequence[Tuple[np.ndarray, ...]], zone: Optional[UtmZone],
             convention: str, meta: Optional[Dict[str, Any]] = None) -> WindowSet:
    if parts:
        cols = [np.concatenate([p[i] for p in parts]) for i in range(5)]
        dropped = int(sum(p[5] for p in parts))
    else:
        cols = [np.zeros(0, np.int32), np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0), np.zeros(0)]
        dropped = 0
    return WindowSet(name, recordings, cols[0], cols[1], cols[2], cols[3], cols[4], zone, convention, dropped, meta or {})


class Dataset:
    """Base of the adapters: ``window_sets()`` by name, ``pairs()`` of the protocol."""

    name = "dataset"
    sensor_size: Optional[SensorSize] = None

    def __init__(self, root: Path) -> None:
        self.root = Path(root)
        if not self.root.is_dir():
            raise DatasetFileError(f"{self.name}: dataset folder {self.root} does not exist")
        self._sets: Optional[Dict[str, WindowSet]] = None

    def window_sets(self) -> Dict[str, WindowSet]:
        """The sets by name. A set whose every window falls outside its GPS is an error (a wrong
        clock offset, or GPS of another drive), not an empty set."""
        if self._sets is None:
            sets = self._build()
            for s in sets.values():
                if len(s) == 0 and s.dropped > 0:
                    raise GpsCoverageError(f"{self.name}: the GPS covers none of the {s.dropped} windows of {s.name!r}; check its clock "
                                           "offset and that the GPS file belongs to this recording")
            self._sets = sets
        return self._sets

    def _build(self) -> Dict[str, WindowSet]:
        raise NotImplementedError

    def pairs(self) -> List[Pair]:
        raise NotImplementedError

    def __repr__(self) -> str:
        return f"{type(self).__name__}({str(self.root)!r})"


def shared_zone(tracks: Sequence[Optional[Track]]) -> Tuple[Optional[UtmZone], List[Optional[Track]]]:
    """Puts every track in the zone of the first one, so positions of all sets compare in metres."""
    zone = next((t.zone for t in tracks if t is not None), None)
    return zone, [None if t is None or zone is None else t.in_zone(zone) for t in tracks]
