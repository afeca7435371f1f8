"""NYC-Event-VPR (Pan et al. 2025): Prophesee EVK4 (1280 x 720) drives through New York City.

Layouts read: session folders ``sensor_data_<date-time>/`` anywhere below the root (in
``NYC-Event-VPR_raw_data/``, or at the root as on HuggingFace), each with one
``GPS_data_<date-time>.csv`` (``Longitude, Latitude, HeadMotion, Timestamp``, the timestamp
``%Y-%m-%d_%H-%M-%S_%f`` in the recording laptop's local wall-clock time) and
``data_<date-time>.zip`` holding ``data_<date-time>/event_<date-time>.raw`` (EVT 3.0, a new file
every 10 minutes), read from inside the archive (spooled one file at a time to a temporary file
that is removed as soon as it is open: :func:`megaevent.io.zipped.open_zip_member`) or, where
extracted, as ``data_<date-time>.raw`` / ``event_<date-time>.raw`` files. Event-LAB's split
layout, the recordings in ``raw/<session>/events/`` and the GPS in
``hub/NYC-Event-VPR_raw_data/<session>/``, is read too: folders of one session name are one
session. A session without event data (the release's ``sensor_data_2022-12-09_19-40-27``) is
skipped with a warning and counted (``meta["sessions_skipped"]``); a last GPS row cut short is
skipped with a warning. ``sessions`` reads only the sessions named.

Clocks: a fix at wall time ``w`` lies at camera time ``t_first + (w - file start)``, ``t_first``
being the recording's first event (file names have one-second resolution). Both wall clocks are
the same naive local time, read here as if UTC so daylight-saving time never shifts one.
Places (``docs/protocols.md``, the dataset's own generator): every GPS fix (about 1 Hz) inside a recording is
a place, with one window centred on it; a seeded random ``query_fraction`` (10 %) of the places
are the queries, the other 90 % the database.
"""

from __future__ import annotations

import logging
import re
import zipfile
from pathlib import Path
from typing import Dict, List, Optional, Tuple

import numpy as np

from ..gps import Track, naive_time_us, read_gps_csv
from .base import Dataset, DatasetFileError, DatasetOptionError, Pair, RecordingRef, WindowSet, assemble, shared_zone

log = logging.getLogger(__name__)
NAME_TIME = re.compile(r"(?:data|event)_(\d{4}-\d{2}-\d{2}_\d{2}-\d{2}-\d{2})\.raw$")
SENSOR_SIZE = (1280, 720)


