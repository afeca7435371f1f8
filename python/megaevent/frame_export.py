"""Window sets written as frame files: the layout of a ``megaevent frames`` export, and what keeps
an export whole while it is written, interrupted or replaced.

An export in ``OUT`` is ``OUT/<set>/NNNNNN.png`` (or ``.npz``), ``OUT/<set>/frames.csv`` and,
written last, ``OUT/manifest.json``: an OUT with a manifest holds a complete export. While a set
is written, ``frames.csv.part`` journals it: a batch's rows are flushed to it before its frame
files are written, so it lists every frame file an interrupted run may have left.

Replacing an export (``overwrite``) writes the new one beside it, in ``OUT/.megaevent-frames.new``,
and moves it into place only once its manifest is written there: until then the old export is
untouched, and a run that fails, is interrupted or is killed leaves it as it was (its partial new
export is removed on the way out, or by the next run). The move is journaled by that staged
manifest: a move cut short is finished by the next run into OUT, so OUT always holds the old
export or a complete new one. One run writes into an OUT at a time (a lock, :mod:`megaevent._lock`).
"""

from __future__ import annotations

import csv
import io
import json
import logging
import os
import shutil
import sys
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Callable, Dict, Iterator, List, Mapping, Optional, Tuple

import numpy as np

from . import _core, _lock
from ._checks import PERCENTILE

CSV_NAME, PART_NAME, MANIFEST_NAME = "frames.csv", "frames.csv.part", "manifest.json"
# Held (flock) by the run writing into OUT, removed when it ends: one run per OUT at a time.
LOCK_NAME = ".megaevent-frames.lock"
_TEMP = _core.temp_suffix()  # of _atomic's temporaries, swept when a set is replaced
#: Where an overwrite writes the new export until it is complete.
STAGING_NAME = ".megaevent-frames.new"
#: The replaced export's manifest, moved into the staging folder while the new export moves in.
REPLACED_NAME = "replaced-manifest.json"
FRAME_EXTS = ("png", "npz")
HEADER = ["frame", "recording", "t_start", "t_end", "events", "easting", "northing"]
#: What each channel of a multi-channel representation holds, left to right in its PNG preview.
CHANNELS = {"histogram": "ON | OFF counts, 0 black, the --percentile of the non-zero counts white",
            "timesurface": "10 time surfaces, OFF first, 0 black, 1 white",
            "voxel": "the --bins time bins, 0 mid-grey, + brighter, - darker",
            "exp_timesurface": "ON | OFF, 0 black, 1 white"}

Note = Callable[[str], None]


class ExportRefused(Exception):
    """OUT cannot take the export: no folder, holding an export, or in use by another run."""


class ExportFailed(Exception):
    """The export could not be written; the message says what OUT holds now."""


def _log_note(text: str) -> None:
    logging.getLogger("megaevent").warning(text)


def preview(frame: np.ndarray, representation: str, percentile: float = PERCENTILE) -> np.ndarray:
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


# --- what OUT holds ---------------------------------------------------------------------------

def _frame_numbers(path: Path) -> List[int]:
    """The ``frame`` column of a frames.csv (or of the journal ``frames.csv.part``); rows
    that are not a frame number (the header, a torn last line) are skipped."""
    out: List[int] = []
    with open(path, newline="") as f:
        for rec in csv.reader(f):
            if rec and rec[0].isdigit():
                out.append(int(rec[0]))
    return out


def _read_manifest(path: Path) -> Tuple[List[str], Optional[str]]:
    """The set names and the frame format a manifest names (none where it cannot be read)."""
    try:
        data = json.loads(path.read_text())
        names = [k for k in (data.get("sets") or {}) if isinstance(k, str)]
        fmt = data.get("format")
    except (OSError, ValueError, AttributeError):
        return [], None
    return names, (fmt if isinstance(fmt, str) else None)


def _plain_name(out: Path, name: str) -> bool:
    """Whether ``name`` is a folder directly in ``out`` (not a link), so a manifest cannot point outside it."""
    if not name or name in (".", "..") or "/" in name or os.sep in name or (os.altsep and os.altsep in name):
        return False
    folder = out / name
    return not folder.is_symlink() and folder.resolve().parent == out.resolve()  # a link may lead to another export


