"""Descriptor-to-match latency, one query at a time (``docs/protocols.md``, the authors' ``scripts/latency.py``).

    >>> from megaevent.model import MegaEvent
    >>> from megaevent.eval.latency import measure, format_table
    >>> print(format_table([measure(MegaEvent("vits14"), device="cpu")]))

Each query is one window of events, timed stage by stage with ``time.perf_counter`` (on CUDA
after ``torch.cuda.synchronize``):

- ``read``: the raw events of the window, ``EventRecording.read_raw(t0, t1)`` from a recording,
  or a ``np.searchsorted`` slice of a synthetic stream held in memory;
- ``render``: ``frames.accumulate`` (uint8 H x W x 3);
- ``tensor``: ``model.preprocess`` (normalise + bicubic resize to the model's ``image_size``);
- ``encode``: copy to the device + forward under ``torch.inference_mode`` (fp16 autocast on CUDA);
- ``match``: top-1 against a resident gallery of random unit descriptors with a flat
  :class:`megaevent.retrieval.Index` built before timing (including the descriptor's copy to host).

Beside ``match``, on the same query and gallery (held as a torch tensor on the model's device),
the authors' matching ``(q @ gallery.T).argmax()`` is timed, and the two top-1 ids are compared;
the two run in alternating order from query to query, so neither always follows the forward pass.
The statistics (median, p90, min in ms) are over ``repeats`` distinct windows, after ``warmup``
other distinct windows; ``total`` is the per-query sum read + render + tensor + encode + match.
"""

from __future__ import annotations

import contextlib
import os
import platform
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Callable, Dict, List, Optional, Sequence, Tuple, Union

import numpy as np

STAGES = ("read", "render", "tensor", "encode", "match")
AUTHORS_ROW = "match (authors: torch matmul+argmax)"
DEFAULT_SENSOR = (346, 260)
DEFAULT_GALLERY = 83_952
MAX_GALLERY_FRACTION = 0.5  # of the available memory

PathLike = Union[str, "os.PathLike[str]"]


class LatencyError(ValueError):
    """A latency run that cannot start as asked (too few windows, no CUDA, a gallery too large)."""


@dataclass
class LatencyReport:
    """One device's latencies in ms: ``stages_ms[stage]``, ``total_ms`` and ``authors_match_ms``
    each hold ``{"median", "p90", "min"}``; ``windows`` are the ``(t_start, t_end)`` µs of the
    timed windows (all distinct, none of them a warm-up window)."""

    device: str
    stages_ms: Dict[str, Dict[str, float]]
    total_ms: Dict[str, float]
    authors_match_ms: Dict[str, float]
    match_agreement: float
    gallery: int
    repeats: int
    warmup: int
    model: str
    image_size: int
    sensor_size: Tuple[int, int]
    source: str
    mismatches: int = 0
    descriptor_dim: int = 0
    window_us: int = 50_000
    events_median: float = 0.0
    threads: int = 0
    device_name: str = ""
    windows: List[Tuple[int, int]] = field(default_factory=list)

    def to_dict(self) -> Dict[str, Any]:
        d = asdict(self)
        d["sensor_size"] = list(self.sensor_size)
        d["windows"] = [[int(a), int(b)] for a, b in self.windows]
        return d


def _summary(seconds: Sequence[float]) -> Dict[str, float]:
    ms = np.asarray(seconds, np.float64) * 1e3
    return {"median": float(np.median(ms)), "p90": float(np.percentile(ms, 90)), "min": float(ms.min())}


