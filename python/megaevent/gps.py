"""Ground truth: GPS tracks in UTM metres, and the position of each event window.

A :class:`Track` is a time series of UTM positions in its own clock (µs). A recording's clock
maps onto it through a :class:`Clock` (``track time = scale * recording time + offset_us``):
Brisbane's bags and its NMEA files differ by seconds, Springfield's camera runs on its own
oscillator, NSAVP's events and poses share TAI. Positions are interpolated linearly in
easting/northing at one instant of each window, chosen by the **window time convention**:
``"start"`` (``t_start``), ``"centre"`` (``(t_start + t_end) / 2``, the default) or ``"end"``
(``t_end``, the exclusive end).

Readers: NMEA 0183 text (``GGA``, ``RMC``, ``GLL`` through pynmea2), CSV with configurable
columns and time base, NumPy arrays, and NSAVP's Applanix poses in ECEF. Latitude/longitude go
to UTM with the ``utm`` package; all tracks of a dataset are put in one zone so distances
between them are metres. Samples are sorted by time and a repeated time keeps its first sample.
"""

from __future__ import annotations

import csv
import datetime as _dt
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Iterable, Literal, Optional, Sequence, Tuple, Union

import numpy as np

PathLike = Union[str, Path]
TimeConvention = Literal["start", "centre", "end"]
CONVENTIONS: Tuple[str, ...] = ("start", "centre", "end")
Outside = Literal["error", "nan"]
OUTSIDE: Tuple[str, ...] = ("error", "nan")

_US_PER_UNIT = {"s": 1e6, "ms": 1e3, "us": 1.0, "ns": 1e-3}

# WGS 84
_A = 6_378_137.0
_F = 1 / 298.257223563
_E2 = _F * (2 - _F)
_B = _A * (1 - _F)
_EP2 = (_A**2 - _B**2) / _B**2


class GpsCoverageError(ValueError):
    """Window times the track does not cover (before its first fix, after its last, or in a gap)."""


@dataclass(frozen=True)
class UtmZone:
    number: int
    letter: str

    def __str__(self) -> str:
        return f"{self.number}{self.letter}"


@dataclass(frozen=True)
class Clock:
    """Maps a recording's timestamps (µs) to a track's: ``scale * t + offset_us``."""

    offset_us: float = 0.0
    scale: float = 1.0

    def __call__(self, t_us: np.ndarray) -> np.ndarray:
        t = np.asarray(t_us, dtype=np.float64)
        return t * self.scale + self.offset_us if self.scale != 1.0 else t + self.offset_us


