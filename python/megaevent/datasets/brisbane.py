"""Brisbane-Event-VPR (Fischer & Milford 2020): DAVIS346 traverses of one 8 km route.

Layout (files anywhere below the root): per traverse the event recording, either the original
ROS bag ``dvs_vpr_<date-time>.bag`` (topic ``/dvs/events``, ``dvs_msgs/EventArray``) or the
re-released HDF5 ``dvs_vpr_<date-time>.hdf5`` / ``.h5`` (timestamps in ns), the NMEA file of
the consumer camera that filmed the drive (``<date>_<time>-<name>_concat.nmea``, or
``dvs_vpr_<date-time>.nmea`` in the re-release) and, optionally, the re-release's hot-pixel list
``dvs_vpr_<date-time>_hot_pixels.txt`` (``x,y`` lines), whose pixels are dropped. The bags also
carry the DAVIS's intensity frames (``/dvs/image_raw``), which Real2Sim evaluation reads
(``RecordingRef.intensity``), from the bag even where the events come from the HDF5.

Clocks: the NMEA times count from the consumer video's first frame, which happened at ROS time
``VIDEO_BEGINNING[name]`` (seconds, from the dataset's ``correspondence-event-camera-frame-
camera.py``). An event at ROS time ``t`` is therefore at GPS time ``first NMEA sentence + (t -
video beginning)``; ``clock_offsets_s`` replaces the table (later work refined some entries by
6-11 s). Protocol (brief §7): reference Sunset 1 against the queries Daytime, Morning and
Sunrise; every 50 ms window of each traverse that the GPS covers (the others are dropped).
"""

from __future__ import annotations

from pathlib import Path
from typing import Dict, List, Mapping, Optional, Sequence

from ..gps import Clock, TimeConvention, read_nmea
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


def _optional(root: Path, name: str, dataset: str) -> Optional[Path]:
    try:
        return find_file(root, [name], dataset, "")
    except DatasetFileError:
        return None


class Brisbane(Dataset):
    name = "Brisbane-Event-VPR"
    sensor_size = SENSOR_SIZE

    def __init__(self, root: Path, traverses: Optional[Sequence[str]] = None, *, window_us: int = 50_000,
                 stride_us: Optional[int] = None, convention: TimeConvention = "centre",
                 clock_offsets_s: Optional[Mapping[str, float]] = None, prefer: str = "bag", hot_pixels: bool = True,
                 topic: str = "/dvs/events", image_topic: str = "/dvs/image_raw", max_gap_us: Optional[float] = None) -> None:
        super().__init__(root)
        wanted = list(traverses) if traverses is not None else sorted({n for pair in PROTOCOL for n in pair}, key=list(TRAVERSES).index)
        unknown = [t for t in wanted if t not in TRAVERSES]
        if unknown:
            raise ValueError(f"unknown Brisbane traverse(s) {unknown}; known: {list(TRAVERSES)}")
        self.traverses = wanted
        self.window_us, self.stride_us, self.convention = window_us, stride_us, convention
        self.video_beginning = {**VIDEO_BEGINNING, **dict(clock_offsets_s or {})}
        self.prefer, self.hot_pixels, self.topic, self.max_gap_us = prefer, hot_pixels, topic, max_gap_us
        self.image_topic = image_topic

    def files(self, traverse: str) -> Dict[str, Optional[Path]]:
        bag_id, nmea = TRAVERSES[traverse]
        exts = [".bag", ".hdf5", ".h5"] if self.prefer == "bag" else [".hdf5", ".h5", ".bag"]
        events = find_file(self.root, [bag_id + e for e in exts], self.name, f"the event recording of {traverse}")
        gps = find_file(self.root, [nmea, bag_id + ".nmea"], self.name, f"the NMEA GPS file of {traverse}")
        hot: Optional[Path] = None
        if self.hot_pixels:
            hot = _optional(self.root, bag_id + "_hot_pixels.txt", self.name)  # only the re-release ships them
        bag = events if events.suffix == ".bag" else _optional(self.root, bag_id + ".bag", self.name)  # the intensity frames
        return {"events": events, "gps": gps, "hot_pixels": hot, "bag": bag}

    def _build(self) -> Dict[str, WindowSet]:
        files = {t: self.files(t) for t in self.traverses}
        zone, tracks = shared_zone([read_nmea(files[t]["gps"]) for t in self.traverses])  # type: ignore[arg-type]
        sets: Dict[str, WindowSet] = {}
        for traverse, track in zip(self.traverses, tracks):
            f = files[traverse]
            opts: Dict[str, object] = {}
            if f["events"].suffix == ".bag":  # type: ignore[union-attr]
                opts["topic"] = self.topic
            else:
                opts["time_unit"] = "ns"
            if f["hot_pixels"] is not None:
                opts["hot_pixels"] = f["hot_pixels"]
            intensity = {"path": f["bag"], "topic": self.image_topic,
                         "missing": f"Real2Sim reads the intensity frames ({self.image_topic}) of the traverse's ROS bag "
                                    f"{TRAVERSES[traverse][0]}.bag, which is not below {self.root} (the HDF5 and parquet "
                                    "re-releases carry events only)"}
            ref = RecordingRef(f["events"], traverse, SENSOR_SIZE, opts, intensity)  # type: ignore[arg-type]
            assert track is not None
            clock = Clock(offset_us=float(track.first_sentence_us) - self.video_beginning[traverse] * 1e6)
            with ref.open() as rec:
                rng = rec.time_range()
            first, last = (None, None) if rng is None else rng
            part = tile(0, first, last, self.window_us, self.stride_us, track, clock, self.convention, max_gap_us=self.max_gap_us)
            sets[traverse] = assemble(traverse, [ref], [part], zone, self.convention,
                                      {"clock_offset_us": clock.offset_us, "video_beginning_s": self.video_beginning[traverse]})
        return sets

    def pairs(self) -> List[Pair]:
        sets = self.window_sets()
        return [Pair(f"{r}-vs-{q}", sets[r], sets[q]) for r, q in PROTOCOL if r in sets and q in sets]