def available_memory() -> Optional[int]:
    """Bytes of memory available: ``MemAvailable`` of /proc/meminfo (free + reclaimable cache)
    where there is one, else ``os.sysconf`` free pages; ``None`` when neither tells."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return int(os.sysconf("SC_AVPHYS_PAGES")) * int(os.sysconf("SC_PAGE_SIZE"))
    except (AttributeError, OSError, ValueError):
        return None


def _bytes(n: float) -> str:
    for unit, scale in (("GB", 1e9), ("MB", 1e6), ("kB", 1e3)):
        if n >= scale:
            return f"{n / scale:.2f} {unit}"
    return f"{int(n)} B"


def check_gallery_memory(rows: int, dim: int) -> None:
    """Refuses (``LatencyError``) a float32 gallery larger than half the available memory."""
    need, avail = int(rows) * int(dim) * 4, available_memory()
    if avail is not None and need > MAX_GALLERY_FRACTION * avail:
        raise LatencyError(f"a gallery of {rows:,} x {dim} float32 descriptors takes {_bytes(need)}, more than half of "
                           f"the {_bytes(avail)} of memory available (it is held twice: index and torch tensor); "
                           f"pass a smaller gallery (at most {int(MAX_GALLERY_FRACTION * avail // (4 * dim)):,} rows)")


def random_gallery(rows: int, dim: int, seed: int = 0, chunk: int = 8192) -> np.ndarray:
    """``(rows, dim)`` float32 unit vectors, seeded, drawn chunk by chunk (no float64 copy)."""
    rng = np.random.default_rng(seed)
    out = np.empty((int(rows), int(dim)), np.float32)
    for s in range(0, int(rows), chunk):
        block = rng.standard_normal((min(chunk, int(rows) - s), int(dim)), dtype=np.float32)
        block /= np.linalg.norm(block, axis=1, keepdims=True)
        out[s:s + len(block)] = block
    return out


def _pick(n: int, need: int) -> np.ndarray:
    """``need`` distinct indices spread evenly over ``range(n)`` (``n >= need``)."""
    return np.unique(np.round(np.linspace(0, n - 1, need)).astype(np.int64)) if need > 1 else np.zeros(need, np.int64)


def _slices(recording: Any, sensor_size: Optional[Sequence[int]], window_us: int, need: int, seed: int
            ) -> Tuple[List[Tuple[int, int]], Callable[[int, int], np.ndarray], Tuple[int, int], str, Callable[[], None]]:
    """The ``need`` windows to time, a reader of one window, the sensor size, a source label and a closer."""
    if recording is None:
        from ..events import synthetic_stream
        from .._checks import sensor as _sensor

        size = _sensor(DEFAULT_SENSOR if sensor_size is None else sensor_size)
        stream = synthetic_stream(size, duration_us=need * window_us, seed=seed)
        t = stream["t"]

        def read_slice(t0: int, t1: int) -> np.ndarray:
            return stream[np.searchsorted(t, t0, "left"):np.searchsorted(t, t1, "left")]

        wins = [(k * window_us, (k + 1) * window_us) for k in range(need)]
        return wins, read_slice, size, f"synthetic stream {size[0]} x {size[1]}, 1 M events/s", lambda: None
    from ..io import EventRecording

    rec, close = recording, (lambda: None)
    if not isinstance(recording, EventRecording):
        if not Path(recording).exists():
            raise FileNotFoundError(f"recording not found: {recording}")
        rec = EventRecording(recording, sensor_size)
        close = rec.close
    try:
        table = rec.windows(window_us)
        n = len(table)
        if n < need:
            raise LatencyError(
                f"{rec.path or rec.name}: {n} complete {window_us / 1000:g} ms window(s), but warmup + repeats needs {need} "
                f"distinct ones (no window is reused); pass repeats + warmup <= {n} (--repeats, --warmup) or a shorter window")
    except BaseException:
        close()
        raise
    wins = [(int(a), int(b)) for a, b in table[_pick(n, need)]]
    return wins, rec.read_raw, tuple(rec.sensor_size), str(rec.path or rec.name), close  # type: ignore[return-value]


def _device_name(dev: Any) -> str:
    import torch

    if dev.type == "cuda":
        return torch.cuda.get_device_name(dev)
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return f"{line.split(':', 1)[1].strip()} ({os.cpu_count()} CPUs)"
    except OSError:
        pass
    return f"{platform.processor() or platform.machine()} ({os.cpu_count()} CPUs)"


def measure(model: Any, *, device: str = "cpu", recording: Union[None, PathLike, Any] = None,
            sensor_size: Optional[Sequence[int]] = None, window_us: int = 50_000, gallery: int = DEFAULT_GALLERY,
            repeats: int = 50, warmup: int = 10, seed: int = 0, progress: bool = False,
            model_name: Optional[str] = None) -> LatencyReport:
    """Times ``repeats`` queries (after ``warmup``) of ``model`` on ``device``, one window at a time.

    ``recording`` is a path or an open :class:`megaevent.io.EventRecording` (``sensor_size`` where
    the file states none), or ``None`` for a synthetic stream of ``sensor_size`` (default 346 x 260).
    The model is moved to ``device`` and put in eval mode. Raises ``LatencyError`` for a recording
    with fewer than ``warmup + repeats`` complete windows, for CUDA asked but absent and for a gallery
    over half the available memory; ``FileNotFoundError`` for a missing recording.
    """
    import torch

    from ..frames import accumulate
    from ..retrieval import Index

    for name, value, low in (("gallery", gallery, 1), ("repeats", repeats, 1), ("warmup", warmup, 0), ("window_us", window_us, 1)):
        if int(value) != value or value < low:
            raise ValueError(f"{name} must be a whole number >= {low}, got {value!r}")
    dev = torch.device(device)
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise LatencyError("CUDA was asked for but torch sees no CUDA device")
    dim, size = int(model.descriptor_dim), int(model.image_size)
    check_gallery_memory(gallery, dim)
    wins, read, sensor, source, close = _slices(recording, sensor_size, int(window_us), int(warmup) + int(repeats), seed)
    try:
        model = model.to(dev).eval()
        cuda = dev.type == "cuda"
        sync = torch.cuda.synchronize if cuda else (lambda: None)
        autocast = (lambda: torch.autocast("cuda", dtype=torch.float16)) if cuda else contextlib.nullcontext
        g = random_gallery(gallery, dim, seed)
        index = Index.build(g, kind="flat")
        with torch.inference_mode():
            g_torch = torch.from_numpy(g).to(dev)  # shares g's memory on the CPU
        del g
        times: Dict[str, List[float]] = {s: [] for s in (*STAGES, "total", "authors")}
        events: List[int] = []
        mismatches = 0
        bar = None
        if progress:
            try:
                from tqdm import tqdm

                bar = tqdm(total=len(wins), unit="query", desc=f"latency {dev.type}", leave=False)
            except ImportError:
                bar = None
        clock = time.perf_counter
        for k, (t0, t1) in enumerate(wins):
            sync()
            a = clock()
            ev = read(t0, t1)
            b = clock()
            frame = accumulate(ev, sensor)
            c = clock()
            x = model.preprocess(frame)
            d = clock()
            with torch.inference_mode(), autocast():
                q = model(x.to(dev))
            sync()
            e = clock()
            ours, t_ours, theirs, t_theirs = 0, 0.0, 0, 0.0
            for which in ((0, 1) if k % 2 == 0 else (1, 0)):  # alternate which matching runs first
                sync()
                m0 = clock()
                if which == 0:
                    _, ids = index.search(q.float().cpu().numpy(), 1)
                    ours = int(ids[0, 0])
                    t_ours = clock() - m0
                else:
                    with torch.inference_mode():
                        theirs = int((q.float() @ g_torch.T).argmax())  # .item() waits for the device
                    sync()
                    t_theirs = clock() - m0
            if bar is not None:
                bar.update(1)
            if k < warmup:
                continue
            spans = (b - a, c - b, d - c, e - d, t_ours)
            for s, dt in zip(STAGES, spans):
                times[s].append(dt)
            times["total"].append(sum(spans))
            times["authors"].append(t_theirs)
            events.append(len(ev))
            mismatches += ours != theirs
        if bar is not None:
            bar.close()
    finally:
        close()
    timed = wins[warmup:]
    return LatencyReport(
        device=dev.type, stages_ms={s: _summary(times[s]) for s in STAGES}, total_ms=_summary(times["total"]),
        authors_match_ms=_summary(times["authors"]), match_agreement=1.0 - mismatches / len(timed), gallery=int(gallery),
        repeats=int(repeats), warmup=int(warmup), model=model_name or _model_label(model), image_size=size,
        sensor_size=(int(sensor[0]), int(sensor[1])), source=source, mismatches=int(mismatches), descriptor_dim=dim,
        window_us=int(window_us), events_median=float(np.median(events)), threads=int(torch.get_num_threads()),
        device_name=_device_name(dev), windows=timed)


def _model_label(model: Any) -> str:
    try:
        from ..model.config import backbone_name

        return backbone_name(model.vit) or "custom ViT"
    except (AttributeError, ImportError):
        return type(model).__name__


def format_table(reports: List[LatencyReport]) -> str:
    """A Markdown table, one column per report (device): ``median / p90 / min`` ms per stage,
    the total, the authors' match and the top-1 agreement of the two matchings."""
    def cell(s: Dict[str, float]) -> str:
        return f"{s['median']:.2f} / {s['p90']:.2f} / {s['min']:.2f}"

    head = ["stage (ms: median / p90 / min)"] + [r.device for r in reports]
    rows = [[s] + [cell(r.stages_ms[s]) for r in reports] for s in STAGES]
    rows.append(["**total** (read+render+tensor+encode+match)"] + [f"**{cell(r.total_ms)}**" for r in reports])
    rows.append([AUTHORS_ROW] + [cell(r.authors_match_ms) for r in reports])
    rows.append(["top-1 agreement (ours vs authors)"] + [f"{r.repeats - r.mismatches}/{r.repeats}" for r in reports])
    lines = ["| " + " | ".join(head) + " |", "| " + " | ".join(["---"] + ["---:"] * len(reports)) + " |"]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines)


__all__ = ["AUTHORS_ROW", "STAGES", "LatencyError", "LatencyReport", "available_memory", "check_gallery_memory",
           "format_table", "measure", "random_gallery"]
