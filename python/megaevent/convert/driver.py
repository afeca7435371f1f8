"""The run of a conversion: checks, plan, lock, resume, runner, manifest, summary."""

from __future__ import annotations

import os
import threading
import time
from pathlib import Path
from typing import Any, Dict, List, Optional, Tuple, Union

import numpy as np

from .. import _core
from .destination import _os_reason, _run_lock, scan_outputs
from .journal import Record, _compact_manifest, _read_journal, _record_json
from .local import LocalRunner
from .plan import _chunks, find_images, parse_shard, plan_jobs
from .progress import _Progress
from .runner import RunnerFactory
from .settings import ConvertError, PathLike, Settings, _check_integers
from .signals import _install_handlers, _restore_handlers
from .state import _check_settings, _finish_overwrite
from .summary import Summary


def convert(
    src: PathLike,
    dst: PathLike,
    settings: Settings = Settings(),
    *,
    workers: int = 0,
    shard: Union[str, Tuple[int, int]] = (0, 1),
    overwrite: bool = False,
    fsync: bool = False,
    manifest: Optional[PathLike] = None,
    progress: Optional[bool] = None,
    chunk_size: int = 0,
    fused: bool = True,
    runner: Optional[RunnerFactory] = None,
) -> Summary:
    """Converts the images under ``src`` into ``dst`` (see the module documentation).

    ``workers``: threads (0: all cores). ``shard``: ``(K, N)`` or ``"K/N"``, this process's share
    of the sorted file list (every N-th file from the K-th). ``overwrite`` reconverts existing
    outputs; an interrupted overwrite is continued by the next run, with or without
    ``overwrite``. ``fsync`` makes each output durable before it is renamed into place.
    ``progress``: None shows a bar on a terminal only. ``fused=False`` builds each event list and
    renders it (same frames, separate I2E and render timings). ``runner`` builds what runs the
    chunks (``megaevent.convert.ray`` passes one for a Ray cluster). Raises :class:`ConvertError`
    when the conversion cannot start (bad folders or options, an unwritable destination or
    manifest) or cannot go on (the manifest cannot be written); failures of single images are in
    the summary and manifest.
    """
    src_p, dst_p = Path(src), Path(dst)
    if not src_p.is_dir():
        raise ConvertError(f"source folder {src_p} does not exist or is not a folder")
    if dst_p.exists() and not dst_p.is_dir():
        raise ConvertError(f"{dst_p}: destination exists and is not a folder")
    src_real, dst_real = src_p.resolve(), dst_p.resolve()
    if src_real == dst_real:
        raise ConvertError("destination must differ from the source (outputs could replace source images)")
    if src_real.is_relative_to(dst_real):
        raise ConvertError(f"{dst_p}: destination contains the source {src_p} (outputs could replace source images); use a destination outside it")
    k, n = parse_shard(shard) if isinstance(shard, str) else parse_shard(f"{shard[0]}/{shard[1]}")
    if workers < 0:
        raise ConvertError(f"workers must be >= 0 (0: all cores), got {workers}")
    _check_integers(settings)
    options = settings.core_options(fused=fused, fsync=fsync, overwrite=overwrite)
    try:
        _core.ConvertOptions(**options)  # validates before anything is written
    except (ValueError, OverflowError, TypeError) as e:
        raise ConvertError(str(e)) from e
    manifest_p = Path(manifest) if manifest is not None else dst_p / ("manifest.jsonl" if n == 1 else f"manifest-{k}-of-{n}.jsonl")
    if manifest_p.is_dir():
        raise ConvertError(f"{manifest_p}: the manifest is a folder; give a file name")
    start = time.perf_counter()
    problems: List[Tuple[str, str]] = []
    notes: List[str] = []
    sources = find_images(src_p, exclude=dst_p, problems=problems, notes=notes)
    if not sources and not problems:
        raise ConvertError(f"{src_p}: no JPEG or PNG images in it or below it (hidden files skipped)")
    with _run_lock(dst_p, k, n):
        return _convert_locked(src_p, dst_p, dst_real, settings, options, k, n, manifest_p, sources, problems, notes, start,
                               workers=workers, overwrite=overwrite, progress=progress, chunk_size=chunk_size, runner=runner)


