"""Brisbane-Event-VPR (Fischer & Milford 2020): DAVIS346 traverses of one 8 km route.

Layouts read (files anywhere below the root; per traverse the first recording found in the
order of ``prefer``):

- Zenodo (the original): ``dvs_vpr_<date-time>.bag`` (topic ``/dvs/events``,
  ``dvs_msgs/EventArray``; also ``/dvs/image_raw``) and ``<date>_<time>-<name>_concat.nmea``;
- HuggingFace: ``dvs_vpr_<date-time>_no_hot_pixels_nobursts_denoised.parquet`` (columns ``t, x,
  y, p``, ``t`` absolute µs; five traverses, no night) with ``dvs_vpr_<date-time>.nmea``, and the
  HDF5 re-release ``dvs_vpr_<date-time>.hdf5`` (ns) with ``dvs_vpr_<date-time>_hot_pixels.txt``;
- Event-LAB (which the MegaEvent authors' code reads): ``<name>/<name>.hdf5``,
  ``<name>_hot_pixels.txt``, ``<name>_ground_truth.nmea``.

A hot-pixel list (``x,y`` lines) is applied to the bag and HDF5 events; the Parquet events had
theirs removed already. The bags also carry the DAVIS's intensity frames (``/dvs/image_raw``),
which Real2Sim evaluation reads (``RecordingRef.intensity``), from the bag even where the events
come from another file. ``traverses`` picks any of the six; by default every traverse whose
event recording is present is read, so a partial download works.

Clocks (``clock``): the bag clock and the GPS clock differ, and two conventions are in use.

- ``"video"`` (the default): the dataset authors' correspondence. The NMEA times count from the
  consumer video's first frame, which happened at ROS time ``VIDEO_BEGINNING[name]`` (s, from
  the dataset's ``correspondence-event-camera-frame-camera.py``), so an event at ROS time ``t``
  is at GPS time ``first NMEA sentence + (t - video beginning)``. ``clock_offsets_s`` (alias
  ``video_beginning_s``) replaces entries of that table (``sparse-event-vpr`` puts some 0-11 s
  later).
- ``"utc"``: the MegaEvent authors' reading: the NMEA times are UTC and so is the ROS clock, up to
  a per-traverse offset they fit (``calibrate_brisbane_clock.py``, up to 7 s); their numbers are
  not shipped here, give them as ``offsets_s``.

In both, ``offsets_s[name]`` (s, default 0) is added to the event time before the GPS is looked
up. The default is ``"video"``: it is the dataset's own documented mapping and needs no number
the user must supply; ``"utc"`` without the fitted offsets assumes the two clocks agree. Every
set's ``meta`` records the convention and the offsets, and the export manifest and evaluation
report carry them. Protocol (``docs/protocols.md``): reference Sunset 1 against the queries Daytime, Morning
and Sunrise (the pairs whose traverses are read); every 50 ms window that the GPS covers.
"""

from __future__ import annotations

from pathlib import Path
from typing import Dict, List, Mapping, Optional, Sequence, Tuple

from ..gps import Clock, TimeConvention, Track, read_nmea
from .base import Dataset, DatasetFileError, Pair, RecordingRef, WindowSet, assemble, find_file, shared_zone, tile

TRAVERSES = {
    "sunset1": ("dvs_vpr_2020-04-21-17-03-03", "20200421_170039-sunset1_concat.nmea"),
    "sunset2": ("dvs_vpr_2020-04-22-17-24-21", "20200422_172431-sunset2_concat.nmea"),
    "daytime": ("dvs_vpr_2020-04-24-15-12-03", "20200424_151015-daytime_concat.nmea"),
    "night": ("dvs_vpr_2020-04-27-18-13-29", "20200427_181204-night_concat.nmea"),
    "morning": ("dvs_vpr_2020-04-28-09-14-11", "20200428_091154-morning_concat.nmea"),
    "sunrise": ("dvs_vpr_2020-04-29-06-20-23", "20200429_061912-sunrise_concat.nmea"),
}