@dataclass(frozen=True)
class Track:
    """UTM positions at increasing times (µs, the track's own clock).

    ``valid`` marks usable samples (a fix, not a gap); a time is covered when it lies within the
    track and both samples around it are valid (and, with ``max_gap_us``, no further apart)."""

    t_us: np.ndarray
    easting: np.ndarray
    northing: np.ndarray
    zone: UtmZone
    valid: np.ndarray = field(default=None)  # type: ignore[assignment]
    lat: Optional[np.ndarray] = None
    lon: Optional[np.ndarray] = None
    source: str = ""
    #: NMEA only: time of the first timed sentence, valid or not (Brisbane's offsets count from it).
    first_sentence_us: Optional[int] = None

    def __post_init__(self) -> None:
        t = np.asarray(self.t_us, dtype=np.int64)
        e, n = np.asarray(self.easting, np.float64), np.asarray(self.northing, np.float64)
        v = np.ones(len(t), bool) if self.valid is None else np.asarray(self.valid, bool)
        if not (len(t) == len(e) == len(n) == len(v)):
            raise ValueError(f"track columns have different lengths: t {len(t)}, easting {len(e)}, northing {len(n)}, valid {len(v)}")
        if len(t) and np.any(np.diff(t) <= 0):
            k = int(np.flatnonzero(np.diff(t) <= 0)[0])
            raise ValueError(f"{self.source or 'track'}: track times must be strictly increasing, but sample {k + 1} is at {t[k + 1]} µs "
                             f"after {t[k]} µs (build it with Track.from_utm or Track.from_latlon, which sort and drop repeats)")
        object.__setattr__(self, "t_us", t)
        object.__setattr__(self, "easting", e)
        object.__setattr__(self, "northing", n)
        object.__setattr__(self, "valid", v & np.isfinite(e) & np.isfinite(n))

    # Construction ---------------------------------------------------------------------------
    @staticmethod
    def _order(t_us: np.ndarray, *cols: Optional[np.ndarray], source: str = "") -> Tuple[np.ndarray, ...]:
        t = np.asarray(t_us)
        if t.dtype.kind == "f":
            bad = np.flatnonzero(~np.isfinite(t))
            if len(bad):
                raise ValueError(f"{source or 'track'}: the time of sample {int(bad[0])} (counting from 0) is {t[bad[0]]}, not a finite "
                                 f"number ({len(bad)} such times); drop those samples")
            t = np.round(t).astype(np.int64)
        order = np.argsort(t, kind="stable")
        t = t[order].astype(np.int64)
        keep = np.ones(len(t), bool)
        keep[1:] = t[1:] != t[:-1]  # a repeated time keeps its first sample
        return (t[keep],) + tuple(None if c is None else np.asarray(c)[order][keep] for c in cols)

    @classmethod
    def from_utm(cls, t_us: Sequence[float], easting: Sequence[float], northing: Sequence[float], zone: Union[UtmZone, Tuple[int, str]],
                 valid: Optional[Sequence[bool]] = None, source: str = "") -> "Track":
        zone = zone if isinstance(zone, UtmZone) else UtmZone(int(zone[0]), str(zone[1]).upper())
        t, e, n, v = cls._order(np.asarray(t_us), np.asarray(easting, np.float64), np.asarray(northing, np.float64),
                                None if valid is None else np.asarray(valid, bool), source=source)
        return cls(t, e, n, zone, v, source=source)  # type: ignore[arg-type]

    @classmethod
    def from_latlon(cls, t_us: Sequence[float], lat: Sequence[float], lon: Sequence[float], zone: Optional[Union[UtmZone, Tuple[int, str]]] = None,
                    valid: Optional[Sequence[bool]] = None, source: str = "") -> "Track":
        """Latitude/longitude in degrees (WGS 84) to UTM, in ``zone`` or the zone of the track's median fix."""
        t, la, lo, v = cls._order(np.asarray(t_us), np.asarray(lat, np.float64), np.asarray(lon, np.float64),
                                  None if valid is None else np.asarray(valid, bool), source=source)
        ok = _in_utm(la, lo)  # type: ignore[arg-type]
        if v is not None:
            ok &= v
        if zone is None:
            if not ok.any():
                raise ValueError(f"{source or 'track'}: no valid latitude/longitude to choose a UTM zone from")
            zone = zone_of(float(np.median(la[ok])), float(np.median(lo[ok])))  # type: ignore[index]
        zone = zone if isinstance(zone, UtmZone) else UtmZone(int(zone[0]), str(zone[1]).upper())
        e, n = latlon_to_utm(la, lo, zone)  # type: ignore[arg-type]
        return cls(t, e, n, zone, ok, la, lo, source)  # type: ignore[arg-type]

    @classmethod
    def from_ecef(cls, t_us: Sequence[float], xyz: np.ndarray, zone: Optional[Union[UtmZone, Tuple[int, str]]] = None, source: str = "") -> "Track":
        """Positions in Earth-centred Earth-fixed metres (``(N, 3)``, WGS 84), e.g. NSAVP's Applanix poses."""
        lat, lon, _ = ecef_to_geodetic(np.asarray(xyz, np.float64))
        return cls.from_latlon(t_us, lat, lon, zone, source=source)

    # Use ----------------------------------------------------------------------------------
    def __len__(self) -> int:
        return len(self.t_us)

    def in_zone(self, zone: UtmZone) -> "Track":
        """The same track in another UTM zone (re-projected from latitude/longitude)."""
        if zone == self.zone:
            return self
        if self.lat is None or self.lon is None:
            import utm

            ok = self.valid
            lat = np.full(len(self), np.nan)
            lon = np.full(len(self), np.nan)
            if ok.any():
                lat[ok], lon[ok] = utm.to_latlon(self.easting[ok], self.northing[ok], self.zone.number, self.zone.letter, strict=False)
            return Track.from_latlon(self.t_us, lat, lon, zone, self.valid, self.source)
        return Track.from_latlon(self.t_us, self.lat, self.lon, zone, self.valid, self.source)

    def shifted(self, offset_us: float) -> "Track":
        """The track with ``offset_us`` added to its times."""
        return replace(self, t_us=self.t_us + int(round(offset_us)))

    def covered(self, t_us: np.ndarray, max_gap_us: Optional[float] = None) -> np.ndarray:
        """Which times the track covers (see the class docstring)."""
        t = np.asarray(t_us, dtype=np.float64)
        if len(self) == 0:
            return np.zeros(t.shape, bool)
        tt = self.t_us.astype(np.float64)
        inside = (t >= tt[0]) & (t <= tt[-1])
        if len(tt) == 1:
            return inside & bool(self.valid[0])
        k = np.searchsorted(tt, t, side="left")
        kc = np.minimum(k, len(tt) - 1)
        exact = tt[kc] == t
        right = np.clip(k, 1, len(tt) - 1)
        left = right - 1
        between = self.valid[left] & self.valid[right]
        if max_gap_us is not None:
            between &= tt[right] - tt[left] <= max_gap_us
        return inside & np.where(exact, self.valid[kc], between)

    def at(self, t_us: np.ndarray, *, outside: Outside = "error", max_gap_us: Optional[float] = None) -> np.ndarray:
        """``(N, 2)`` float64 ``(easting, northing)`` at times in the track's clock.

        ``outside="error"`` raises :class:`GpsCoverageError` when any time is not covered (the
        message gives the track's span and the first uncovered time); ``"nan"`` returns NaN there
        (the dataset adapters drop such windows). Any other value is a ``ValueError``."""
        if outside not in OUTSIDE:
            raise ValueError(f"outside must be one of {OUTSIDE}, got {outside!r}")
        t = np.asarray(t_us, dtype=np.float64).reshape(-1)
        ok = self.covered(t, max_gap_us)
        if not ok.all() and outside == "error":
            bad = np.flatnonzero(~ok)
            span = f"[{self.t_us[0]}, {self.t_us[-1]}] µs" if len(self) else "nothing"
            raise GpsCoverageError(f"GPS track {self.source or '(unnamed)'} covers {span} (its clock) but {len(bad)} of {len(t)} times are "
                                   f"outside it or in a gap, the first at {t[bad[0]]:.0f} µs. Check the clock offset, or pass "
                                   "outside='nan' to get NaN positions there (and drop those windows).")
        tt = self.t_us.astype(np.float64)
        v = self.valid
        out = np.full((len(t), 2), np.nan)
        if v.sum() >= 1:
            out[:, 0] = np.interp(t, tt[v], self.easting[v])
            out[:, 1] = np.interp(t, tt[v], self.northing[v])
        out[~ok] = np.nan
        return out


