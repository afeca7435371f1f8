"""Dataset conversion: a folder of images to synthetic event streams (``.npz``) or event frames (PNG).

The driver walks ``src`` for ``.jpg``, ``.jpeg`` and ``.png`` files (any case; hidden files and
folders are skipped, links to folders are followed unless they loop, files that are not regular
files are recorded as failed without being opened), keeps each file's relative path and name (VPR names such as
``@utm_east@utm_north@...@.jpg`` keep their coordinates, only the extension changes), and feeds
the Rust core chunks of jobs; decoding, resizing, I2E, rendering, encoding and writing run there,
across the cores, without the GIL. Memory stays bounded: one chunk of paths and, per worker
thread, the buffers of one image.

Guarantees:

* every output appears atomically (a temporary file in the same folder, then a rename), so a
  rerun skips finished outputs and never trusts a partial one;
* after a SIGKILL, the next run removes the temporary files left in this run's output folders and
  completes the set;
* Ctrl-C (or SIGTERM) stops between images: images in flight finish, the manifest is written, the
  run reports itself interrupted;
* a corrupt, truncated, empty or unreadable image is recorded in the manifest with the reason and
  skipped, and the run's summary (and the CLI's exit status) says that some failed;
* image ``rel`` draws its I2E randomness from ``(seed, blake2b-64(rel))``, so the same image gives
  the same events whatever the sharding, resumption or worker count;
* one run at a time per destination and shard: a run holds an exclusive lock
  (``.megaevent-convert-K-of-N.lock`` in ``dst``, removed at the end) while it runs, and a second
  run of the same shard fails at once with the holder's pid (different shards still run side by side);
* a destination keeps the settings it was converted with (``.megaevent-convert.json``); resuming
  with different settings is refused rather than mixing two conversions;
* an interrupted overwrite stays recorded there (and the outputs it replaced are tagged in the
  manifest) until every output is replaced: the next run, with or without ``overwrite``,
  replaces the rest instead of trusting them.

The manifest (``manifest.jsonl``, or ``manifest-K-of-N.jsonl`` for a shard) has one JSON object
per source: ``source`` and ``output`` (relative paths), ``status`` (``ok`` or ``failed``),
``events`` (how many events the image gave, for PNG frames as for npz streams) and
``reason`` (why it failed, else null). During a run records are appended as chunks finish; at the
end the file is rewritten with one record per source.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import queue
import re
import signal
import sys
import threading
import time
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Dict, Iterable, Iterator, List, Optional, Sequence, Tuple, Union

import numpy as np

from . import _core, _lock

PathLike = Union[str, "os.PathLike[str]"]

IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png")
SETTINGS_FILE = ".megaevent-convert.json"


class ConvertError(Exception):
    """A conversion that cannot start: bad folders, bad options, or a destination converted with
    other settings."""


@dataclass(frozen=True)
class Settings:
    """What defines the outputs (recorded in the destination). Sizes are ``(width, height)``."""

    format: str = "png"  # "png" frames or "npz" event streams
    size: Optional[Tuple[int, int]] = (224, 224)  # exact output size; None keeps the decoded size
    short_side: Optional[int] = None  # instead of ``size``: short side, aspect kept
    crop: str = "none"  # "none" or "center"
    filter: str = "bicubic"  # Pillow's filters: nearest, box, bilinear, hamming, bicubic, lanczos
    draft: bool = False  # JPEG DCT-domain reduction before the resize (faster, not bit-faithful)
    variant: str = "published"  # "published" (Ma et al.) or "saccade" (the MegaEvent fork's model)
    ratio: float = 0.12
    training: bool = False
    saccade_ms: float = 30.0
    steps: int = 24
    radius: float = 2.0
    c: float = 0.15
    seed: int = 0
    representation: str = "accumulate"  # PNG frames: accumulate or countmask
    percentile: float = 99.0
    png_compression: str = "fast"  # fast, default, best
    compress: bool = False  # npz: deflate the members (np.savez_compressed)

    def __post_init__(self) -> None:
        if self.format not in ("png", "npz"):
            raise ConvertError(f"unknown output format {self.format!r} (png, npz)")
        if self.size is not None and self.short_side is not None:
            raise ConvertError("give an exact size or a short side, not both (set size=None)")

    @property
    def suffix(self) -> str:
        return "." + self.format

    def core_options(self, *, fused: bool = True, fsync: bool = False, overwrite: bool = False) -> Dict[str, Any]:
        """Keyword arguments of ``_core.ConvertOptions`` (plain values, so they also travel to
        Ray workers)."""
        return dict(
            size=tuple(self.size) if self.size is not None else None,
            short_side=self.short_side,
            crop=self.crop,
            filter=self.filter,
            draft=self.draft,
            variant=self.variant,
            ratio=self.ratio,
            training=self.training,
            saccade_ms=self.saccade_ms,
            steps=self.steps,
            radius=self.radius,
            c=self.c,
            seed=self.seed,
            output=self.format,
            compress=self.compress,
            representation=self.representation,
            percentile=self.percentile,
            png_compression=self.png_compression,
            fused=fused,
            fsync=fsync,
            overwrite=overwrite,
        )

    def record(self) -> Dict[str, Any]:
        """The settings that change output bytes (``png_compression`` and ``compress`` only change
        file sizes, so resuming with another level is allowed)."""
        d = dataclasses.asdict(self)
        d["size"] = list(self.size) if self.size is not None else None
        for key in ("png_compression", "compress"):
            d.pop(key)
        if self.format == "npz":
            for key in ("representation", "percentile"):
                d.pop(key)
        if self.variant == "published":
            for key in ("saccade_ms", "steps", "radius", "c"):
                d.pop(key)
        else:
            for key in ("ratio", "training"):
                d.pop(key)
        return d


class Job:
    """One planned conversion; paths are relative to the source and destination folders.
    Slotted: a plan holds one per image of a dataset."""

    __slots__ = ("source", "output", "index")

    def __init__(self, source: str, output: str, index: int) -> None:
        self.source, self.output, self.index = source, output, index

    def __repr__(self) -> str:
        return f"Job({self.source!r}, {self.output!r}, {self.index})"


def _duration(seconds: float) -> str:
    """``12.3 s``, or ``45.6 ms`` below a second (where ``0.0 s`` would say nothing)."""
    return f"{seconds:.1f} s" if seconds >= 1 else f"{seconds * 1e3:.3g} ms"


@dataclass
class Summary:
    """What a run did. ``failed`` counts images that could not be converted (see the manifest)."""

    planned: int = 0
    converted: int = 0
    skipped: int = 0
    failed: int = 0
    events: int = 0
    seconds: float = 0.0
    interrupted: bool = False
    overwriting: bool = False  # an overwrite is still in progress (some outputs have the previous settings)
    stale: int = 0  # outputs of this shard not yet replaced by the overwrite in progress
    notes: List[str] = field(default_factory=list)  # what the walk skipped (links that loop)
    manifest: Optional[Path] = None
    failures: List[Tuple[str, str]] = field(default_factory=list)
    stage_seconds: Dict[str, float] = field(default_factory=dict)
    stage_cpu_seconds: Dict[str, float] = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return self.failed == 0 and not self.interrupted

    @property
    def images_per_second(self) -> float:
        return self.converted / self.seconds if self.seconds > 0 else 0.0

    def exit_code(self) -> int:
        """0 when every image is converted, 1 when some failed, 130 when interrupted."""
        return 130 if self.interrupted else (1 if self.failed else 0)

    def describe(self) -> str:
        lines = [
            f"{self.converted:,} converted, {self.skipped:,} already done, {self.failed:,} failed "
            f"of {self.planned:,} images in {_duration(self.seconds)} ({self.images_per_second:,.0f} images/s)"
            + (f", {self.events:,} events" if self.events else "")
        ]
        if self.interrupted and self.overwriting:
            lines.append(
                f"interrupted: {self.stale:,} outputs still have the previous settings; rerun the same command "
                "(with or without --overwrite) to finish replacing them"
            )
        elif self.interrupted:
            lines.append("interrupted: rerun the same command to finish")
        elif self.overwriting and self.stale:
            lines.append(f"{self.stale:,} outputs still have the previous settings (their images failed); a rerun retries them")
        for note in self.notes[:10]:
            lines.append(f"  note: {note}")
        if len(self.notes) > 10:
            lines.append(f"  ... and {len(self.notes) - 10:,} more notes")
        for source, reason in self.failures[:10]:
            lines.append(f"  failed: {source}: {reason}")
        if len(self.failures) > 10:
            lines.append(f"  ... and {len(self.failures) - 10:,} more")
        if self.manifest is not None:
            lines.append(f"manifest: {self.manifest}")
        return "\n".join(lines)


def parse_shard(text: str) -> Tuple[int, int]:
    """``"K/N"`` with ``0 <= K < N`` (job-array style: ``--shard $SLURM_ARRAY_TASK_ID/N``)."""
    m = re.fullmatch(r"\s*(\d+)\s*/\s*(\d+)\s*", text)
    if not m:
        raise ConvertError(f"shard must look like K/N, got {text!r}")
    k, n = int(m.group(1)), int(m.group(2))
    if n < 1 or not 0 <= k < n:
        raise ConvertError(f"shard {k}/{n}: need 0 <= K < N")
    return k, n


def image_index(rel: str) -> int:
    """The random stream of an image: blake2b-64 of its relative path (UTF-8)."""
    digest = hashlib.blake2b(rel.encode("utf-8", "surrogateescape"), digest_size=8).digest()
    return int.from_bytes(digest, "little")


def find_images(
    src: Path,
    exclude: Optional[Path] = None,
    problems: Optional[List[Tuple[str, str]]] = None,
    notes: Optional[List[str]] = None,
) -> List[str]:
    """Relative POSIX paths of the images under ``src``, sorted by code point. Hidden files and
    folders (names starting with ``.``, e.g. macOS ``._x.jpg``) are skipped, and so is ``exclude``
    (the destination, and anything inside it, should a folder or a link of the source lead
    there).

    Symbolic links to folders are followed, as if the folder were there; a link back to a folder
    it lies in (a cycle) is not, and is reported in ``notes``. An image name that is not a regular
    file (a FIFO, a socket, a device, a broken link) is never opened: it goes to ``problems`` as
    ``(relative path, reason)``."""
    found: List[str] = []
    exclude_real = os.path.realpath(exclude) if exclude is not None else None

    def excluded(real: str) -> bool:
        return exclude_real is not None and (real == exclude_real or real.startswith(exclude_real.rstrip(os.sep) + os.sep))

    def walk(folder: str, rel_root: str, ancestors: Tuple[Tuple[int, int], ...]) -> None:
        try:
            with os.scandir(folder) as it:
                entries = sorted(it, key=lambda e: e.name)
        except OSError as e:
            if not ancestors[1:]:  # the source itself
                raise
            if notes is not None:
                notes.append(f"{rel_root}: folder skipped, cannot be read ({e.strerror or e})")
            return
        for entry in entries:
            if entry.name.startswith("."):
                continue
            rel = entry.name if not rel_root else f"{rel_root}/{entry.name}"
            try:
                is_dir = entry.is_dir()  # follows links
            except OSError:
                is_dir = False
            if is_dir:
                real = os.path.realpath(entry.path)
                if excluded(real):
                    continue
                try:
                    st = os.stat(entry.path)
                except OSError:
                    continue
                key = (st.st_dev, st.st_ino)
                if key in ancestors:
                    if notes is not None:
                        notes.append(f"{rel}: link to a folder it lies in ({os.readlink(entry.path) if entry.is_symlink() else real}) not followed")
                    continue
                walk(entry.path, rel, ancestors + (key,))
                continue
            if not entry.name.lower().endswith(IMAGE_SUFFIXES):
                continue
            try:
                regular = entry.is_file()  # follows links
            except OSError:
                regular = False
            if regular:
                found.append(rel)
            elif problems is not None:
                problems.append((rel, _not_regular(entry.path)))

    top = os.stat(src)
    walk(os.fspath(src), "", ((top.st_dev, top.st_ino),))
    found.sort()
    return found


def _not_regular(path: str) -> str:
    """Why ``path`` is not read as an image."""
    import stat

    try:
        mode = os.stat(path).st_mode
    except OSError as e:
        if os.path.islink(path):
            return f"broken symbolic link ({e.strerror or e}); not read"
        return f"cannot be read ({e.strerror or e})"
    kind = (
        "a FIFO (named pipe)" if stat.S_ISFIFO(mode)
        else "a socket" if stat.S_ISSOCK(mode)
        else "a device" if stat.S_ISCHR(mode) or stat.S_ISBLK(mode)
        else "not a regular file"
    )
    return f"{kind}, not an image file; not read"


def plan_jobs(sources: Sequence[str], suffix: str, shard: Tuple[int, int] = (0, 1)) -> Tuple[List[Job], List[Tuple[str, str, str]]]:
    """Jobs of one shard and the sources that cannot be converted because their output name is
    taken by another source (``a.jpg`` and ``a.png`` both become ``a.png``): those are
    ``(source, output, reason)``. Collisions are resolved on the whole sorted list, before
    sharding, so every shard agrees on them."""
    k, n = shard
    owner: Dict[str, str] = {}
    jobs: List[Job] = []
    clashes: List[Tuple[str, str, str]] = []
    for i, rel in enumerate(sources):
        out = str(Path(rel).with_suffix(suffix).as_posix())
        first = owner.setdefault(out.lower(), rel)  # lower(): also clashes on case-insensitive disks
        mine = i % n == k
        if first != rel:
            if mine:
                clashes.append((rel, out, f"output name {out} is also the output of {first}; rename one of them"))
            continue
        if mine:
            jobs.append(Job(rel, out, image_index(rel)))
    return jobs, clashes


#: ``.{name}.{pid}-{n}{suffix}``: the core's temporary name of the output ``name``.
_TEMP_RE = re.compile(r"^\.(?P<name>.+)\.\d+-\d+" + re.escape(_core.temp_suffix()) + r"$")


def scan_outputs(dst: Path) -> Tuple[set, List[Tuple[str, Path]]]:
    """Relative paths of the files under ``dst`` and the temporary files of interrupted writes,
    as ``(relative target, temp path)``."""
    existing = set()
    temps: List[Tuple[str, Path]] = []
    if not dst.is_dir():
        return existing, temps
    for root, _dirs, files in os.walk(dst):
        rel_root = os.path.relpath(root, dst)
        for name in files:
            rel = name if rel_root == "." else os.path.join(rel_root, name)
            m = _TEMP_RE.match(name)
            if m:
                target = m.group("name") if rel_root == "." else os.path.join(rel_root, m.group("name"))
                temps.append((Path(target).as_posix(), Path(root) / name))
            else:
                existing.add(Path(rel).as_posix())
    return existing, temps


def _temp_beside(path: Path) -> Path:
    """The temporary name of a file this process writes whole and renames onto ``path`` (swept
    like the core's temporaries if a kill leaves it)."""
    return path.with_name(f".{path.name}.{os.getpid()}-0{_core.temp_suffix()}")


def _read_settings(path: Path) -> Optional[Dict[str, Any]]:
    if not path.is_file():
        return None
    try:
        data = json.loads(path.read_text())
        data["settings"]  # noqa: B018 (must be there)
        return data
    except (ValueError, KeyError, TypeError) as e:
        raise ConvertError(f"{path} is unreadable ({e}); remove it or use --overwrite") from e
    except OSError as e:
        raise ConvertError(f"{path}: cannot read: {e.strerror or e}") from e


def _write_settings(dst: Path, data: Dict[str, Any]) -> None:
    path = dst / SETTINGS_FILE
    tmp = _temp_beside(path)
    try:
        tmp.write_text(json.dumps(data, indent=1, sort_keys=True) + "\n")
        os.replace(tmp, path)
    except OSError as e:
        try:
            tmp.unlink(missing_ok=True)
        except OSError:
            pass
        raise ConvertError(f"{path}: cannot write: {e.strerror or e}") from e


def _full_settings(settings: Settings) -> Dict[str, Any]:
    d = dataclasses.asdict(settings)
    d["size"] = list(settings.size) if settings.size is not None else None
    return d


def _check_settings(dst: Path, settings: Settings, overwrite: bool) -> Optional[str]:
    """Refuses a destination converted with other settings (unless ``overwrite``) and records
    these settings. Returns the id of the overwrite in progress, if any: an ``overwrite`` run
    records one (``"overwrite"`` in the settings file) before it replaces any output, and it stays
    until every output of the destination has been replaced, so that a run after an interrupted
    overwrite knows that the outputs not yet replaced are stale (the manifest records which were
    replaced, tagged with the id)."""
    path = dst / SETTINGS_FILE
    old = _read_settings(path) if not overwrite else _read_settings_lenient(path)
    new = settings.record()
    if not overwrite:
        if old is None:
            try:
                dst.mkdir(parents=True, exist_ok=True)
            except OSError as e:
                raise ConvertError(f"{dst}: cannot create the folder: {e.strerror or e}") from e
            _write_settings(dst, {"megaevent_convert": 1, "settings": new})
            return None
        if old["settings"] != new:
            prev = old["settings"]
            diff = ", ".join(f"{k}: {prev.get(k)!r} -> {new.get(k)!r}" for k in sorted(set(prev) | set(new)) if prev.get(k) != new.get(k))
            raise ConvertError(f"{dst} was converted with other settings ({diff}); use another destination or --overwrite")
        ow = old.get("overwrite")
        return ow.get("id") if isinstance(ow, dict) else None
    # Overwriting: continue an overwrite in progress with the very same settings (its outputs are
    # byte-identical to what this run would write), else start a new one.
    ow = old.get("overwrite") if old is not None else None
    if isinstance(ow, dict) and old is not None and old.get("settings") == new and ow.get("full") == _full_settings(settings) and ow.get("id"):
        return str(ow["id"])
    try:
        dst.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise ConvertError(f"{dst}: cannot create the folder: {e.strerror or e}") from e
    ow_id = os.urandom(8).hex()
    _write_settings(dst, {"megaevent_convert": 1, "settings": new, "overwrite": {"id": ow_id, "full": _full_settings(settings), "done": []}})
    return ow_id


def _read_settings_lenient(path: Path) -> Optional[Dict[str, Any]]:
    """The settings file, or None where it is missing or unreadable (``overwrite`` replaces it)."""
    try:
        return _read_settings(path)
    except ConvertError:
        return None


def _finish_overwrite(dst: Path, ow_id: str, shard: Tuple[int, int]) -> bool:
    """Records that this shard has replaced all its outputs; ends the overwrite (removes the
    marker) once the shards of one split have all done so. Returns whether it ended."""
    path = dst / SETTINGS_FILE
    data = _read_settings_lenient(path)
    if data is None:
        return False
    ow = data.get("overwrite")
    if not isinstance(ow, dict) or ow.get("id") != ow_id:
        return not isinstance(ow, dict)  # ended by another shard, or another overwrite began
    k, n = shard
    done = {str(x) for x in ow.get("done", [])} | {f"{k}/{n}"}
    if all(f"{i}/{n}" in done for i in range(n)):
        del data["overwrite"]
        ended = True
    else:
        ow["done"] = sorted(done)
        ended = False
    _write_settings(dst, data)
    return ended


#: A manifest record kept in memory: (output, status, events, reason); tuples, not dicts, since
#: a resumed conversion of millions of images holds one per image.
Record = Tuple[str, str, Optional[int], Optional[str]]


def _record_json(source: str, rec: Record, overwrite: Optional[str] = None) -> str:
    output, status, events, reason = rec
    d = {"source": source, "output": output, "status": status, "events": events, "reason": reason}
    if overwrite is not None:  # converted by the overwrite in progress with this id
        d["overwrite"] = overwrite
    return json.dumps(d, ensure_ascii=False)


def _read_journal(path: Path, tags: Optional[Dict[str, str]] = None) -> Dict[str, Record]:
    """Latest record per source; a torn last line (a kill mid-write) is ignored. ``tags``
    receives the overwrite id of each latest record that has one."""
    records: Dict[str, Record] = {}
    if not path.is_file():
        return records
    with open(path, encoding="utf-8", errors="surrogateescape") as f:
        for line in f:
            try:
                r = json.loads(line)
                records[r["source"]] = (r["output"], r["status"], r.get("events"), r.get("reason"))
            except (ValueError, KeyError, TypeError):
                continue
            if tags is not None:
                tag = r.get("overwrite")
                if isinstance(tag, str):
                    tags[r["source"]] = tag
                else:
                    tags.pop(r["source"], None)
    return records


BatchResult = Tuple[np.ndarray, np.ndarray, List[Optional[str]], np.ndarray, np.ndarray]


class Runner:
    """Runs chunks of jobs somewhere and yields ``(chunk, result)`` as they finish (any order);
    after ``cancel()`` it yields what is in flight, with unstarted jobs marked cancelled, and
    stops. ``result`` is what ``_core.convert_batch`` returns."""

    def cancel(self) -> None:
        raise NotImplementedError

    def abandon(self) -> None:
        """A forced exit (a second Ctrl-C): stop as ``cancel()`` does, and let the caller leave
        without waiting for the images in flight."""
        self.cancel()

    def run(self, chunks: Iterable[List[Job]]) -> Iterator[Tuple[List[Job], BatchResult]]:
        raise NotImplementedError


#: Builds the runner of a conversion from ``(src, dst, core options, workers)``.
RunnerFactory = Callable[[Path, Path, Dict[str, Any], int], Runner]


class LocalRunner(Runner):
    """Runs chunks on this machine's Rust thread pool. One background thread calls the core so
    the main thread stays free for signals, the progress bar and the manifest while the next
    chunk converts."""

    def __init__(self, src: Path, dst: Path, options: Dict[str, Any], workers: int) -> None:
        self.src, self.dst, self.workers = src, dst, workers
        self.options = _core.ConvertOptions(**options)
        self.flag = _core.CancelFlag()
        self.forced = False

    def cancel(self) -> None:
        self.flag.set()

    def abandon(self) -> None:
        self.forced = True
        self.flag.set()

    def run(self, chunks: Iterable[List[Job]]) -> Iterator[Tuple[List[Job], BatchResult]]:
        results: "queue.Queue[Any]" = queue.Queue(maxsize=2)
        done = object()

        def put(item: Any) -> None:
            while True:  # a consumer that left (a forced exit) takes nothing more: drop it
                try:
                    results.put(item, timeout=0.2)
                    return
                except queue.Full:
                    if self.forced:
                        return

        def work() -> None:
            try:
                for chunk in chunks:
                    if self.flag.is_set():
                        break
                    res = _core.convert_batch(
                        [str(self.src / j.source) for j in chunk],
                        [str(self.dst / j.output) for j in chunk],
                        [j.index for j in chunk],
                        self.options,
                        self.workers,
                        self.flag,
                    )
                    put((chunk, res))
                put(done)
            except BaseException as e:  # surfaced in the caller's thread
                put(e)

        thread = threading.Thread(target=work, name="megaevent-convert", daemon=True)
        thread.start()
        try:
            while True:
                try:
                    item = results.get(timeout=0.2)
                except queue.Empty:
                    continue
                if item is done:
                    break
                if isinstance(item, BaseException):
                    raise item
                yield item
        except KeyboardInterrupt:  # a forced exit
            self.abandon()
            raise
        finally:
            # Reached early only on an error or a forced exit: stop. On an error let the worker
            # finish its images in flight; on a forced exit leave at once (the thread is a daemon,
            # and the outputs it still writes appear whole or not at all).
            self.flag.set()
            while not self.forced and thread.is_alive():
                try:
                    results.get(timeout=0.1)
                except queue.Empty:
                    pass
            if not self.forced:
                thread.join()


class _Progress:
    """tqdm when installed and wanted, else a line every few seconds on stderr."""

    def __init__(self, total: int, enabled: Optional[bool]) -> None:
        self.total, self.done, self.failed = total, 0, 0
        self.enabled = sys.stderr.isatty() if enabled is None else enabled
        self.bar = None
        self.start = self.last = time.perf_counter()
        if self.enabled:
            try:
                from tqdm import tqdm

                self.bar = tqdm(total=total, unit="img", dynamic_ncols=True, smoothing=0.1, file=sys.stderr)
            except ImportError:
                pass

    def update(self, n: int, failed: int) -> None:
        self.done += n
        self.failed += failed
        if self.bar is not None:
            self.bar.update(n)
            if failed:
                self.bar.set_postfix(failed=self.failed, refresh=False)
        elif self.enabled:
            now = time.perf_counter()
            if now - self.last >= 5 or self.done == self.total:
                self.last = now
                rate = self.done / max(now - self.start, 1e-9)
                eta = (self.total - self.done) / rate if rate > 0 else float("inf")
                print(f"{self.done:,}/{self.total:,} images, {rate:,.0f} images/s, ETA {eta:,.0f} s, {self.failed:,} failed", file=sys.stderr)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def _chunks(jobs: List[Job], size: int) -> Iterator[List[Job]]:
    for i in range(0, len(jobs), size):
        yield jobs[i : i + size]


#: Integer settings and their command-line flags: the core takes them as unsigned 64-bit numbers.
_UNSIGNED = {"seed": "--seed", "steps": "--steps", "short_side": "--short-side", "size": "--size"}


def _check_integers(settings: Settings) -> None:
    for name, flag in _UNSIGNED.items():
        value = getattr(settings, name)
        values = value if name == "size" and isinstance(value, (tuple, list)) else (value,)
        for v in values:
            if v is None:
                continue
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)):
                raise ConvertError(f"{name} ({flag}) must be an integer, got {value!r}")
            if not 0 <= int(v) <= 2**64 - 1:
                raise ConvertError(f"{name} ({flag}) must be an integer from 0 to {2**64 - 1}, got {value!r}")


