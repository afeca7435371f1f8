"""``megaevent frames``: export the windows of a recording or a dataset as PNG or ``.npz`` frames.

    megaevent frames drive.raw out/ --gps drive_gps.csv
    megaevent frames ~/data/brisbane out/ --dataset brisbane --representation accumulate

What it writes, the input formats, the PNG layout of each representation and the exit status
are in its ``--help`` (:func:`_epilog`).
"""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path
from typing import Dict, List, Optional, Tuple

import numpy as np

from ..frame_export import CHANNELS, FRAME_EXTS, ExportFailed, ExportRefused, check_out, export
from ._args import positive_float, positive_int

NAME = "frames"
HELP = "export 50 ms event frames (PNG or .npz) with positions from a recording or a dataset folder"
EXIT_STATUS = ("Exit status: 0 the export is complete; 1 the input could not be exported (a file that cannot be read "
               "or needs --sensor-size or --time-unit, a wrong sensor size, a failed write); 2 bad arguments or paths (a "
               "missing input, an OUT that is no folder or holds an export, an unknown set, an input that gives no window "
               "with these options); 130 interrupted.")


def _formats() -> str:
    from ..io.sources import FORMATS

    rows = [f"  {' '.join(exts):<15} {name}; size: {size}; time: {unit}" for name, exts, size, unit in FORMATS]
    return "Input formats (given: --sensor-size W H, --time-unit U):\n" + "\n".join(rows)


def _layouts() -> str:
    import textwrap

    from ..datasets import LAYOUTS

    rows = [textwrap.fill(f"{name}: {text}", 100, initial_indent="  ", subsequent_indent="    ", break_on_hyphens=False,
                          break_long_words=False) for name, text in LAYOUTS]
    return "Dataset folders (--dataset NAME, or auto: chosen by the files present):\n" + "\n".join(rows)


def _epilog() -> str:
    import textwrap

    def para(text: str) -> str:
        return textwrap.fill(text, 100, break_on_hyphens=False)  # paths stay whole

    return "\n\n".join([
        para("Writes OUT/<set>/<frame>.png (or .npz), OUT/<set>/frames.csv (frame, recording, t_start, t_end in µs, "
             "events, easting, northing: UTM metres at the --convention time, empty where no GPS covers the window) "
             "and, last, OUT/manifest.json: an OUT with a manifest holds a complete export. An OUT that already holds "
             "an export (manifest.json, or a set folder with frames.csv or an interrupted run's frames.csv.part) is "
             "refused unless --overwrite is given. --overwrite writes the new export beside the old one, in "
             "OUT/.megaevent-frames.new, and only once it is complete replaces the old one: deletes its frame files (those "
             "its frames.csv/frames.csv.part list), those CSVs and its manifest, and moves the new one in; it never touches "
             "other files in OUT. Until then the old export stays as it was: a run that fails or is interrupted leaves it "
             "(and the disk needs room for both), and a replacement cut short is finished by the next run into OUT. A run "
             "that fails before writing a frame leaves nothing behind. One run writes into an OUT at a time: it holds "
             "a lock (OUT/.megaevent-frames.lock, removed at the end) and a second run into the same OUT fails at once "
             "with exit status 2, naming the first one's pid."),
        para("Windows are [t_start, t_end), from the first event; a trailing window that would run past the last event "
             "is dropped unless --keep-partial, and manifest.json counts the events after the last window of each set "
             "(events_after_last_window)."),
        para("PNG shows accumulate and countmask frames as they are. The other representations are written as a grey "
             "preview, their channels side by side: " + "; ".join(f"{k}: {v}" for k, v in CHANNELS.items())
             + ". --format npz keeps their values."),
        _formats(),
        _layouts(),
        para(EXIT_STATUS),
    ])