def _in_utm(lat: np.ndarray, lon: np.ndarray) -> np.ndarray:
    """Where UTM is defined: latitudes 80 S to 84 N (the poles are UPS), longitudes -180 to 180."""
    with np.errstate(invalid="ignore"):
        return np.isfinite(lat) & np.isfinite(lon) & (lat >= -80) & (lat <= 84) & (np.abs(lon) <= 180)


def zone_of(lat: float, lon: float) -> UtmZone:
    """The UTM zone of a position, with the Norway (32V) and Svalbard (31X, 33X, 35X, 37X)
    exceptions. Positions outside UTM (south of 80 S, north of 84 N) are refused."""
    import utm

    if not _in_utm(np.float64(lat), np.float64(lon)):
        raise ValueError(f"latitude {lat}, longitude {lon} lies outside UTM (latitudes 80 S to 84 N, longitudes -180 to 180); "
                         "polar positions need UPS, which megaevent does not support")
    number = utm.latlon_to_zone_number(lat, lon)
    return UtmZone(int(number), str(utm.latitude_to_zone_letter(lat)))


def latlon_to_utm(lat: np.ndarray, lon: np.ndarray, zone: UtmZone) -> Tuple[np.ndarray, np.ndarray]:
    """UTM easting/northing of every fix in one forced zone (NaN where lat/lon are not finite or
    lie outside UTM)."""
    import utm

    lat, lon = np.asarray(lat, np.float64), np.asarray(lon, np.float64)
    e, n = np.full(lat.shape, np.nan), np.full(lat.shape, np.nan)
    ok = _in_utm(lat, lon)
    if ok.any():
        res = utm.from_latlon(lat[ok], lon[ok], force_zone_number=zone.number, force_zone_letter=zone.letter)
        e[ok], n[ok] = res[0], res[1]
    return e, n