def _os_reason(e: OSError) -> str:
    return e.strerror or str(e)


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
    chunks (``megaevent.convert_ray`` passes one for a Ray cluster). Raises :class:`ConvertError`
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


def lock_path(dst: Path, k: int = 0, n: int = 1) -> Path:
    """The lock file a run of shard ``k`` of ``n`` holds in ``dst`` while it runs."""
    return dst / f".megaevent-convert-{k}-of-{n}.lock"


@contextmanager
def _run_lock(dst: Path, k: int, n: int) -> Iterator[None]:
    """Holds this shard's lock on ``dst`` (creating the folder) or refuses the run: two runs of
    one shard would sweep each other's temporaries and interleave one manifest."""
    path = lock_path(dst, k, n)
    held = _lock.exclusive(path)
    try:
        dst.mkdir(parents=True, exist_ok=True)
        held.__enter__()
    except _lock.Busy as e:
        shard = "" if n == 1 else f" (shard {k}/{n})"
        raise ConvertError(f"{dst}: another megaevent convert{shard} is running into this destination (pid {e.holder}, lock {path.name}); "
                           "wait for it to finish, or use another destination") from None
    except OSError as e:
        raise ConvertError(f"{path}: cannot create the lock file: {_os_reason(e)}") from e
    try:
        yield
    finally:
        held.__exit__(None, None, None)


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


