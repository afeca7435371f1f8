"""``megaevent frames``: export the windows of a recording or a dataset as PNG or ``.npz`` frames.

    megaevent frames drive.raw out/ --sensor-size 1280 720 --gps drive_gps.csv
    megaevent frames ~/data/brisbane out/ --dataset brisbane --representation accumulate

Writes ``OUT/<set>/<frame>.png`` (or ``.npz``) and ``OUT/<set>/frames.csv`` with the columns
``frame, recording, t_start, t_end, events, easting, northing`` (µs in the recording's clock;
UTM metres at the window time of ``--convention``, empty where no GPS covers the window), plus
``OUT/manifest.json`` (representation, window, convention, UTM zone, sets and pairs).
PNG shows uint8 RGB frames (accumulate, countmask) as they are; other representations are
written as a preview, their channels side by side in grey (``--format npz`` keeps the values).

Each frame file appears atomically; ``manifest.json`` is written last, so an OUT with a manifest
holds a complete export. An OUT that already holds an export (a ``manifest.json``, or a set folder
with ``frames.csv`` or the ``frames.csv.part`` of an interrupted run) is refused unless
``--overwrite`` is given; ``--overwrite`` first deletes that export (the frame files its
``frames.csv``/``frames.csv.part`` list, those files and the manifest) and leaves every other
file in OUT alone.
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import os
import sys
from pathlib import Path
from typing import Dict, List, Optional, Tuple

import numpy as np

NAME = "frames"
HELP = "export 50 ms event frames (PNG or .npz) with positions from a recording or a dataset folder"
EPILOG = ("Writes OUT/<set>/<frame>.png (or .npz), OUT/<set>/frames.csv and, last, OUT/manifest.json: an OUT with a "
          "manifest holds a complete export. An OUT that already holds an export (manifest.json, or a set folder with "
          "frames.csv or an interrupted run's frames.csv.part) is refused unless --overwrite is given; --overwrite "
          "first deletes that export (the frame files its frames.csv/frames.csv.part list, those CSVs and the "
          "manifest) and never touches other files in OUT.")
CSV_NAME, PART_NAME, MANIFEST_NAME = "frames.csv", "frames.csv.part", "manifest.json"
FRAME_EXTS = ("png", "npz")


def _positive_int(text: str) -> int:
    """argparse type: a whole number >= 1."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"invalid int value: {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be a positive whole number (>= 1), got {value}")
    return value


def add_arguments(p: argparse.ArgumentParser) -> None:
    from ..frames import REPRESENTATIONS

    p.epilog = EPILOG
    p.add_argument("input", metavar="RECORDING_OR_DATASET", help="an event file, or a dataset folder")
    p.add_argument("out", metavar="OUT", help="output folder")
    p.add_argument("--overwrite", action="store_true",
                   help="replace an export already in OUT: delete the frame files its frames.csv lists, its CSVs and manifest first")
    p.add_argument("--representation", "-r", default="accumulate", choices=REPRESENTATIONS)
    p.add_argument("--format", "-f", default="png", choices=["png", "npz"], help="frame file format (default: %(default)s)")
    p.add_argument("--window-ms", type=float, default=50.0, help="window length (default: %(default)s)")
    p.add_argument("--stride-ms", type=float, default=None, help="window step (default: the window length)")
    p.add_argument("--keep-partial", action="store_true", help="keep the trailing partial window of a recording")
    p.add_argument("--sensor-size", type=int, nargs=2, metavar=("W", "H"), help="needed where the file states none")
    p.add_argument("--time-unit", choices=["s", "ms", "us", "ns"], help="timestamp unit of HDF5 event files (overrides the file)")
    p.add_argument("--hot-pixels", action="store_true", help="drop hot pixels (global mask over each recording)")
    p.add_argument("--hot-pixel-std", type=float, default=3.0)
    p.add_argument("--dataset", default=None, help="dataset adapter for a folder: auto, brisbane, nsavp, nyc, springfield, generic")
    p.add_argument("--sets", default=None, help="comma-separated window sets to export (default: all)")
    p.add_argument("--gps", default=None, help="GPS file for a single recording (.nmea, .csv, .npy, NSAVP .h5)")
    p.add_argument("--gps-time", default="t", help="CSV time column (default: %(default)s)")
    p.add_argument("--gps-time-unit", default="s", help="CSV time unit: s, ms, us, ns or datetime (default: %(default)s)")
    p.add_argument("--gps-lat", default="lat")
    p.add_argument("--gps-lon", default="lon")
    p.add_argument("--clock-offset-s", type=float, default=0.0, help="GPS time = recording time + this offset (seconds)")
    p.add_argument("--convention", default="centre", choices=["start", "centre", "end"], help="window time of a position")
    p.add_argument("--limit", type=_positive_int, default=None, help="export at most this many frames per set (>= 1)")
    p.add_argument("--batch-size", type=_positive_int, default=None, help="windows rendered per kernel call, >= 1 (default: by frame size)")
    p.add_argument("--percentile", type=float, default=99.0)
    p.add_argument("--bins", type=_positive_int, default=5, help="voxel time bins, >= 1 (default: %(default)s)")
    p.add_argument("--max-window-ms", type=float, default=30.0)
    p.add_argument("--tau-us", type=float, default=5_000.0)
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def preview(frame: np.ndarray, representation: str) -> np.ndarray:
    """A uint8 image of any frame: RGB frames as they are, channels side by side otherwise."""
    if frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3:
        return frame
    chans = frame.astype(np.float64)
    if representation == "voxel":
        scale = float(np.abs(chans).max()) or 1.0
        img = 127.5 + 127.5 * chans / scale
    elif representation == "histogram":
        img = 255.0 * chans / (float(chans.max()) or 1.0)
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


def _single(args: argparse.Namespace):  # type: ignore[no-untyped-def]
    """A one-recording window set, positioned from ``--gps`` where given."""
    from ..datasets.base import RecordingRef, assemble, tile
    from ..gps import Clock, read_track
    from ..io import EventRecording

    path = Path(args.input)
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
    return {ws.name: ws}, [], size


def _out_error(out: Path, exc: OSError) -> int:
    reason = "exists and is not a directory" if isinstance(exc, FileExistsError) and out.exists() and not out.is_dir() \
        else (exc.strerror or str(exc))
    print(f"megaevent frames: error: {out}: {reason}", file=sys.stderr)
    return 2


def run(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from ..png import encode_png, write_atomic

    src = Path(args.input)
    if not src.exists():
        print(f"megaevent frames: {src} does not exist", file=sys.stderr)
        return 2
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        print(f"megaevent frames: error: {out}: exists and is not a directory", file=sys.stderr)
        return 2
    try:
        manifest_path, _, old_sets = _previous_export(out)
    except OSError as exc:
        return _out_error(out, exc)
    if (manifest_path is not None or old_sets) and not args.overwrite:
        found = [MANIFEST_NAME] if manifest_path is not None else []
        found += [f"{name}/{c.name}" for name, csvs in old_sets.items() for c in csvs]
        shown = ", ".join(found[:4]) + (", ..." if len(found) > 4 else "")
        print(f"megaevent frames: error: {out}: already holds a frames export ({shown}); "
              f"pass --overwrite to replace it, or choose another OUT", file=sys.stderr)
        return 2
    try:
        if src.is_dir():
            from ..datasets import open_dataset

            kw = {}
            name = args.dataset or "auto"
            from ..datasets import detect

            chosen = detect(src) if name == "auto" else name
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
                print("megaevent frames: --dataset needs a folder", file=sys.stderr)
                return 2
            sets, pairs, size = _single(args)
    except (FileNotFoundError, ValueError) as exc:
        hint = " (on the command line: --sensor-size W H)" if "pass sensor_size" in str(exc) else ""
        print(f"megaevent frames: {exc}{hint}", file=sys.stderr)
        return 1
    chosen_sets = list(sets) if args.sets is None else [s.strip() for s in args.sets.split(",") if s.strip()]
    unknown = [s for s in chosen_sets if s not in sets]
    if unknown:
        print(f"megaevent frames: unknown set(s) {unknown}; this input has {list(sets)}", file=sys.stderr)
        return 2
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        return _out_error(out, exc)
    if args.overwrite:
        try:
            _remove_previous_export(out)
        except OSError as exc:
            print(f"megaevent frames: error: {out}: cannot remove the previous export: {exc}", file=sys.stderr)
            return 1
    render_kw = dict(percentile=args.percentile, bins=args.bins, max_window_ms=args.max_window_ms, tau_us=args.tau_us,
                     batch_size=args.batch_size)
    if args.hot_pixels:
        render_kw.update(hot_pixel_filter=True, hot_pixel_std=args.hot_pixel_std)
    total = sum(len(sets[s]) if args.limit is None else min(args.limit, len(sets[s])) for s in chosen_sets)
    manifest: Dict[str, object] = {
        "input": str(src), "representation": args.representation, "format": args.format, "window_ms": args.window_ms,
        "stride_ms": args.stride_ms, "convention": args.convention, "sensor_size": list(size) if size else None,
        "hot_pixel_filter": bool(args.hot_pixels), "pairs": [dict(name=n, reference=r, query=q) for n, r, q in pairs], "sets": {},
    }
    header = ["frame", "recording", "t_start", "t_end", "events", "easting", "northing"]
    written = 0
    try:
        with tqdm(total=total, unit="frame", disable=args.no_progress, file=sys.stderr) as bar:
            for sname in chosen_sets:
                ws = sets[sname]
                folder = out / sname
                folder.mkdir(parents=True, exist_ok=True)
                names = ws.recording_names()
                n_rows = len(ws) if args.limit is None else min(args.limit, len(ws))
                rows_out: List[List[str]] = []
                # frames.csv.part is a journal: a batch's rows are flushed to it before its frame
                # files are written, so it lists every frame file an interrupted run may have left
                # (which --overwrite then removes). frames.csv, sorted, replaces it at the end.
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
                                write_atomic(folder / f"{row:06d}.png", encode_png(preview(frame, args.representation)))
                            else:
                                buf = io.BytesIO()
                                np.savez(buf, frame=frame, t_start=batch.t_start[k], t_end=batch.t_end[k], events=batch.n_events[k])
                                write_atomic(folder / f"{row:06d}.npz", buf.getvalue())
                        rows_out.extend(batch_rows)
                        bar.update(len(rows))
                        written += len(rows)
                rows_out.sort(key=lambda r: int(r[0]))
                text = io.StringIO(newline="")
                cw = csv.writer(text)
                cw.writerow(header)
                cw.writerows(rows_out)
                write_atomic(folder / CSV_NAME, text.getvalue().encode())
                (folder / PART_NAME).unlink()
                manifest["sets"][sname] = {"frames": len(rows_out), "recordings": len(ws.recordings), "dropped_without_gps": ws.dropped,  # type: ignore[index]
                                           "zone": str(ws.zone) if ws.zone else None, **{k: v for k, v in ws.meta.items() if np.isscalar(v)}}
        # last: a complete manifest means a complete export
        write_atomic(out / MANIFEST_NAME, json.dumps(manifest, indent=2).encode())
    except (FileNotFoundError, ValueError, OSError) as exc:
        print(f"\nmegaevent frames: {exc}", file=sys.stderr)
        return 1
    print(f"wrote {written} {args.representation} frames ({args.format}) in {len(chosen_sets)} set(s) to {out}/", file=sys.stderr)
    return 0