def _convert_locked(
    src_p: Path,
    dst_p: Path,
    dst_real: Path,
    settings: Settings,
    options: Dict[str, Any],
    k: int,
    n: int,
    manifest_p: Path,
    sources: List[str],
    problems: List[Tuple[str, str]],
    notes: List[str],
    start: float,
    *,
    workers: int,
    overwrite: bool,
    progress: Optional[bool],
    chunk_size: int,
    runner: Optional[RunnerFactory],
) -> Summary:
    """The run of :func:`convert` once it holds the destination's lock for its shard."""
    ow_id = _check_settings(dst_p, settings, overwrite)
    options["overwrite"] = ow_id is not None  # an overwrite (begun now or earlier) replaces outputs

    jobs, clashes = plan_jobs(sources, settings.suffix, (k, n))
    clashes += [(rel, Path(rel).with_suffix(settings.suffix).as_posix(), why) for rel, why in problems[k::n]]
    existing, temps = scan_outputs(dst_p)
    mine = {j.output for j in jobs}
    if manifest_p.parent.resolve() == dst_real:
        mine.add(manifest_p.name)
    # A long output name's temporaries carry a shortened stem of it (see _core.temp_stem).
    stems = {}
    for out in mine:
        head, _, base = out.rpartition("/")
        stem = _core.temp_stem(base) if len(os.fsencode(base)) > 200 else base
        if stem != base:
            stems[f"{head}/{stem}" if head else stem] = out
    for target, tmp in temps:
        if stems.get(target, target) in mine:  # leftovers of a killed run on this shard's outputs (and manifest)
            tmp.unlink(missing_ok=True)
    tags: Dict[str, str] = {}
    try:
        earlier = _read_journal(manifest_p, tags)
    except OSError as e:
        raise ConvertError(f"{manifest_p}: cannot read the manifest: {_os_reason(e)}") from e
    this_run: Dict[str, Record] = {}

    # Outputs that stand: all that exist, or during an overwrite only those it already replaced.
    replaced: set = set()
    if ow_id is not None:
        for j in jobs:
            old = earlier.get(j.source)
            if tags.get(j.source) == ow_id and old is not None and old[1] == "ok" and old[0] == j.output and j.output in existing:
                replaced.add(j.source)
        pending = [j for j in jobs if j.source not in replaced]
    else:
        pending = [j for j in jobs if j.output not in existing]
    summary = Summary(planned=len(jobs) + len(clashes), manifest=manifest_p, notes=notes)
    summary.skipped = len(jobs) - len(pending)
    stages = _stage_names()
    wall = np.zeros(len(stages), np.int64)
    cpu = np.zeros(len(stages), np.int64)
    size = chunk_size or max(32, 64 * (workers or os.cpu_count() or 1))
    run = (runner or LocalRunner)(src_p, dst_p, options, workers)

    try:
        manifest_p.parent.mkdir(parents=True, exist_ok=True)
        journal = open(manifest_p, "a", encoding="utf-8", errors="surrogateescape")
    except OSError as e:
        raise ConvertError(f"{manifest_p}: cannot write the manifest: {_os_reason(e)}") from e

    def log(source: str, rec: Record) -> None:
        this_run[source] = rec
        journal.write(_record_json(source, rec, ow_id if rec[1] == "ok" else None) + "\n")

    def fail(source: str, reason: str) -> None:
        summary.failed += 1
        if len(summary.failures) < 100:
            summary.failures.append((source, reason))

    bar = _Progress(len(pending), progress)
    stop = threading.Event()

    def on_signal(signum: int, frame: Any) -> None:
        if stop.is_set():  # a second Ctrl-C leaves at once (outputs are still all-or-nothing)
            run.abandon()
            raise KeyboardInterrupt
        stop.set()
        run.cancel()

    previous = _install_handlers(on_signal)
    finished = 0  # jobs with an outcome (not cancelled)
    error: Optional[OSError] = None
    try:
        for source, output, reason in clashes:
            log(source, (output, "failed", None, reason))
            fail(source, reason)
        for chunk, (status, events, reasons, nanos, cpu_nanos) in run.run(_chunks(pending, size)):
            failed = 0
            finished += int((status != 3).sum())
            for j, s, e, why in zip(chunk, status.tolist(), events.tolist(), reasons):
                if s == 0:
                    summary.converted += 1
                    summary.events += max(e, 0)
                    log(j.source, (j.output, "ok", e if e >= 0 else None, None))
                elif s == 1:
                    summary.skipped += 1
                elif s == 2:
                    failed += 1
                    fail(j.source, why or "unknown error")
                    log(j.source, (j.output, "failed", None, why or "unknown error"))
            journal.flush()
            wall += np.asarray(nanos).sum(axis=0)
            cpu += np.asarray(cpu_nanos).sum(axis=0)
            bar.update(len(chunk), failed)
        summary.interrupted = finished < len(pending)  # stopped by a signal before the end
    except KeyboardInterrupt:
        summary.interrupted = True
        run.abandon()
    except OSError as e:  # the journal cannot be written (disk full, file too large, ...)
        error = e
        run.cancel()
    finally:
        _restore_handlers(previous)
        bar.close()
        try:
            journal.close()
        except OSError as e:
            error = error or e
    summary.seconds = time.perf_counter() - start
    summary.stage_seconds = {s: float(v) / 1e9 for s, v in zip(stages, wall)}
    summary.stage_cpu_seconds = {s: float(v) / 1e9 for s, v in zip(stages, cpu)}

    tagged: set = set()
    if ow_id is not None:
        tagged = replaced | {src for src, rec in this_run.items() if rec[1] == "ok"}
        complete = error is None and not summary.interrupted and all(j.source in tagged for j in jobs)
        summary.overwriting = not (complete and _finish_overwrite(dst_p, ow_id, (k, n)))
        summary.stale = sum(1 for j in jobs if j.source not in tagged and j.output in existing)
    try:
        _compact_manifest(manifest_p, jobs, clashes, earlier, this_run, existing, ow_id if summary.overwriting else None, tagged)
    except OSError as e:
        error = error or e
    if error is not None:
        where = error.filename or manifest_p
        raise ConvertError(
            f"{where}: cannot write the manifest: {_os_reason(error)} "
            f"(stopped after {summary.converted:,} images; the outputs written are whole, rerun to finish)"
        ) from error
    return summary


def _stage_names() -> List[str]:
    """Names of the timing stages reported by the core."""
    return list(_core.convert_stages())


def sample_source() -> Path:
    """The built-in sample set (generated on first use), the source of a bare ``megaevent convert``."""
    from ..samples import default_samples

    return default_samples()