def _compact_manifest(
    path: Path,
    jobs: List[Job],
    clashes: List[Tuple[str, str, str]],
    earlier: Dict[str, Record],
    this_run: Dict[str, Record],
    existing: set,
    overwrite: Optional[str] = None,
    tagged: Optional[set] = None,
) -> None:
    """Rewrites the manifest with one record per planned source, in plan order: this run's
    record if it has one; else ``ok`` where the output already existed (with the event count of
    an earlier ``ok`` record, if any); else an earlier failure. Sources never attempted are left
    out. While the overwrite ``overwrite`` is in progress, the ``ok`` records of the sources in
    ``tagged`` (replaced by it) carry its id. Written atomically."""
    tmp = _temp_beside(path)
    with open(tmp, "w", encoding="utf-8", errors="surrogateescape") as f:
        for j in jobs:
            rec = this_run.get(j.source)
            if rec is None:
                old = earlier.get(j.source)
                if j.output in existing:
                    events = old[2] if old is not None and old[1] == "ok" and old[0] == j.output else None
                    rec = (j.output, "ok", events, None)
                elif old is not None and old[1] == "failed":
                    rec = old
                else:
                    continue
            tag = overwrite if overwrite is not None and rec[1] == "ok" and tagged is not None and j.source in tagged else None
            f.write(_record_json(j.source, rec, tag) + "\n")
        for source, _output, _reason in clashes:
            f.write(_record_json(source, this_run[source]) + "\n")
    os.replace(tmp, path)


def _install_handlers(handler: Callable[[int, Any], None]) -> Optional[Dict[int, Any]]:
    """Ctrl-C and SIGTERM (a scheduler's time limit) stop the run between images. Signal
    handlers can only be set from the main thread; elsewhere the defaults stay."""
    if threading.current_thread() is not threading.main_thread():
        return None
    previous = {}
    for sig in (signal.SIGINT, signal.SIGTERM):
        try:
            previous[sig] = signal.signal(sig, handler)
        except (ValueError, OSError):
            pass
    return previous


def _restore_handlers(previous: Optional[Dict[int, Any]]) -> None:
    for sig, old in (previous or {}).items():
        signal.signal(sig, old)


def sample_source() -> Path:
    """The built-in sample set (generated on first use), the source of a bare ``megaevent convert``."""
    from .samples import default_samples

    return default_samples()
