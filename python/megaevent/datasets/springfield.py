"""Springfield-Event-VPR (Hines, Milford & Fischer): walking traversals with a Prophesee EVK4
(1280 x 720) facing front, left and right, recorded in partitions of about 100 m.

Layout (the dataset's own): ``database/<session>/`` and ``queries/query_<sweep>/<session>/``,
each session with ``partitions.jsonl`` (one JSON record per line; ``{"type": "close", "idx",
"file", "cam_t_first_us", "cam_t_last_us", "discarded"}`` closes a partition written to
``file`` in that folder), ``derived/sync.json`` (camera clock to laptop clock: ``camera.alpha``,
``camera.beta_prime_ns``, ``anchor.delta_ns``) and ``derived/gps_interp.csv``
(``time_laptop_ns, lat, lon, in_gap``); ``queries/query_slices.csv`` (``sweep, session,
slice_index``) lists the query windows.

Event-LAB keeps these files under ``springfield_event/raw/``, beside folders that hold only
manifests: given the parent, the adapter reads ``raw/``. ``sweeps`` picks the query sweeps (day,
dawn and night; the paper's protocol uses day and dawn, the default).

Clocks: laptop time (ns) = ``alpha * 1000 * camera µs + beta_prime_ns + delta_ns``; a fix next
to a gap sample (``in_gap`` non-zero) is not used. Protocol (``docs/protocols.md``): the database is every
window of every kept partition of the 7 database sessions, consecutive from the partition's
first event and counted as eventcv counts slices (``ceil((last - first) / window)``, so the final
partial window stays: 132,569 at 50 ms), less those whose centre has no valid GPS; the queries
are the listed slices, slice ``i`` being ``[t0 + i w, t0 + (i + 1) w)`` at 50 ms from the
session's first event (other window lengths keep the same centre): 5,557 windows.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path
from typing import Dict, List, Tuple

import numpy as np

from ..gps import Clock, Track
from .base import Dataset, DatasetFileError, Pair, RecordingRef, WindowSet, assemble, locate, require, shared_zone, tile

SENSOR_SIZE = (1280, 720)
SWEEPS = ("day", "dawn", "night")
SLICE_US = 50_000  # query_slices.csv indexes 50 ms windows
#: Every file of the layout is read as UTF-8 less a leading byte-order mark (Excel writes one; as
#: plain UTF-8 it would rename the first CSV column and make the first JSON line invalid).
ENCODING = "utf-8-sig"


def partitions(session: Path, dataset: str) -> List[Tuple[str, int, int]]:
    """Kept partitions in index order: (file name, first event µs, last event µs)."""
    path = require(session / "partitions.jsonl", dataset, f"the partition log of {session.name}")
    closed: Dict[int, Tuple[str, int, int]] = {}
    for n, line in enumerate(path.read_text(encoding=ENCODING).splitlines(), 1):
        if not line.strip():
            continue
        try:
            rec = json.loads(line)
        except json.JSONDecodeError as exc:
            raise ValueError(f"{path}:{n}: not JSON ({exc})") from None
        if rec.get("type") == "close" and not rec.get("discarded"):
            closed[int(rec["idx"])] = (str(rec["file"]), int(rec["cam_t_first_us"]), int(rec["cam_t_last_us"]))
    return [closed[i] for i in sorted(closed)]


def session_clock(session: Path, dataset: str) -> Tuple[Track, Clock]:
    sync = json.loads(require(session / "derived" / "sync.json", dataset, f"the clock sync of {session.name}").read_text(encoding=ENCODING))
    try:
        alpha = float(sync["camera"]["alpha"])
        offset_ns = float(sync["camera"]["beta_prime_ns"]) + float(sync["anchor"]["delta_ns"])
    except (KeyError, TypeError, ValueError) as exc:
        raise ValueError(f"{session / 'derived' / 'sync.json'}: needs camera.alpha, camera.beta_prime_ns and anchor.delta_ns ({exc})") from None
    gps_path = require(session / "derived" / "gps_interp.csv", dataset, f"the GPS track of {session.name}")
    with open(gps_path, newline="", encoding=ENCODING) as f:
        rows = list(csv.DictReader(f))
    if not rows or not {"time_laptop_ns", "lat", "lon", "in_gap"} <= set(rows[0]):
        raise ValueError(f"{gps_path}: needs columns time_laptop_ns, lat, lon, in_gap")
    t = np.array([int(r["time_laptop_ns"]) for r in rows], np.int64) // 1000
    lat = np.array([float(r["lat"] or "nan") for r in rows])
    lon = np.array([float(r["lon"] or "nan") for r in rows])
    ok = np.array([float(r["in_gap"] or "1") == 0 for r in rows])
    return Track.from_latlon(t, lat, lon, valid=ok, source=str(gps_path)), Clock(offset_us=offset_ns / 1000, scale=alpha)


class Springfield(Dataset):
    name = "Springfield-Event-VPR"
    sensor_size = SENSOR_SIZE

    def __init__(self, root: Path, *, window_us: int = 50_000, sweeps: Tuple[str, ...] = ("day", "dawn")) -> None:
        super().__init__(root)
        bad = [w for w in sweeps if w not in SWEEPS]
        if bad:
            raise ValueError(f"unknown Springfield sweep(s) {bad}; the sweeps are {list(SWEEPS)}")
        self.window_us, self.sweeps = window_us, tuple(sweeps)
        # Event-LAB's raw/ folder, when given its parent
        self.data = self.root / "raw" if not (self.root / "database").is_dir() and (self.root / "raw" / "database").is_dir() else self.root

    def _build(self) -> Dict[str, WindowSet]:
        db_root = self.data / "database"
        if not db_root.is_dir():
            raise DatasetFileError(f"{self.name}: the database folder is missing: expected {db_root}")
        db_sessions = sorted(p for p in db_root.iterdir() if p.is_dir())
        slices_path = require(self.data / "queries" / "query_slices.csv", self.name, "the query list")
        with open(slices_path, newline="", encoding=ENCODING) as f:
            slices = [r for r in csv.DictReader(f) if r.get("sweep") in self.sweeps]
        q_sessions = list(dict.fromkeys((r["sweep"], r["session"]) for r in slices))
        q_dirs = [self.data / "queries" / f"query_{sw}" / s for sw, s in q_sessions]
        clocks = [session_clock(s, self.name) for s in db_sessions + q_dirs]
        zone, tracks = shared_zone([c[0] for c in clocks])

        recs: List[RecordingRef] = []
        parts = []
        for session, track, (_, clock) in zip(db_sessions, tracks, clocks):
            for name, first, last in partitions(session, self.name):
                path = require(session / name, self.name, f"partition {name} of {session.name}")
                parts.append(tile(len(recs), first, last, self.window_us, None, track, clock, "centre", stop_rule="eventcv"))
                recs.append(RecordingRef(path, f"database/{session.name}/{name}", SENSOR_SIZE))
        sets = {"database": assemble("database", recs, parts, zone, "centre")}

        q_recs: List[RecordingRef] = []
        q_parts = []
        for (sweep, sname), qdir, track, (_, clock) in zip(q_sessions, q_dirs, tracks[len(db_sessions):], clocks[len(db_sessions):]):
            kept = partitions(qdir, self.name)
            if len(kept) != 1:
                raise ValueError(f"{qdir / 'partitions.jsonl'}: a query session has {len(kept)} kept partitions; one is expected")
            name, first, _ = kept[0]
            path = require(qdir / name, self.name, f"the recording of query session {sweep}/{sname}")
            idx = np.array([int(r["slice_index"]) for r in slices if (r["sweep"], r["session"]) == (sweep, sname)], np.int64)
            centre = first + (idx + 0.5) * SLICE_US
            start = np.round(centre - self.window_us / 2).astype(np.int64)
            q_parts.append(locate(len(q_recs), np.stack([start, start + self.window_us], 1), track, clock, "centre"))
            q_recs.append(RecordingRef(path, f"queries/query_{sweep}/{sname}/{name}", SENSOR_SIZE))
        sets["queries"] = assemble("queries", q_recs, q_parts, zone, "centre", {"sweeps": ",".join(self.sweeps)})
        return sets

    def pairs(self) -> List[Pair]:
        sets = self.window_sets()
        return [Pair("database-vs-queries", sets["database"], sets["queries"])]