def ecef_to_geodetic(xyz: np.ndarray) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
    """WGS 84 latitude, longitude (degrees) and ellipsoidal height (m) of ECEF points:
    Bowring's closed form followed by two fixed-point refinements (sub-millimetre near the surface)."""
    xyz = np.atleast_2d(xyz)
    x, y, z = xyz[:, 0], xyz[:, 1], xyz[:, 2]
    lon = np.arctan2(y, x)
    p = np.hypot(x, y)
    theta = np.arctan2(z * _A, p * _B)
    lat = np.arctan2(z + _EP2 * _B * np.sin(theta) ** 3, p - _E2 * _A * np.cos(theta) ** 3)
    for _ in range(2):  # fixed-point refinement, well-defined at the poles too
        n = _A / np.sqrt(1 - _E2 * np.sin(lat) ** 2)
        lat = np.arctan2(z + _E2 * n * np.sin(lat), p)
    h = p * np.cos(lat) + z * np.sin(lat) - _A * np.sqrt(1 - _E2 * np.sin(lat) ** 2)
    return np.degrees(lat), np.degrees(lon), h


def geodetic_to_ecef(lat: np.ndarray, lon: np.ndarray, h: np.ndarray) -> np.ndarray:
    """The exact forward transform (used to check :func:`ecef_to_geodetic`)."""
    la, lo = np.radians(lat), np.radians(lon)
    n = _A / np.sqrt(1 - _E2 * np.sin(la) ** 2)
    return np.stack([(n + h) * np.cos(la) * np.cos(lo), (n + h) * np.cos(la) * np.sin(lo), (n * (1 - _E2) + h) * np.sin(la)], axis=1)


# Window times ---------------------------------------------------------------------------------

def window_times(t_start: np.ndarray, t_end: np.ndarray, convention: TimeConvention = "centre") -> np.ndarray:
    """The instant of each window at which its position is taken (float64 µs)."""
    s, e = np.asarray(t_start, np.float64), np.asarray(t_end, np.float64)
    if convention == "start":
        return s
    if convention == "end":
        return e
    if convention == "centre":
        return (s + e) / 2
    raise ValueError(f"window time convention must be one of {CONVENTIONS}, got {convention!r}")


def geotag(windows: np.ndarray, track: Track, clock: Clock = Clock(), convention: TimeConvention = "centre", *,
           outside: Outside = "error", max_gap_us: Optional[float] = None) -> np.ndarray:
    """``(K, 2)`` easting/northing of ``(K, 2)`` ``(t_start, t_end)`` windows in a recording's clock."""
    w = np.asarray(windows).reshape(-1, 2)
    return track.at(clock(window_times(w[:, 0], w[:, 1], convention)), outside=outside, max_gap_us=max_gap_us)