def add_arguments(p: argparse.ArgumentParser) -> None:
    from ..datasets import ADAPTERS
    from ..frames import REPRESENTATIONS

    p.formatter_class = argparse.RawDescriptionHelpFormatter
    p.epilog = _epilog()
    p.add_argument("input", metavar="RECORDING_OR_DATASET", help="an event file (see Input formats), or a dataset folder")
    p.add_argument("out", metavar="OUT", help="output folder")
    p.add_argument("--overwrite", action="store_true",
                   help="replace an export already in OUT: the new one is written beside it and, once complete, takes the "
                        "place of the frame files its frames.csv lists, its CSVs and manifest")
    p.add_argument("--representation", "-r", default="accumulate", choices=REPRESENTATIONS, help="frame representation (default: %(default)s)")
    p.add_argument("--format", "-f", default="png", choices=list(FRAME_EXTS), help="frame file format (default: %(default)s)")
    p.add_argument("--window-ms", type=positive_float, default=50.0, help="window length in ms (default: %(default)s)")
    p.add_argument("--stride-ms", type=positive_float, default=None, help="window step in ms (default: the window length)")
    p.add_argument("--keep-partial", action="store_true", help="also export the trailing window that runs past the last event")
    p.add_argument("--sensor-size", type=int, nargs=2, metavar=("W", "H"),
                   help="sensor width and height, for a file that states none (default: the file's)")
    p.add_argument("--time-unit", choices=["s", "ms", "us", "ns"],
                   help="timestamp unit: required for text/CSV events, overrides an HDF5 file's (default: the file's)")
    p.add_argument("--hot-pixels", action="store_true", help="drop hot pixels (global mask over each recording)")
    p.add_argument("--hot-pixel-std", type=float, default=3.0,
                   help="with --hot-pixels: drop pixels above mean + this many std of the event counts (default: %(default)s)")
    p.add_argument("--dataset", default=None, choices=["auto", *ADAPTERS],
                   help="dataset adapter for a folder (default: auto, chosen by the files present)")
    p.add_argument("--sets", default=None,
                   help="comma-separated window sets to export: Brisbane traverses, NSAVP sequences (only these are then needed), "
                        "or database,queries (default: all present)")
    p.add_argument("--sessions", default=None, help="NYC: comma-separated session folders sensor_data_<date-time> to read (default: all)")
    p.add_argument("--sweeps", default=None, help="Springfield: comma-separated query sweeps of day, dawn, night (default: day,dawn)")
    p.add_argument("--camera", default=None, choices=["left", "right"], help="NSAVP: which DVXplorer (default: left)")
    p.add_argument("--clock", default=None, choices=["video", "utc"],
                   help="Brisbane event-to-GPS clock: video (GPS = first NMEA sentence + event time - the video beginning, the "
                        "dataset's) or utc (GPS = event time; give the fitted offsets) (default: video)")
    p.add_argument("--clock-offsets", default=None, metavar="NAME=S,...",
                   help="Brisbane: seconds added per traverse to the event time before the GPS is looked up, e.g. "
                        "sunset1=1.5,daytime=-2 (default: 0)")
    p.add_argument("--gps", default=None, help="GPS file for a single recording: .nmea, .csv, .npy, NSAVP .h5 (default: none)")
    p.add_argument("--gps-time", default="t", help="CSV time column (default: %(default)s)")
    p.add_argument("--gps-time-unit", default="s", help="CSV time unit: s, ms, us, ns or datetime (default: %(default)s)")
    p.add_argument("--gps-lat", default="lat", help="CSV latitude column (default: %(default)s)")
    p.add_argument("--gps-lon", default="lon", help="CSV longitude column (default: %(default)s)")
    p.add_argument("--clock-offset-s", type=float, default=0.0, help="GPS time = recording time + this offset in s (default: %(default)s)")
    p.add_argument("--convention", default="centre", choices=["start", "centre", "end"],
                   help="the time of a window its position is taken at (default: %(default)s)")
    p.add_argument("--limit", type=positive_int, default=None, help="export at most this many frames per set, >= 1 (default: all)")
    p.add_argument("--batch-size", type=positive_int, default=None, help="windows rendered per kernel call, >= 1 (default: by frame size)")
    p.add_argument("--percentile", type=float, default=99.0,
                   help="accumulate, countmask and the histogram preview: the count percentile that saturates (default: %(default)s)")
    p.add_argument("--bins", type=positive_int, default=5, help="voxel time bins, >= 1 (default: %(default)s)")
    p.add_argument("--max-window-ms", type=float, default=30.0, help="timesurface: the longest of its windows in ms (default: %(default)s)")
    p.add_argument("--tau-us", type=float, default=5_000.0, help="exp_timesurface: decay time in µs (default: %(default)s)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar (default: a bar on a terminal only)")


class _BadArgument(Exception):
    """An option that does not fit the input (exit status 2)."""