class Nyc(Dataset):
    name = "NYC-Event-VPR"
    sensor_size = SENSOR_SIZE

    def __init__(self, root: Path, *, window_us: int = 50_000, query_fraction: float = 0.1, seed: int = 0,
                 sessions: Optional[List[str]] = None) -> None:
        super().__init__(root)
        if not 0 < query_fraction < 1:
            raise ValueError(f"query_fraction must lie in (0, 1), got {query_fraction}")
        self.window_us, self.query_fraction, self.seed, self.only = window_us, query_fraction, seed, sessions

    def sessions(self) -> Dict[str, List[Path]]:
        """Session name -> its folders (one, or Event-LAB's events and GPS folders)."""
        folders = [self.root] if self.root.name.startswith("sensor_data_") else \
            sorted(p for p in self.root.rglob("sensor_data_*") if p.is_dir())
        found: Dict[str, List[Path]] = {}
        for p in folders:
            found.setdefault(p.name, []).append(p)
        if self.only is not None:
            missing = [s for s in self.only if s not in found]
            if missing:
                raise DatasetOptionError(f"{self.name}: session folder(s) {missing} not found below {self.root}; it has {sorted(found)}")
            found = {k: v for k, v in found.items() if k in self.only}
        if not found:
            raise DatasetFileError(f"{self.name}: no session folder sensor_data_<date-time>/ below {self.root}")
        return dict(sorted(found.items()))

    def _session(self, name: str, folders: List[Path]) -> Optional[Tuple[Path, List[Tuple[Path, Optional[str], int]]]]:
        """(GPS file, [(file or archive, member or None, wall time of the start µs)]), or None
        (with a warning) for a session without event data."""
        gps = sorted(g for f in folders for g in f.rglob("GPS_data_*.csv"))
        where = " or ".join(str(f) for f in folders)
        if not gps:
            raise DatasetFileError(f"{self.name}: session {name} has no GPS file: expected {where}/GPS_data_<date-time>.csv")
        found: Dict[str, Tuple[Path, Optional[str], str]] = {}  # by file name: an extracted copy beats the archive's
        for f in folders:
            for z in sorted(f.rglob("data_*.zip")):
                try:
                    with zipfile.ZipFile(z) as zf:
                        members = zf.namelist()
                except (OSError, zipfile.BadZipFile) as exc:
                    raise DatasetFileError(f"{self.name}: {z} is not a readable zip archive ({exc}); download it again") from None
                for m in members:
                    hit = NAME_TIME.search(m.rsplit("/", 1)[-1])
                    if hit:
                        found.setdefault(m.rsplit("/", 1)[-1], (z, m, hit.group(1)))
            for r in sorted(f.rglob("*.raw")):
                hit = NAME_TIME.search(r.name)
                if hit:
                    found[r.name] = (r, None, hit.group(1))
        if not found:
            log.warning("%s: session %s has no event data (no data_<date-time>.zip with event_<date-time>.raw, no .raw file in %s); "
                        "skipped", self.name, name, where)
            return None
        recs = [(p, m, naive_time_us(ts, "%Y-%m-%d_%H-%M-%S")) for _, (p, m, ts) in sorted(found.items(), key=lambda kv: kv[1][2])]
        return gps[0], recs

    def _build(self) -> Dict[str, WindowSet]:
        sessions, skipped = [], []
        for name, folders in self.sessions().items():
            got = self._session(name, folders)
            if got is None:
                skipped.append(name)
            else:
                sessions.append((name, *got))
        if not sessions:
            raise DatasetFileError(f"{self.name}: none of the sessions below {self.root} has event data (skipped: {', '.join(skipped)})")
        raw_tracks: List[Optional[Track]] = [read_gps_csv(g, time="Timestamp", lat="Latitude", lon="Longitude", time_unit="datetime",
                                                          skip_cut_last_row=True) for _, g, _ in sessions]
        zone, tracks = shared_zone(raw_tracks)
        recordings: List[RecordingRef] = []
        places = []  # (recording index, centre µs camera time, easting, northing)
        for (session, _, raws), track in zip(sessions, tracks):
            assert track is not None
            fixes = track.valid  # rows without a fix (empty, or 0, 0) are not valid
            for path, member, start_wall in raws:
                shown = path.name if member is None else member.rsplit("/", 1)[-1]
                ref = RecordingRef(path, f"{session}/{shown}", SENSOR_SIZE, member=member)
                with ref.open() as rec:
                    rng = rec.time_range()
                if rng is None:
                    continue
                first, last = rng
                centre = first + (track.t_us - start_wall).astype(np.float64)
                inside = fixes & (centre >= first) & (centre < last)
                idx = len(recordings)
                recordings.append(ref)
                for k in np.flatnonzero(inside):
                    places.append((idx, centre[k], track.easting[k], track.northing[k]))
        if not places:
            raise DatasetFileError(f"{self.name}: no GPS fix falls inside any recording below {self.root}; check the file names' times")
        table = np.array(places, dtype=np.float64)
        order = np.random.default_rng(self.seed).permutation(len(table))
        is_query = np.zeros(len(table), bool)
        is_query[order[:int(round(self.query_fraction * len(table)))]] = True
        sets: Dict[str, WindowSet] = {}
        for name, mask in (("database", ~is_query), ("queries", is_query)):
            rows = table[mask]
            start = np.round(rows[:, 1] - self.window_us / 2).astype(np.int64)
            part = (rows[:, 0].astype(np.int32), start, start + self.window_us, rows[:, 2], rows[:, 3], 0)
            sets[name] = assemble(name, recordings, [part], zone, "centre",
                                  {"seed": self.seed, "query_fraction": self.query_fraction, "places": int(mask.sum()),
                                   "total_places": len(table), "sessions": len(sessions), "sessions_skipped": len(skipped),
                                   "skipped_sessions": ", ".join(skipped)})
        return sets

    def pairs(self) -> List[Pair]:
        sets = self.window_sets()
        return [Pair("database-vs-queries", sets["database"], sets["queries"])]