# Readers --------------------------------------------------------------------------------------

def _lines(source: Union[PathLike, Iterable[str]]) -> Tuple[Iterable[str], str]:
    if isinstance(source, (str, Path)) and "\n" not in str(source):
        path = Path(source)
        if not path.is_file():
            raise FileNotFoundError(f"{path}: GPS file not found")
        return path.read_text(encoding="utf-8", errors="replace").splitlines(), str(path)
    if isinstance(source, str):
        return source.splitlines(), "<text>"
    return source, "<lines>"


def read_nmea(source: Union[PathLike, Iterable[str]], *, date: Optional[_dt.date] = None, min_quality: int = 1,
              zone: Optional[UtmZone] = None) -> Track:
    """A track from NMEA 0183 sentences (a path, a text, or lines).

    Fixes come from ``GGA`` (quality ``>= min_quality``), ``RMC`` and ``GLL`` (status ``A``);
    any talker (GP, GN, GL, ...). Times are UTC µs since 1970: the date is that of the latest
    ``RMC`` before the sentence; sentences before the file's first dated ``RMC`` (receivers that
    write ``GGA`` then ``RMC`` each second) take that ``RMC``'s date, or the day before for a
    time of day more than 12 h later than the ``RMC``'s (midnight passed between them). Only a
    file without any dated ``RMC`` uses ``date``, else 1970-01-01 (then only time differences
    mean anything). A time of day that falls back by more than 12 h moves to the next day. Lines
    that do not parse, or whose checksum is wrong, are skipped; a file without any fix is an error.
    The track's ``first_sentence_us`` is the time of the first timed sentence, valid
    or not (the Brisbane clock offsets count from it)."""
    import pynmea2

    lines, name = _lines(source)
    # First pass: every timed GGA/RMC/GLL sentence as (time of day s, RMC date or None, fix or None).
    timed: list = []
    skipped = 0
    for line in lines:
        line = line.strip()
        start = line.find("$")
        if start < 0:
            continue
        try:
            msg = pynmea2.parse(line[start:])
        except (pynmea2.ParseError, ValueError, AttributeError):
            skipped += 1
            continue
        kind = getattr(msg, "sentence_type", "")
        if kind not in ("GGA", "RMC", "GLL"):
            continue
        ts = getattr(msg, "timestamp", None)
        if not isinstance(ts, _dt.time):
            continue
        stamp = getattr(msg, "datestamp", None) if kind == "RMC" else None
        stamp = stamp if isinstance(stamp, _dt.date) else None
        tod = ts.hour * 3600 + ts.minute * 60 + ts.second + ts.microsecond / 1e6
        try:
            good = int(msg.gps_qual or 0) >= min_quality if kind == "GGA" else getattr(msg, "status", "") == "A"
        except ValueError:  # a quality field that is no number: a line that does not parse
            skipped += 1
            continue
        fix: Optional[Tuple[float, float]] = None
        try:
            lat, lon = float(msg.latitude), float(msg.longitude)
        except (TypeError, ValueError):
            lat = lon = None  # type: ignore[assignment]
        if lat is not None and good and not (lat == 0.0 and lon == 0.0):
            fix = (lat, lon)
        timed.append((tod, stamp, fix))
    # Second pass: the day of each sentence.
    days: list = [None] * len(timed)
    first_dated = next((i for i, (_, stamp, _) in enumerate(timed) if stamp is not None), None)
    begin = 0 if first_dated is None else first_dated
    day = date if first_dated is None else timed[first_dated][1]
    day_shift = 0
    last_tod: Optional[float] = None
    for i in range(begin, len(timed)):
        tod, stamp, _ = timed[i]
        if stamp is not None and day != stamp:
            day, day_shift, last_tod = stamp, 0, None
        if last_tod is not None and tod < last_tod - 43_200:
            day_shift += 1  # midnight passed without an RMC saying so
        last_tod = tod
        days[i] = None if day is None else day + _dt.timedelta(days=day_shift)
    if first_dated is not None:  # sentences before the first dated RMC: back from its date
        day, later_tod = timed[first_dated][1], timed[first_dated][0]
        for i in range(first_dated - 1, -1, -1):
            tod = timed[i][0]
            if tod > later_tod + 43_200:
                day -= _dt.timedelta(days=1)  # written before midnight, the RMC after it
            later_tod = tod
            days[i] = day
    epoch = _dt.date(1970, 1, 1)
    times, lats, lons = [], [], []
    first_sentence: Optional[int] = None
    for (tod, _, fix), d in zip(timed, days):
        t_us = ((d or epoch) - epoch).days * 86_400_000_000 + int(round(tod * 1e6))
        if first_sentence is None:
            first_sentence = t_us
        if fix is not None:
            times.append(t_us)
            lats.append(fix[0])
            lons.append(fix[1])
    if not times:
        raise ValueError(f"{name}: no valid GGA/RMC/GLL fix among its NMEA sentences ({skipped} lines did not parse)")
    track = Track.from_latlon(np.array(times), np.array(lats), np.array(lons), zone, source=name)
    return replace(track, first_sentence_us=first_sentence)