def _single(args: argparse.Namespace):  # type: ignore[no-untyped-def]
    """A one-recording window set, positioned from ``--gps`` where given; and the recording's
    ``(first, last)`` timestamps (None without events)."""
    from ..datasets.base import RecordingRef, assemble, tile
    from ..gps import Clock, read_track
    from ..io import EventRecording
    from ..io.sources import TIME_UNIT_SUFFIXES

    path = Path(args.input)
    if args.time_unit and path.suffix.lower() not in TIME_UNIT_SUFFIXES:
        raise _BadArgument(f"--time-unit applies to text and HDF5 files, and Parquet ({', '.join(TIME_UNIT_SUFFIXES)}); {path.suffix or 'this'} "
                           "files give their times in µs")
    opts = {"time_unit": args.time_unit} if args.time_unit else {}
    with EventRecording(path, args.sensor_size, **opts) as rec:
        rng, size = rec.time_range(), rec.sensor_size
    track = None
    if args.gps:
        gps_kw = {}
        if Path(args.gps).suffix.lower() == ".csv":
            gps_kw = dict(time=args.gps_time, time_unit=args.gps_time_unit, lat=args.gps_lat, lon=args.gps_lon)
        track = read_track(args.gps, **gps_kw)
    ref = RecordingRef(path, path.name, size, opts)
    first, last = (None, None) if rng is None else rng
    part = list(tile(0, first, last, int(args.window_ms * 1000), None if args.stride_ms is None else int(args.stride_ms * 1000),
                     None, Clock(), args.convention, keep_partial=args.keep_partial))
    if track is not None:  # keep every window; uncovered ones get empty positions
        from ..gps import geotag

        pos = geotag(np.stack([part[1], part[2]], 1), track, Clock(offset_us=args.clock_offset_s * 1e6), args.convention, outside="nan")
        part[3], part[4] = pos[:, 0], pos[:, 1]
    ws = assemble(path.stem, [ref], [tuple(part)], None if track is None else track.zone, args.convention)
    return {ws.name: ws}, [], size, rng


def _no_window(src: Path, args: argparse.Namespace, rng: Optional[Tuple[int, int]], single: bool) -> str:
    """Why an input gives no window, and what to pass instead."""
    if not single:
        return (f"{src}: the chosen sets hold no window (every recording is shorter than one {args.window_ms:g} ms window, "
                "or no GPS covers it); pass a shorter --window-ms")
    if rng is None:
        return f"{src}: the recording holds no events, so no window"
    span_ms = (rng[1] - rng[0] + 1) / 1000
    return (f"{src}: the recording spans {span_ms:.3g} ms (first to last event), less than one {args.window_ms:g} ms window; "
            f"pass --keep-partial to export that partial window, or a --window-ms of at most {span_ms:.3g}")


def _cli_words(message: str) -> str:
    """A library message with its remedies named as this command's options."""
    from ..io.errors import PASS_SENSOR_SIZE, PASS_TIME_UNIT

    return message.replace(PASS_SENSOR_SIZE, "pass --sensor-size W H").replace(PASS_TIME_UNIT, "pass --time-unit s, ms, us or ns")


def _note(text: str) -> None:
    print(f"megaevent frames: note: {text}", file=sys.stderr)


class _Notes(logging.Handler):
    """The library's warnings (a sensor size assumed from a RAW plugin), as notes of this command on stderr."""

    def emit(self, record: logging.LogRecord) -> None:
        _note(_cli_words(record.getMessage()))


def _error(message: str, code: int) -> int:
    print(f"megaevent frames: error: {_cli_words(message)}", file=sys.stderr)
    return code


def run(args: argparse.Namespace) -> int:
    notes, logger = _Notes(logging.WARNING), logging.getLogger("megaevent")
    logger.addHandler(notes)
    try:
        return _run(args)
    finally:
        logger.removeHandler(notes)


def _split(text: Optional[str]) -> Optional[List[str]]:
    return None if text is None else [s.strip() for s in text.split(",") if s.strip()]


def dataset_selection(args: argparse.Namespace, name: str) -> Dict[str, object]:
    """The adapter keywords of ``--sets``, ``--sessions``, ``--sweeps``, ``--camera``, ``--clock``
    and ``--clock-offsets`` (a :class:`DatasetOptionError` for one that does not apply to ``name``)."""
    from ..datasets import DatasetOptionError, parse_offsets, selection_options

    sweeps = _split(getattr(args, "sweeps", None))
    if sweeps is not None:
        bad = [w for w in sweeps if w not in ("day", "dawn", "night")]
        if bad:
            raise DatasetOptionError(f"--sweeps: unknown sweep(s) {bad}; Springfield's are day, dawn, night")
    offsets = getattr(args, "clock_offsets", None)
    return selection_options(name, _split(getattr(args, "sets", None)), clock=getattr(args, "clock", None),
                             offsets_s=None if offsets is None else parse_offsets(offsets), camera=getattr(args, "camera", None),
                             sessions=_split(getattr(args, "sessions", None)), sweeps=None if sweeps is None else tuple(sweeps))


