"""Any folder of recordings plus one CSV of positions.

The CSV has a header row and one row per GPS sample: ``recording`` (the file's path relative
to the folder), a time in that recording's clock (``t``, in ``time_unit``) and either ``lat``,
``lon`` (degrees) or ``easting``, ``northing`` (metres, with ``zone=``); an empty or non-numeric
position (``nan``, ``NA``, ``-``) is a sample without a fix, as in :func:`~megaevent.gps.read_gps_csv`.
An optional ``split`` column (constant per recording) groups recordings into window sets; without
it every recording is in the set ``all``. Each recording is cut into regular windows, positioned at
the convention's window time; windows its samples do not cover are dropped.

``pairs()`` matches one reference set against one query set: the reference is the split named
``reference``, ``database`` or ``ref``, the query the one named ``query`` or ``queries`` (in that
order of preference, case-insensitively). Without a split column there is no pair; a split column
without both a reference and a query name is an error.
"""

from __future__ import annotations

import csv
from pathlib import Path
from typing import Dict, List, Optional, Sequence, Tuple, Union

import numpy as np

from ..gps import Clock, TimeConvention, Track, UtmZone, _parse_times
from .base import Dataset, Pair, RecordingRef, WindowSet, assemble, require, shared_zone, tile

#: The split names ``pairs()`` recognises, in order of preference (matched case-insensitively).
REFERENCE_SPLITS = ("reference", "database", "ref")
QUERY_SPLITS = ("query", "queries")


def _number(text: str) -> float:
    """A coordinate cell: NaN (no fix) when empty or not a number."""
    try:
        return float(text)
    except ValueError:
        return np.nan


_LINE = "\0line"  # the file line of a row (not a column name a CSV can have)


class Generic(Dataset):
    name = "generic"

    def __init__(self, root: Path, positions: Union[str, Path] = "positions.csv", *, sensor_size: Optional[Sequence[int]] = None,
                 time_unit: str = "us", zone: Optional[Union[UtmZone, Tuple[int, str]]] = None, window_us: int = 50_000,
                 stride_us: Optional[int] = None, convention: TimeConvention = "centre", max_gap_us: Optional[float] = None,
                 recording_options: Optional[dict] = None) -> None:
        super().__init__(root)
        self.positions_path = Path(positions) if Path(positions).is_absolute() else self.root / positions
        self.sensor_size = None if sensor_size is None else (int(sensor_size[0]), int(sensor_size[1]))  # type: ignore[assignment]
        self.time_unit, self.zone, self.window_us, self.stride_us = time_unit, zone, window_us, stride_us
        self.convention, self.max_gap_us, self.options = convention, max_gap_us, dict(recording_options or {})

    def _rows(self) -> Tuple[List[str], List[Dict[str, str]]]:
        path = require(self.positions_path, self.name, "the positions CSV")
        # -sig: drops the byte-order mark Excel writes; a byte that is no UTF-8 reads as U+FFFD (as in read_gps_csv),
        # so a damaged header or time is an error naming the file, not a UnicodeDecodeError naming none
        with open(path, newline="", encoding="utf-8-sig", errors="replace") as f:
            reader = csv.DictReader(f)
            rows = []
            for r in reader:
                row = {k.strip().lower(): (v or "").strip() for k, v in r.items() if k}
                row[_LINE] = str(reader.line_num)
                rows.append(row)
            header = [h.strip().lower() for h in (reader.fieldnames or [])]
        if "recording" not in header or not ({"lat", "lon"} <= set(header) or {"easting", "northing"} <= set(header)):
            raise ValueError(f"{path}: needs columns recording, t and lat, lon (or easting, northing); the header has {header}")
        if "t" not in header:
            raise ValueError(f"{path}: needs a time column t; the header has {header}")
        return header, rows

    def _build(self) -> Dict[str, WindowSet]:
        header, rows = self._rows()
        names = list(dict.fromkeys(r["recording"] for r in rows))
        split_of: Dict[str, str] = {}
        for r in rows:
            s = r.get("split") or "all"
            if split_of.setdefault(r["recording"], s) != s:
                raise ValueError(f"{self.positions_path}: recording {r['recording']} is in splits {split_of[r['recording']]!r} and {s!r}")
        tracks: List[Optional[Track]] = []
        for name in names:
            sub = [r for r in rows if r["recording"] == name]
            t = _parse_times([r["t"] for r in sub], self.time_unit, None, 0.0, str(self.positions_path), [int(r[_LINE]) for r in sub])

            def num(key: str, sub: List[Dict[str, str]] = sub) -> np.ndarray:
                return np.array([_number(r.get(key, "")) for r in sub], np.float64)

            if "lat" in header and "lon" in header:
                tracks.append(Track.from_latlon(t, num("lat"), num("lon"), self.zone, source=f"{self.positions_path}:{name}"))
            else:
                if self.zone is None:
                    raise ValueError(f"{self.positions_path}: easting/northing need zone=(number, letter)")
                tracks.append(Track.from_utm(t, num("easting"), num("northing"), self.zone, source=f"{self.positions_path}:{name}"))
        zone, tracks = shared_zone(tracks)
        by_split: Dict[str, Tuple[List[RecordingRef], list]] = {}
        for name, track in zip(names, tracks):
            path = require(self.root / name, self.name, f"recording {name!r} listed in {self.positions_path.name}")
            ref = RecordingRef(path, name, self.sensor_size, self.options)
            with ref.open() as rec:
                rng = rec.time_range()
            recs, parts = by_split.setdefault(split_of[name], ([], []))
            first, last = (None, None) if rng is None else rng
            parts.append(tile(len(recs), first, last, self.window_us, self.stride_us, track, Clock(), self.convention,
                              max_gap_us=self.max_gap_us))
            recs.append(ref)
        return {s: assemble(s, recs, parts, zone, self.convention) for s, (recs, parts) in by_split.items()}

    def pairs(self) -> List[Pair]:
        """The reference/query pair (see the module docstring); ``[]`` without a split column."""
        sets = self.window_sets()
        if list(sets) == ["all"]:
            return []
        by_lower = {}
        for k in sets:
            by_lower.setdefault(k.lower(), sets[k])
        ref = next((by_lower[k] for k in REFERENCE_SPLITS if k in by_lower), None)
        query = next((by_lower[k] for k in QUERY_SPLITS if k in by_lower), None)
        if ref is None or query is None:
            missing = " and ".join(w for w, s in (("reference", ref), ("query", query)) if s is None)
            raise ValueError(f"{self.positions_path}: the split column names {sorted(sets)}, without a {missing} split; name the "
                             f"reference split one of {list(REFERENCE_SPLITS)} and the query split one of {list(QUERY_SPLITS)}")
        return [Pair(f"{ref.name}-vs-{query.name}", ref, query)]