def _parse_times(values: Sequence[str], time_unit: str, time_format: Optional[str], utc_offset_s: float, name: str,
                 lines: Optional[Sequence[int]] = None) -> np.ndarray:
    """µs of every time cell; ``lines`` are the file's line numbers of the cells (for messages),
    else they are counted as data rows from 1."""
    if time_unit not in _US_PER_UNIT and time_unit != "datetime":
        raise ValueError(f"time_unit must be one of {sorted(_US_PER_UNIT)} or 'datetime', got {time_unit!r}")

    def where(i: int) -> str:
        return f"line {lines[i]}" if lines is not None else f"row {i + 1}"

    for i, v in enumerate(values):
        if not v.strip():
            raise ValueError(f"{name}: the time cell of {where(i)} is empty; fill it in or delete that row")
    if time_unit in _US_PER_UNIT:
        t = np.empty(len(values), np.float64)
        for i, v in enumerate(values):
            try:
                t[i] = float(v)
            except ValueError:
                raise ValueError(f"{name}: time {v.strip()!r} ({where(i)}) is not a number in {time_unit}; "
                                 "for date-times pass time_unit='datetime'") from None
            if not np.isfinite(t[i]):
                raise ValueError(f"{name}: time {v.strip()!r} ({where(i)}) is not a finite number; fix or delete that row")
        return np.round(t * _US_PER_UNIT[time_unit] - utc_offset_s * 1e6)
    out = np.empty(len(values), np.float64)
    for i, v in enumerate(values):
        text = v.strip()
        try:
            if time_format:
                d = _dt.datetime.strptime(text, time_format)
            else:
                try:
                    d = _dt.datetime.fromisoformat(text)
                except ValueError:
                    d = _dt.datetime.strptime(text, "%Y-%m-%d_%H-%M-%S_%f")  # NYC-Event-VPR's file-name style
        except ValueError as exc:
            raise ValueError(f"{name}: cannot read time {text!r} ({where(i)}): {exc}; pass time_format=") from None
        if d.tzinfo is None:  # naive wall-clock time: read as UTC, then shift by utc_offset_s
            d = d.replace(tzinfo=_dt.timezone.utc)
        out[i] = d.timestamp() * 1e6 - utc_offset_s * 1e6
    return np.round(out)


def naive_time_us(text: str, fmt: str, utc_offset_s: float = 0.0) -> int:
    """µs of a naive wall-clock time, read as UTC shifted by ``utc_offset_s`` (the CSV rule)."""
    d = _dt.datetime.strptime(text, fmt).replace(tzinfo=_dt.timezone.utc)
    return int(round(d.timestamp() * 1e6 - utc_offset_s * 1e6))