def _run(args: argparse.Namespace) -> int:
    from .. import frames as _frames
    from ..datasets.base import DatasetOptionError

    src = Path(args.input)
    if not src.exists():
        return _error(f"{src} does not exist", 2)
    try:
        _frames._representation(args.representation, args.percentile, args.max_window_ms, args.bins, args.tau_us)
    except ValueError as exc:
        return _error(str(exc), 2)
    out = Path(args.out)
    try:
        check_out(out, args.overwrite, _note)
    except ExportRefused as exc:
        return _error(str(exc), 2)
    except ExportFailed as exc:  # a replacement left half moved that cannot be finished
        return _error(str(exc), 1)
    rng = None
    try:
        if src.is_dir():
            from ..datasets import detect, open_dataset

            if args.time_unit:
                raise _BadArgument("--time-unit applies to a single recording; a dataset adapter knows its files' units")
            chosen = detect(src) if (args.dataset or "auto") == "auto" else args.dataset
            kw = dataset_selection(args, chosen)
            if chosen in ("brisbane", "nsavp", "generic"):
                kw["window_us"] = int(args.window_ms * 1000)
                if args.stride_ms is not None:
                    kw["stride_us"] = int(args.stride_ms * 1000)
                kw["convention"] = args.convention
            elif chosen in ("nyc", "springfield"):
                kw["window_us"] = int(args.window_ms * 1000)
            if chosen == "generic" and args.sensor_size:
                kw["sensor_size"] = tuple(args.sensor_size)
            ds = open_dataset(src, chosen, **kw)
            sets = ds.window_sets()
            try:
                pairs = [(p.name, p.reference.name, p.query.name) for p in ds.pairs()]
            except ValueError as exc:  # splits without a reference/query pair: export them, pair nothing
                _note(f"no reference/query pair: {exc}")
                pairs = []
            size = ds.sensor_size
        else:
            if args.dataset:
                raise _BadArgument("--dataset needs a folder")
            given = [f for f, v in (("--sessions", args.sessions), ("--sweeps", args.sweeps), ("--camera", args.camera),
                                    ("--clock", args.clock), ("--clock-offsets", args.clock_offsets)) if v is not None]
            if given:
                raise _BadArgument(f"{', '.join(given)} appl{'ies' if len(given) == 1 else 'y'} to a dataset folder; {src} is one "
                                   "recording (its GPS clock is --clock-offset-s)")
            sets, pairs, size, rng = _single(args)
    except (_BadArgument, DatasetOptionError) as exc:
        return _error(str(exc), 2)
    except (ValueError, OSError) as exc:  # FileNotFoundError, RecordingError and DatasetFileError among them
        return _error(str(exc), 1)
    chosen_sets = list(sets) if args.sets is None else [s.strip() for s in args.sets.split(",") if s.strip()]
    unknown = [s for s in chosen_sets if s not in sets]
    if unknown:
        return _error(f"unknown set(s) {unknown}; this input has {list(sets)}", 2)
    counts = {s: len(sets[s]) if args.limit is None else min(args.limit, len(sets[s])) for s in chosen_sets}
    total = sum(counts.values())
    if total == 0:  # before OUT is touched: nothing is written, nothing blocks the corrected rerun
        return _error(_no_window(src, args, rng, not src.is_dir()), 2)
    if args.format == "png" and args.representation in CHANNELS:
        _note(f"{args.representation} PNGs are grey previews, channels side by side ({CHANNELS[args.representation]}); "
              "--format npz keeps the values")
    render = dict(percentile=args.percentile, bins=args.bins, max_window_ms=args.max_window_ms, tau_us=args.tau_us,
                  batch_size=args.batch_size)
    if args.hot_pixels:
        render.update(hot_pixel_filter=True, hot_pixel_std=args.hot_pixel_std)
    head = {"input": str(src), "representation": args.representation, "format": args.format, "window_ms": args.window_ms,
            "stride_ms": args.stride_ms, "keep_partial": bool(args.keep_partial), "convention": args.convention,
            "sensor_size": list(size) if size else None, "hot_pixel_filter": bool(args.hot_pixels),
            "pairs": [dict(name=n, reference=r, query=q) for n, r, q in pairs]}
    try:
        written = export(out, sets, counts, representation=args.representation, fmt=args.format, render=render, manifest=head,
                         overwrite=args.overwrite, progress=not args.no_progress and sys.stderr.isatty(),
                         partial_hint=not src.is_dir() and not args.keep_partial, note=_note)
    except ExportRefused as exc:
        return _error(str(exc), 2)
    except (ExportFailed, ValueError) as exc:
        return _error(str(exc), 1)
    print(f"wrote {written} {args.representation} frames ({args.format}) in {len(chosen_sets)} set(s) to {out}/", file=sys.stderr)
    return 0