#: ROS time (s) of the consumer video's first frame, per traverse (the GPS clock's zero).
VIDEO_BEGINNING = {
    "sunset1": 1587452582.35, "sunset2": 1587540271.65, "daytime": 1587705130.80,
    "morning": 1588029265.73, "sunrise": 1588105232.91, "night": 1587975221.10,
}

PROTOCOL = (("sunset1", "daytime"), ("sunset1", "morning"), ("sunset1", "sunrise"))
SENSOR_SIZE = (346, 260)


CLOCKS = ("video", "utc")
PARQUET_SUFFIX = "_no_hot_pixels_nobursts_denoised.parquet"


def _names(traverse: str, prefer: str) -> Dict[str, List[str]]:
    """File names of a traverse in every layout, in order of preference."""
    bag_id, nmea = TRAVERSES[traverse]
    kinds = {"bag": [bag_id + ".bag"], "hdf5": [bag_id + ".hdf5", bag_id + ".h5", f"{traverse}.hdf5", f"{traverse}.h5"],
             "parquet": [bag_id + PARQUET_SUFFIX]}
    order = {"bag": ("bag", "hdf5", "parquet"), "hdf5": ("hdf5", "parquet", "bag"), "parquet": ("parquet", "hdf5", "bag")}[prefer]
    return {"events": [n for k in order for n in kinds[k]], "gps": [nmea, bag_id + ".nmea", f"{traverse}_ground_truth.nmea"],
            "hot_pixels": [bag_id + "_hot_pixels.txt", f"{traverse}_hot_pixels.txt"], "bag": kinds["bag"]}