def read_gps_csv(path: PathLike, *, time: str = "t", lat: Optional[str] = "lat", lon: Optional[str] = "lon",
                 easting: Optional[str] = None, northing: Optional[str] = None, zone: Optional[Union[UtmZone, Tuple[int, str]]] = None,
                 time_unit: str = "s", time_format: Optional[str] = None, utc_offset_s: float = 0.0,
                 valid: Optional[str] = None, delimiter: Optional[str] = None, zero_is_missing: bool = True,
                 skip_cut_last_row: bool = False) -> Track:
    """A track from a CSV file with a header row.

    ``time`` names the time column: numbers in ``time_unit`` (``s``, ``ms``, ``us``, ``ns``) or,
    with ``time_unit="datetime"``, date-times (ISO 8601, or ``time_format`` for ``strptime``).
    Positions are ``lat``/``lon`` degrees, or ``easting``/``northing`` metres with ``zone``.
    Naive date-times are read as UTC; ``utc_offset_s`` is subtracted from every time (give the
    local offset to get true UTC, or leave 0 when the recording's times use the same wall clock).
    ``valid`` names an optional column whose non-zero rows are usable (rows with empty or
    non-numeric positions are unusable, and so, with ``zero_is_missing``, are latitude 0 and
    longitude 0 together: receivers without a fix write that). An empty or non-finite time is an
    error naming the file and line (such a row cannot be placed in time), except, with
    ``skip_cut_last_row``, in the last row when it is cut short (fewer cells than the header, or a
    time that does not read: a logger stopped mid-line), which is skipped with a warning. Column names are matched
    case-insensitively; a UTF-8 byte-order mark (Excel) is ignored."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: GPS file not found")
    text = path.read_text(encoding="utf-8-sig", errors="replace")  # -sig: drops the byte-order mark Excel writes
    try:
        dialect_delim = delimiter or (csv.Sniffer().sniff(text.splitlines()[0], delimiters=",;\t ").delimiter if text.strip() else ",")
    except csv.Error:
        raise ValueError(f"{path}: cannot tell the delimiter of its header line {text.splitlines()[0][:80]!r}; pass delimiter=") from None
    reader = csv.reader(text.splitlines(), delimiter=dialect_delim, skipinitialspace=True)
    rows, row_lines = [], []
    for r in reader:
        rows.append(r)
        row_lines.append(reader.line_num)
    if not rows:
        raise ValueError(f"{path}: empty CSV")
    header = [h.strip() for h in rows[0]]
    lower = {h.lower(): i for i, h in enumerate(header)}

    def col(name: str) -> int:
        if name.lower() not in lower:
            raise ValueError(f"{path}: no column {name!r}; the header has {header}")
        return lower[name.lower()]

    kept = [k for k in range(1, len(rows)) if any(c.strip() for c in rows[k])]
    if skip_cut_last_row and kept:
        last = rows[kept[-1]]
        cell = last[col(time)] if col(time) < len(last) else ""
        try:
            cut = len(last) < len(header) or not cell.strip()
            if not cut:
                _parse_times([cell], time_unit, time_format, utc_offset_s, str(path))
        except ValueError:
            cut = True
        if cut:
            import logging

            logging.getLogger("megaevent.gps").warning("%s: the last row (line %d, %r) is cut short; skipped", path, row_lines[kept[-1]],
                                                       ",".join(last))
            kept = kept[:-1]
    body = [rows[k] for k in kept]

    def values(i: int) -> np.ndarray:
        out = np.full(len(body), np.nan)
        for k, r in enumerate(body):
            try:
                out[k] = float(r[i])
            except (IndexError, ValueError):
                pass
        return out

    t = _parse_times([r[col(time)] if col(time) < len(r) else "" for r in body], time_unit, time_format, utc_offset_s, str(path),
                     [row_lines[k] for k in kept])
    ok = None if valid is None else values(col(valid)) != 0
    if easting is not None and northing is not None:
        if zone is None:
            raise ValueError(f"{path}: easting/northing need the UTM zone (zone=(number, letter))")
        return Track.from_utm(t, values(col(easting)), values(col(northing)), zone, ok, source=str(path))
    if lat is None or lon is None:
        raise ValueError("give lat and lon column names, or easting, northing and zone")
    la, lo = values(col(lat)), values(col(lon))
    if zero_is_missing:
        fix = ~((la == 0) & (lo == 0))
        ok = fix if ok is None else ok & fix
    return Track.from_latlon(t, la, lo, zone, ok, source=str(path))


def track_from_array(array: np.ndarray, *, kind: Literal["latlon", "utm"] = "latlon", time_unit: str = "s",
                     zone: Optional[Union[UtmZone, Tuple[int, str]]] = None, source: str = "array") -> Track:
    """A track from an ``(N, 3)`` (or ``(N, 4)`` with a validity column) array of
    ``(t, lat, lon)`` or ``(t, easting, northing)`` rows, ``t`` in ``time_unit``."""
    a = np.asarray(array, np.float64)
    if a.ndim != 2 or a.shape[1] not in (3, 4):
        raise ValueError(f"GPS array must have shape (N, 3) or (N, 4), got {a.shape}")
    if time_unit not in _US_PER_UNIT:
        raise ValueError(f"time_unit must be one of {sorted(_US_PER_UNIT)}, got {time_unit!r}")
    t = a[:, 0] * _US_PER_UNIT[time_unit]
    ok = a[:, 3] != 0 if a.shape[1] == 4 else None
    if kind == "utm":
        if zone is None:
            raise ValueError("a UTM array needs zone=(number, letter)")
        return Track.from_utm(t, a[:, 1], a[:, 2], zone, ok, source)
    return Track.from_latlon(t, a[:, 1], a[:, 2], zone, ok, source)


def read_nsavp_poses(path: PathLike, zone: Optional[Union[UtmZone, Tuple[int, str]]] = None) -> Track:
    """NSAVP ``*_applanix.h5``: ``/pose_base_link/positions`` (ECEF metres, x y z) at
    ``/pose_base_link/timestamps`` (TAI ns, the clock of the event files)."""
    import h5py

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: NSAVP pose file not found")
    with h5py.File(path, "r") as f:
        if "pose_base_link" not in f:
            raise ValueError(f"{path}: no /pose_base_link group; the file holds {list(f)}")
        g = f["pose_base_link"]
        xyz = np.asarray(g["positions"][...], np.float64)
        t = np.asarray(g["timestamps"][...]).astype(np.int64) // 1000
    return Track.from_ecef(t, xyz, zone, source=str(path))


def read_track(path: PathLike, **kwargs: object) -> Track:
    """A track from a file, by extension: ``.nmea``/``.txt``/``.log`` (NMEA), ``.csv`` (see
    :func:`read_gps_csv`), ``.npy`` (see :func:`track_from_array`), ``.h5`` (NSAVP poses)."""
    p = Path(path)
    suffix = p.suffix.lower()
    if suffix in (".nmea", ".txt", ".log", ".gps"):
        return read_nmea(p, **kwargs)  # type: ignore[arg-type]
    if suffix == ".csv":
        return read_gps_csv(p, **kwargs)  # type: ignore[arg-type]
    if suffix == ".npy":
        return track_from_array(np.load(p), source=str(p), **kwargs)  # type: ignore[arg-type]
    if suffix in (".h5", ".hdf5"):
        return read_nsavp_poses(p, **kwargs)  # type: ignore[arg-type]
    raise ValueError(f"{p}: unknown GPS file type {suffix!r} (.nmea, .csv, .npy, .h5)")


def metres_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Euclidean distance between rows of ``(N, 2)`` UTM positions (same zone)."""
    return np.hypot(np.asarray(a)[:, 0] - np.asarray(b)[:, 0], np.asarray(a)[:, 1] - np.asarray(b)[:, 1])