def previous_export(out: Path, manifest: Optional[Path] = None) -> Tuple[Optional[Path], Optional[str], Dict[str, List[Path]]]:
    """The export already in ``out``: its manifest (``manifest``, by default ``out/manifest.json``,
    or None), the frame format the manifest names (or None) and, per set folder, the CSVs
    (``frames.csv``, ``frames.csv.part``) that list its frames. Set folders are the manifest's
    sets plus any direct subfolder holding one of those CSVs; names that are not a plain folder
    name are ignored, so a manifest cannot point outside ``out``."""
    manifest = out / MANIFEST_NAME if manifest is None else manifest
    names, fmt = _read_manifest(manifest) if manifest.is_file() else ([], None)
    found = set(names)
    if out.is_dir():
        found.update(d.name for d in out.iterdir() if d.is_dir() and ((d / CSV_NAME).is_file() or (d / PART_NAME).is_file()))
    sets: Dict[str, List[Path]] = {}
    for name in sorted(found):
        if not _plain_name(out, name):
            continue
        csvs = [out / name / f for f in (CSV_NAME, PART_NAME) if (out / name / f).is_file()]
        if csvs:
            sets[name] = csvs
    return (manifest if manifest.is_file() else None), fmt, sets


def check_out(out: Path, overwrite: bool, note: Note = _log_note) -> None:
    """Refuses (:class:`ExportRefused`) an ``out`` that is not a folder, or that holds an export
    when ``overwrite`` is not given. A replacement an interrupted run left half moved is
    finished first: it is a complete export."""
    if out.exists() and not out.is_dir():
        raise ExportRefused(f"{out}: exists and is not a directory")
    try:
        if (out / STAGING_NAME / MANIFEST_NAME).is_file():
            with _locked(out):
                _recover(out, note)
        manifest, _, sets = previous_export(out)
    except OSError as exc:
        raise ExportRefused(_out_reason(out, exc)) from None
    if (manifest is not None or sets) and not overwrite:
        found = [MANIFEST_NAME] if manifest is not None else []
        found += [f"{name}/{c.name}" for name, csvs in sets.items() for c in csvs]
        shown = ", ".join(found[:4]) + (", ..." if len(found) > 4 else "")
        raise ExportRefused(f"{out}: already holds a frames export ({shown}); pass --overwrite to replace it, or choose another OUT")


def _out_reason(out: Path, exc: OSError) -> str:
    reason = "exists and is not a directory" if isinstance(exc, FileExistsError) and out.exists() and not out.is_dir() \
        else (exc.strerror or str(exc))
    return f"{out}: {reason}"


@contextmanager
def _locked(out: Path) -> Iterator[None]:
    try:
        with _lock.exclusive(out / LOCK_NAME):
            yield
    except _lock.Busy as exc:
        raise ExportRefused(f"{out}: another megaevent frames run is writing into it (pid {exc.holder}); wait for it to finish, "
                            "or choose another OUT") from None


# --- replacing an export ----------------------------------------------------------------------

def _remove_set(folder: Path, csvs: List[Path], exts: Tuple[str, ...]) -> None:
    """Deletes the frame files ``csvs`` list in ``folder`` (and temporaries ``write_atomic`` left
    for them), then the CSVs: never a file they do not name."""
    for n in sorted({n for c in csvs for n in _frame_numbers(c)}):
        for ext in exts:
            f = folder / f"{n:06d}.{ext}"
            if f.is_file() and not f.is_symlink():
                f.unlink()
            for tmp in folder.glob(f".{n:06d}.{ext}.*{_TEMP}"):
                if tmp.is_file() and not tmp.is_symlink():
                    tmp.unlink()
    for c in csvs:
        c.unlink(missing_ok=True)
    for tmp in folder.glob(f".{CSV_NAME}.*{_TEMP}"):
        if tmp.is_file() and not tmp.is_symlink():
            tmp.unlink()


def _commit(out: Path) -> None:
    """Moves the complete export staged in ``out/STAGING_NAME`` into ``out`` in place of the one
    there (:class:`ExportFailed` where a step fails: the next run finishes it)."""
    try:
        _move_in(out)
    except OSError as exc:
        raise ExportFailed(f"{out}: the new export is complete in {out / STAGING_NAME}, but moving it into place failed ({exc}); "
                           f"rerun megaevent frames into {out} to finish") from None


