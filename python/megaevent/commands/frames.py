"""``megaevent frames``: export the windows of a recording or a dataset as PNG or ``.npz`` frames.

    megaevent frames drive.raw out/ --gps drive_gps.csv
    megaevent frames ~/data/brisbane out/ --dataset brisbane --representation accumulate

What it writes, the input formats, the PNG layout of each representation and the exit status
are in its ``--help`` (:func:`_epilog`).
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import logging
import os
import sys
from pathlib import Path
from typing import Dict, List, Optional, Tuple

import numpy as np

from .. import _lock
from ._args import positive_float, positive_int

NAME = "frames"
HELP = "export 50 ms event frames (PNG or .npz) with positions from a recording or a dataset folder"
CSV_NAME, PART_NAME, MANIFEST_NAME = "frames.csv", "frames.csv.part", "manifest.json"
# Held (flock) by the run writing into OUT, removed when it ends: one run per OUT at a time.
LOCK_NAME = ".megaevent-frames.lock"
FRAME_EXTS = ("png", "npz")
#: What each channel of a multi-channel representation holds, left to right in its PNG preview.
CHANNELS = {"histogram": "ON | OFF counts, 0 black, the --percentile of the non-zero counts white",
            "timesurface": "10 time surfaces, OFF first, 0 black, 1 white",
            "voxel": "the --bins time bins, 0 mid-grey, + brighter, - darker",
            "exp_timesurface": "ON | OFF, 0 black, 1 white"}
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
        return textwrap.fill(text, 100)

    return "\n\n".join([
        para("Writes OUT/<set>/<frame>.png (or .npz), OUT/<set>/frames.csv (frame, recording, t_start, t_end in µs, "
             "events, easting, northing: UTM metres at the --convention time, empty where no GPS covers the window) "
             "and, last, OUT/manifest.json: an OUT with a manifest holds a complete export. An OUT that already holds "
             "an export (manifest.json, or a set folder with frames.csv or an interrupted run's frames.csv.part) is "
             "refused unless --overwrite is given; --overwrite first deletes that export (the frame files its "
             "frames.csv/frames.csv.part list, those CSVs and the manifest) and never touches other files in OUT. A run "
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
                   help="replace an export already in OUT: delete the frame files its frames.csv lists, its CSVs and manifest first")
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


def preview(frame: np.ndarray, representation: str, percentile: float = 99.0) -> np.ndarray:
    """A uint8 image of any frame: RGB frames as they are, channels side by side otherwise
    (scaled as :data:`CHANNELS` says)."""
    if frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3:
        return frame
    chans = frame.astype(np.float64)
    if representation == "voxel":
        scale = float(np.abs(chans).max()) or 1.0
        img = 127.5 + 127.5 * chans / scale
    elif representation == "histogram":
        active = chans[chans > 0]
        img = 255.0 * chans / (float(np.percentile(active, percentile)) if len(active) else 1.0)
    else:
        img = 255.0 * np.clip(chans, 0, 1)
    return np.ascontiguousarray(np.concatenate(list(img), axis=1).clip(0, 255).astype(np.uint8))


def _cell(v: float) -> str:
    return "" if not np.isfinite(v) else f"{v:.3f}"


def _frame_numbers(path: Path) -> List[int]:
    """The ``frame`` column of a frames.csv (or of the journal ``frames.csv.part``); rows
    that are not a frame number (the header, a torn last line) are skipped."""
    out: List[int] = []
    with open(path, newline="") as f:
        for rec in csv.reader(f):
            if rec and rec[0].isdigit():
                out.append(int(rec[0]))
    return out


def _previous_export(out: Path) -> Tuple[Optional[Path], Optional[str], Dict[str, List[Path]]]:
    """The export already in ``out``: its manifest (or None), the frame format the manifest
    names (or None) and, per set folder, the CSVs
    (``frames.csv``, ``frames.csv.part``) that list its frames. Set folders are the manifest's
    sets plus any direct subfolder holding one of those CSVs; names that are not a plain folder
    name are ignored, so a manifest cannot point outside ``out``."""
    manifest = out / MANIFEST_NAME
    names = set()
    fmt = None
    if manifest.is_file():
        try:
            data = json.loads(manifest.read_text())
            names.update(k for k in (data.get("sets") or {}) if isinstance(k, str))
            fmt = data.get("format")
        except (OSError, ValueError, AttributeError):
            pass
    if out.is_dir():
        names.update(d.name for d in out.iterdir() if d.is_dir() and ((d / CSV_NAME).is_file() or (d / PART_NAME).is_file()))
    sets: Dict[str, List[Path]] = {}
    for name in sorted(names):
        if not name or name in (".", "..") or "/" in name or os.sep in name or (os.altsep and os.altsep in name):
            continue
        folder = out / name
        if folder.is_symlink() or folder.resolve().parent != out.resolve():  # a link may lead to another export
            continue
        csvs = [out / name / f for f in (CSV_NAME, PART_NAME) if (out / name / f).is_file()]
        if csvs:
            sets[name] = csvs
    return (manifest if manifest.is_file() else None), (fmt if isinstance(fmt, str) else None), sets


def _remove_previous_export(out: Path) -> int:
    """Deletes the export in ``out``: the manifest first (so a half-removed export never looks
    complete), then per set the frame files the CSVs list (``NNNNNN.png``/``.npz``, in the
    manifest's format where it names one, and temporaries ``write_atomic`` left for them), then
    the CSVs. Returns the number of frame files removed."""
    manifest, fmt, sets = _previous_export(out)
    exts = (fmt,) if fmt in FRAME_EXTS else FRAME_EXTS
    if manifest is not None:
        manifest.unlink()
    removed = 0
    for name, csvs in sets.items():
        folder = out / name
        numbers = sorted({n for c in csvs for n in _frame_numbers(c)})
        for n in numbers:
            for ext in exts:
                f = folder / f"{n:06d}.{ext}"
                if f.is_file() and not f.is_symlink():
                    f.unlink()
                    removed += 1
                for tmp in folder.glob(f".{n:06d}.{ext}.*.part"):
                    if tmp.is_file() and not tmp.is_symlink():
                        tmp.unlink()
        for c in csvs:
            c.unlink(missing_ok=True)
        for tmp in folder.glob(f".{CSV_NAME}.*.part"):
            if tmp.is_file() and not tmp.is_symlink():
                tmp.unlink()
    for tmp in out.glob(f".{MANIFEST_NAME}.*.part"):
        if tmp.is_file() and not tmp.is_symlink():
            tmp.unlink()
    return removed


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


def _events_after(ws, rows: np.ndarray) -> int:  # type: ignore[no-untyped-def]
    """Events (before hot-pixel filtering) of the set's recordings at or after the end of each
    one's last window among ``rows``: all of a recording without one. Read span by span."""
    from ..io.sources import _END

    total = 0
    for r, ref in enumerate(ws.recordings):
        mine = rows[ws.recording[rows] == r]
        with ref.open() as rec:
            rng = rec.time_range()
            if rng is None:
                continue
            first, last = rng
            t = first if not len(mine) else max(first, int(ws.t_end[mine].max()))
            step = max(1, int((last - first + 1) * 4_000_000 / max(1, rec.n_events or 1)))  # ~4 M events a read
            while t <= last:
                total += len(rec.source.read(t, min(t + step, _END)))
                t += step
    return total


def _cli_words(message: str) -> str:
    """A library message with its remedies named as this command's options."""
    from ..io.errors import PASS_SENSOR_SIZE, PASS_TIME_UNIT

    return message.replace(PASS_SENSOR_SIZE, "pass --sensor-size W H").replace(PASS_TIME_UNIT, "pass --time-unit s, ms, us or ns")


class _Notes(logging.Handler):
    """The library's warnings (a sensor size assumed from a RAW plugin), as notes of this command on stderr."""

    def emit(self, record: logging.LogRecord) -> None:
        print(f"megaevent frames: note: {_cli_words(record.getMessage())}", file=sys.stderr)


def _out_error(out: Path, exc: OSError) -> int:
    reason = "exists and is not a directory" if isinstance(exc, FileExistsError) and out.exists() and not out.is_dir() \
        else (exc.strerror or str(exc))
    print(f"megaevent frames: error: {out}: {reason}", file=sys.stderr)
    return 2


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
    if out.exists() and not out.is_dir():
        return _error(f"{out}: exists and is not a directory", 2)
    try:
        manifest_path, _, old_sets = _previous_export(out)
    except OSError as exc:
        return _out_error(out, exc)
    if (manifest_path is not None or old_sets) and not args.overwrite:
        found = [MANIFEST_NAME] if manifest_path is not None else []
        found += [f"{name}/{c.name}" for name, csvs in old_sets.items() for c in csvs]
        shown = ", ".join(found[:4]) + (", ..." if len(found) > 4 else "")
        return _error(f"{out}: already holds a frames export ({shown}); pass --overwrite to replace it, or choose another OUT", 2)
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
                print(f"megaevent frames: note: no reference/query pair: {exc}", file=sys.stderr)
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
        print(f"megaevent frames: note: {args.representation} PNGs are grey previews, channels side by side "
              f"({CHANNELS[args.representation]}); --format npz keeps the values", file=sys.stderr)
    made: List[Path] = []  # what this run created, in order: undone if it fails before writing a frame
    if not out.exists():
        made.append(out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        return _out_error(out, exc)
    held = _lock.exclusive(out / LOCK_NAME)
    try:
        held.__enter__()
    except _lock.Busy as exc:
        _undo(made)
        return _error(f"{out}: another megaevent frames run is writing into it (pid {exc.holder}); wait for it to finish, "
                      "or choose another OUT", 2)
    except OSError as exc:
        _undo(made)
        return _out_error(out, exc)
    try:
        return _export(args, src, out, sets, pairs, size, chosen_sets, counts, total, made)
    finally:
        held.__exit__(None, None, None)
        if made and made[0] == out:  # a run that wrote nothing leaves no OUT behind (the lock file kept it)
            _undo(made[:1])


def _export(args, src, out, sets, pairs, size, chosen_sets, counts, total, made) -> int:  # type: ignore[no-untyped-def]
    """Writes the export into ``out`` while this run holds its lock."""
    from tqdm import tqdm

    from .._atomic import write_atomic
    from .._core import encode_png

    if not args.overwrite:
        # Checked again under the lock: a run that held it may have finished an export since.
        try:
            manifest_path, _, old_sets = _previous_export(out)
        except OSError as exc:
            return _out_error(out, exc)
        if manifest_path is not None or old_sets:
            _undo(made[1:] if made and made[0] == out else made)
            return _error(f"{out}: already holds a frames export (written by a run that finished meanwhile); pass --overwrite "
                          "to replace it, or choose another OUT", 2)
    if args.overwrite:
        try:
            _remove_previous_export(out)
        except OSError as exc:
            return _error(f"{out}: cannot remove the previous export: {exc}", 1)
    render_kw = dict(percentile=args.percentile, bins=args.bins, max_window_ms=args.max_window_ms, tau_us=args.tau_us,
                     batch_size=args.batch_size)
    if args.hot_pixels:
        render_kw.update(hot_pixel_filter=True, hot_pixel_std=args.hot_pixel_std)
    manifest: Dict[str, object] = {
        "input": str(src), "representation": args.representation, "format": args.format, "window_ms": args.window_ms,
        "stride_ms": args.stride_ms, "keep_partial": bool(args.keep_partial), "convention": args.convention,
        "sensor_size": list(size) if size else None, "hot_pixel_filter": bool(args.hot_pixels),
        "pairs": [dict(name=n, reference=r, query=q) for n, r, q in pairs], "sets": {},
    }
    header = ["frame", "recording", "t_start", "t_end", "events", "easting", "northing"]
    written = 0  # frame files
    try:
        with tqdm(total=total, unit="frame", disable=args.no_progress or not sys.stderr.isatty(), file=sys.stderr) as bar:
            for sname in chosen_sets:
                ws = sets[sname]
                folder = out / sname
                if not folder.exists():
                    made.append(folder)
                folder.mkdir(parents=True, exist_ok=True)
                names = ws.recording_names()
                n_rows = counts[sname]
                rows_out: List[List[str]] = []
                # frames.csv.part is a journal: a batch's rows are flushed to it before its frame
                # files are written, so it lists every frame file an interrupted run may have left
                # (which --overwrite then removes). frames.csv, sorted, replaces it at the end.
                made.append(folder / PART_NAME)
                with open(folder / PART_NAME, "w", newline="") as fcsv:
                    w = csv.writer(fcsv)
                    w.writerow(header)
                    fcsv.flush()
                    for batch, rows in ws.iter_frames(args.representation, limit=n_rows, **render_kw):
                        batch_rows = [[str(row), str(names[row]), str(int(batch.t_start[k])), str(int(batch.t_end[k])),
                                       str(int(batch.n_events[k])), _cell(ws.easting[row]), _cell(ws.northing[row])]
                                      for k, row in enumerate(rows)]
                        w.writerows(batch_rows)
                        fcsv.flush()
                        for k, row in enumerate(rows):
                            frame = batch.frames[k]
                            if args.format == "png":
                                write_atomic(folder / f"{row:06d}.png", encode_png(preview(frame, args.representation, args.percentile)))
                            else:
                                buf = io.BytesIO()
                                np.savez(buf, frame=frame, t_start=batch.t_start[k], t_end=batch.t_end[k], events=batch.n_events[k])
                                write_atomic(folder / f"{row:06d}.npz", buf.getvalue())
                            written += 1
                        rows_out.extend(batch_rows)
                        bar.update(len(rows))
                rows_out.sort(key=lambda r: int(r[0]))
                text = io.StringIO(newline="")
                cw = csv.writer(text)
                cw.writerow(header)
                cw.writerows(rows_out)
                made.append(folder / CSV_NAME)
                write_atomic(folder / CSV_NAME, text.getvalue().encode())
                (folder / PART_NAME).unlink()
                # Events in no frame: after the last window (a dropped partial window, windows without
                # GPS); not counted for a --limit export, which stops early on purpose.
                after = None if n_rows < len(ws) else _events_after(ws, np.arange(n_rows))
                if after:
                    hint = "" if src.is_dir() or args.keep_partial else "; --keep-partial exports the partial window"
                    print(f"megaevent frames: note: {after:,} event{'s' * (after > 1)} after the last window of {sname} in no frame{hint}",
                          file=sys.stderr)
                if not n_rows:
                    print(f"megaevent frames: note: set {sname} has no window", file=sys.stderr)
                manifest["sets"][sname] = {"frames": len(rows_out), "recordings": len(ws.recordings), "dropped_without_gps": ws.dropped,  # type: ignore[index]
                                           "events_after_last_window": after,
                                           "zone": str(ws.zone) if ws.zone else None, **{k: v for k, v in ws.meta.items() if np.isscalar(v)}}
        # last: a complete manifest means a complete export
        write_atomic(out / MANIFEST_NAME, json.dumps(manifest, indent=2).encode())
    except BaseException as exc:
        if not written:
            _undo(made)
        if isinstance(exc, OSError):  # disk full, file too large, read-only: say where, and what a rerun needs
            rerun = "rerun to export" if not written else "the frames written are whole; rerun with --overwrite to redo the export"
            return _error(f"{exc.filename or out}: cannot write: {exc.strerror or exc} ({rerun})", 1)
        if isinstance(exc, ValueError):
            return _error(str(exc), 1)
        raise
    print(f"wrote {written} {args.representation} frames ({args.format}) in {len(chosen_sets)} set(s) to {out}/", file=sys.stderr)
    return 0


def _undo(made: List[Path]) -> None:
    """Removes what a run created (files, then folders left empty), newest first: a run that
    wrote no frame leaves nothing that would block the next one."""
    for path in reversed(made):
        try:
            if path.is_dir():
                path.rmdir()  # only when empty
            else:
                path.unlink(missing_ok=True)
        except OSError:
            pass