class Brisbane(Dataset):
    name = "Brisbane-Event-VPR"
    sensor_size = SENSOR_SIZE

    def __init__(self, root: Path, traverses: Optional[Sequence[str]] = None, *, window_us: int = 50_000,
                 stride_us: Optional[int] = None, convention: TimeConvention = "centre", clock: str = "video",
                 offsets_s: Optional[Mapping[str, float]] = None, clock_offsets_s: Optional[Mapping[str, float]] = None,
                 video_beginning_s: Optional[Mapping[str, float]] = None, prefer: str = "bag", hot_pixels: bool = True,
                 topic: str = "/dvs/events", image_topic: str = "/dvs/image_raw", max_gap_us: Optional[float] = None) -> None:
        super().__init__(root)
        if clock not in CLOCKS:
            raise ValueError(f"Brisbane clock convention must be one of {CLOCKS}, got {clock!r}")
        if prefer not in ("bag", "hdf5", "parquet"):
            raise ValueError(f"prefer must be 'bag', 'hdf5' or 'parquet', got {prefer!r}")
        for what, table in (("traverse(s)", traverses or []), ("offsets_s traverse(s)", offsets_s or {}),
                            ("video-beginning traverse(s)", {**dict(clock_offsets_s or {}), **dict(video_beginning_s or {})})):
            unknown = [t for t in table if t not in TRAVERSES]
            if unknown:
                raise ValueError(f"unknown Brisbane {what} {unknown}; known: {list(TRAVERSES)}")
        self.window_us, self.stride_us, self.convention = window_us, stride_us, convention
        self.clock, self.offsets_s = clock, {t: float(v) for t, v in dict(offsets_s or {}).items()}
        self.video_beginning = {**VIDEO_BEGINNING, **dict(clock_offsets_s or {}), **dict(video_beginning_s or {})}
        self.prefer, self.hot_pixels, self.topic, self.max_gap_us = prefer, hot_pixels, topic, max_gap_us
        self.image_topic = image_topic
        self._files: Optional[Dict[str, Path]] = None
        self.traverses = list(traverses) if traverses is not None else self.present()
        if not self.traverses:
            wanted = "; ".join(f"{t}: {' or '.join(_names(t, prefer)['events'])}" for t in TRAVERSES)
            raise DatasetFileError(f"{self.name}: no traverse's event recording below {self.root}; expected one of {wanted}")

    def _find(self, names: Sequence[str]) -> Optional[Path]:
        """The first of ``names`` below the root (the shallowest copy of a name), from one walk of the tree."""
        if self._files is None:
            found: Dict[str, Path] = {}
            for p in sorted(self.root.rglob("*"), key=lambda q: (len(q.parts), str(q))):
                if p.name not in found and p.is_file():
                    found[p.name] = p
            self._files = found
        return next((self._files[n] for n in names if n in self._files), None)

    def present(self) -> List[str]:
        """The traverses whose event recording is below the root, in the dataset's order."""
        return [t for t in TRAVERSES if self._find(_names(t, self.prefer)["events"]) is not None]

    def files(self, traverse: str) -> Dict[str, Optional[Path]]:
        names = _names(traverse, self.prefer)
        out: Dict[str, Optional[Path]] = {k: self._find(v) for k, v in names.items()}
        for key, what in (("events", f"the event recording of {traverse}"), ("gps", f"the NMEA GPS file of {traverse}")):
            if out[key] is None:
                out[key] = find_file(self.root, names[key], self.name, what)  # raises, naming every accepted name
        if not self.hot_pixels or out["events"].suffix == ".parquet":  # type: ignore[union-attr]
            out["hot_pixels"] = None  # the Parquet release already dropped them
        return out

    def _clock(self, traverse: str, track: Track) -> Tuple[Clock, Dict[str, object]]:
        extra_us = self.offsets_s.get(traverse, 0.0) * 1e6
        meta: Dict[str, object] = {"clock": self.clock, "clock_user_offset_s": self.offsets_s.get(traverse, 0.0)}
        if self.clock == "video":
            offset = float(track.first_sentence_us) - self.video_beginning[traverse] * 1e6 + extra_us
            meta["video_beginning_s"] = self.video_beginning[traverse]
        else:
            offset = extra_us
        meta["clock_offset_us"] = offset
        return Clock(offset_us=offset), meta

    def _build(self) -> Dict[str, WindowSet]:
        files = {t: self.files(t) for t in self.traverses}
        zone, tracks = shared_zone([read_nmea(files[t]["gps"]) for t in self.traverses])  # type: ignore[arg-type]
        sets: Dict[str, WindowSet] = {}
        for traverse, track in zip(self.traverses, tracks):
            f = files[traverse]
            events: Path = f["events"]  # type: ignore[assignment]
            opts: Dict[str, object] = {}
            if events.suffix == ".bag":
                opts["topic"] = self.topic
            elif events.suffix in (".hdf5", ".h5"):
                opts["time_unit"] = "ns"
            if f["hot_pixels"] is not None:
                opts["hot_pixels"] = f["hot_pixels"]
            intensity = {"path": f["bag"], "topic": self.image_topic,
                         "missing": f"Real2Sim reads the intensity frames ({self.image_topic}) of the traverse's ROS bag "
                                    f"{TRAVERSES[traverse][0]}.bag, which is not below {self.root} (the HDF5 and parquet "
                                    "re-releases carry events only)"}
            ref = RecordingRef(events, traverse, SENSOR_SIZE, opts, intensity)
            assert track is not None
            clock, meta = self._clock(traverse, track)
            with ref.open() as rec:
                rng = rec.time_range()
            first, last = (None, None) if rng is None else rng
            part = tile(0, first, last, self.window_us, self.stride_us, track, clock, self.convention, max_gap_us=self.max_gap_us)
            meta.update({"events_file": events.name, "gps_file": f["gps"].name,  # type: ignore[union-attr]
                         "hot_pixels_file": None if f["hot_pixels"] is None else f["hot_pixels"].name})  # type: ignore[union-attr]
            sets[traverse] = assemble(traverse, [ref], [part], zone, self.convention, meta)
        return sets

    def pairs(self) -> List[Pair]:
        sets = self.window_sets()
        return [Pair(f"{r}-vs-{q}", sets[r], sets[q]) for r, q in PROTOCOL if r in sets and q in sets]