def _move_in(out: Path) -> None:
    """:func:`_commit`. Every step can be repeated, so a commit cut short is finished by running
    it again: the replaced manifest is moved aside first (OUT no longer looks complete), then per
    set the old frames and CSVs go (a set whose staged ``frames.csv`` is still staged has not
    moved in yet), the new frames move in and, last in each set, its ``frames.csv``; the
    manifest last."""
    stage = out / STAGING_NAME
    new_names, new_fmt = _read_manifest(stage / MANIFEST_NAME)
    new_names = [n for n in new_names if _plain_name(stage, n)]
    replaced = stage / REPLACED_NAME
    if (out / MANIFEST_NAME).is_file():
        os.replace(out / MANIFEST_NAME, replaced)
    _, old_fmt, old_sets = previous_export(out, replaced)
    exts = (old_fmt,) if old_fmt in FRAME_EXTS else FRAME_EXTS
    for name, csvs in old_sets.items():
        if name not in new_names or (stage / name / CSV_NAME).is_file():
            _remove_set(out / name, csvs, exts)  # type: ignore[arg-type]
    for tmp in out.glob(f".{MANIFEST_NAME}.*{_TEMP}"):
        if tmp.is_file() and not tmp.is_symlink():
            tmp.unlink()
    for name in new_names:
        src, dst = stage / name, out / name
        if not (src / CSV_NAME).is_file():
            continue  # moved in already
        dst.mkdir(exist_ok=True)
        for n in _frame_numbers(src / CSV_NAME):
            frame = src / f"{n:06d}.{new_fmt}"
            if frame.is_file():
                os.replace(frame, dst / frame.name)
        os.replace(src / CSV_NAME, dst / CSV_NAME)
    os.replace(stage / MANIFEST_NAME, out / MANIFEST_NAME)
    shutil.rmtree(stage, ignore_errors=True)


def _recover(out: Path, note: Note) -> None:
    """What a killed run left in the staging folder: a complete export is moved into place, a
    partial one removed (the export it was to replace is untouched)."""
    stage = out / STAGING_NAME
    if stage.is_symlink() or (stage.exists() and not stage.is_dir()):
        raise ExportRefused(f"{stage}: is not the folder megaevent frames stages an export in; remove it")
    if not stage.exists():
        return
    if (stage / MANIFEST_NAME).is_file():
        _commit(out)
        note(f"finished replacing the export in {out}: an interrupted --overwrite run had written the new one whole")
    else:
        shutil.rmtree(stage)


# --- writing ----------------------------------------------------------------------------------

def _cell(v: float) -> str:
    return "" if not np.isfinite(v) else f"{v:.3f}"


def _events_after(ws, rows: np.ndarray) -> int:  # type: ignore[no-untyped-def]
    """Events (before hot-pixel filtering) of the set's recordings at or after the end of each
    one's last window among ``rows``: all of a recording without one. Read span by span."""
    from .io.base import _END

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


def export(out: Path, sets: Mapping[str, Any], counts: Mapping[str, int], *, representation: str, fmt: str,
           render: Dict[str, Any], manifest: Dict[str, Any], overwrite: bool = False, progress: bool = False,
           partial_hint: bool = False, note: Note = _log_note) -> int:
    """Writes the first ``counts[name]`` frames of each window set ``sets[name]``, in the order
    of ``counts``, into ``out``: ``representation`` rendered with the ``render`` keywords of
    :meth:`~megaevent.datasets.WindowSet.iter_frames` (``percentile`` among them), as ``fmt``
    (``png``: :func:`preview`; ``npz``: the values). ``manifest`` is the head of
    ``manifest.json``; its ``sets`` are added. An export already in ``out`` is replaced with
    ``overwrite`` (see the module docstring), else refused. ``partial_hint``: the note on events
    after the last window names ``--keep-partial``. Returns the number of frame files written.
    Raises :class:`ExportRefused` (nothing was written), :class:`ExportFailed` (a write failed)
    or the ValueError of a recording."""
    run = _Run(out, sets, counts, representation, fmt, render, manifest, progress, partial_hint, note)
    if not out.exists():
        run.made.append(out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ExportRefused(_out_reason(out, exc)) from None
    held = _locked(out)
    try:
        held.__enter__()
    except ExportRefused:
        _undo(run.made)
        raise
    except OSError as exc:
        _undo(run.made)
        raise ExportRefused(_out_reason(out, exc)) from None
    try:
        run.locked(overwrite)
    finally:
        held.__exit__(None, None, None)
        if run.made and run.made[0] == out:  # a run that wrote nothing leaves no OUT behind (the lock file kept it)
            _undo(run.made[:1])
    return run.written


class _Run:
    """One :func:`export`: what it created (``made``, in order) and the frame files it wrote."""

    def __init__(self, out, sets, counts, representation, fmt, render, head, progress, partial_hint, note) -> None:  # type: ignore[no-untyped-def]
        self.out, self.sets, self.counts, self.representation, self.fmt = out, sets, counts, representation, fmt
        self.render, self.head, self.progress, self.partial_hint, self.note = render, head, progress, partial_hint, note
        self.made: List[Path] = []
        self.written = 0

    def locked(self, overwrite: bool) -> None:
        """The export, while this run holds the lock of OUT."""
        out, made = self.out, self.made
        try:
            _recover(out, self.note)
            old_manifest, _, old_sets = previous_export(out)
        except OSError as exc:
            raise ExportRefused(_out_reason(out, exc)) from None
        if (old_manifest is not None or old_sets) and not overwrite:
            # Checked again under the lock: a run that held it may have finished an export since.
            _undo(made[1:] if made and made[0] == out else made)
            raise ExportRefused(f"{out}: already holds a frames export (written by a run that finished meanwhile); pass --overwrite "
                                "to replace it, or choose another OUT")
        stage = out / STAGING_NAME if old_manifest is not None or old_sets else None
        try:
            if stage is not None:
                stage.mkdir()
            self.write(stage or out)
        except BaseException as exc:
            if stage is not None:  # the export it was to replace is untouched
                shutil.rmtree(stage, ignore_errors=True)
            elif not self.written:
                _undo(made)
            if isinstance(exc, OSError):  # disk full, file too large, read-only: say where, and what a rerun needs
                if stage is not None:
                    rerun = f"the export in {out} is as it was; rerun with --overwrite to replace it"
                elif not self.written:
                    rerun = "rerun to export"
                else:
                    rerun = "the frames written are whole; rerun with --overwrite to redo the export"
                raise ExportFailed(f"{exc.filename or out}: cannot write: {exc.strerror or exc} ({rerun})") from None
            raise
        if stage is not None:
            _commit(out)

    def write(self, root: Path) -> None:
        """Writes the sets and, last, the manifest into ``root``."""
        from tqdm import tqdm

        from ._atomic import write_atomic
        from ._core import encode_png

        manifest: Dict[str, Any] = {**self.head, "sets": {}}
        with tqdm(total=sum(self.counts.values()), unit="frame", disable=not self.progress, file=sys.stderr) as bar:
            for sname, n_rows in self.counts.items():
                ws = self.sets[sname]
                folder = root / sname
                if not folder.exists():
                    self.made.append(folder)
                folder.mkdir(parents=True, exist_ok=True)
                names = ws.recording_names()
                rows_out: List[List[str]] = []
                self.made.append(folder / PART_NAME)
                with open(folder / PART_NAME, "w", newline="") as fcsv:
                    w = csv.writer(fcsv)
                    w.writerow(HEADER)
                    fcsv.flush()
                    for batch, rows in ws.iter_frames(self.representation, limit=n_rows, **self.render):
                        batch_rows = [[str(row), str(names[row]), str(int(batch.t_start[k])), str(int(batch.t_end[k])),
                                       str(int(batch.n_events[k])), _cell(ws.easting[row]), _cell(ws.northing[row])]
                                      for k, row in enumerate(rows)]
                        w.writerows(batch_rows)
                        fcsv.flush()  # journaled before the frame files it names are written
                        for k, row in enumerate(rows):
                            frame = batch.frames[k]
                            if self.fmt == "png":
                                image = preview(frame, self.representation, self.render["percentile"])
                                write_atomic(folder / f"{row:06d}.png", encode_png(image))
                            else:
                                buf = io.BytesIO()
                                np.savez(buf, frame=frame, t_start=batch.t_start[k], t_end=batch.t_end[k], events=batch.n_events[k])
                                write_atomic(folder / f"{row:06d}.npz", buf.getvalue())
                            self.written += 1
                        rows_out.extend(batch_rows)
                        bar.update(len(rows))
                rows_out.sort(key=lambda r: int(r[0]))
                text = io.StringIO(newline="")
                cw = csv.writer(text)
                cw.writerow(HEADER)
                cw.writerows(rows_out)
                self.made.append(folder / CSV_NAME)
                write_atomic(folder / CSV_NAME, text.getvalue().encode())
                (folder / PART_NAME).unlink()
                # Events in no frame: after the last window (a dropped partial window, windows without
                # GPS); not counted for a limited export, which stops early on purpose.
                after = None if n_rows < len(ws) else _events_after(ws, np.arange(n_rows))
                if after:
                    hint = "; --keep-partial exports the partial window" if self.partial_hint else ""
                    self.note(f"{after:,} event{'s' * (after > 1)} after the last window of {sname} in no frame{hint}")
                if not n_rows:
                    self.note(f"set {sname} has no window")
                manifest["sets"][sname] = {"frames": len(rows_out), "recordings": len(ws.recordings), "dropped_without_gps": ws.dropped,
                                           "events_after_last_window": after,
                                           "zone": str(ws.zone) if ws.zone else None, **{k: v for k, v in ws.meta.items() if np.isscalar(v)}}
        # last: a complete manifest means a complete export
        write_atomic(root / MANIFEST_NAME, json.dumps(manifest, indent=2).encode())
