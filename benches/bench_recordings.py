"""Rendering every 50 ms window of a real recording: megaevent.io vs eventcv's own reader, one run.

    python -m benches.bench_recordings [--seconds 60] [--reps accumulate,histogram] [--keep]

The EVT 2.0 sample (``prophesee_evt2/sparklers_evt2.raw``, 96 ms, 640 x 480), the two EVT 3.0
samples (``prophesee_evt3/``: pedestrians, 45 ms, and sample, 9 ms but 25 M events/s, 1280 x 720)
and the AEDAT 4.0 sample (``aedat4/aestream_sample_davis346.aedat4``, 130 ms, 346 x 260) of
../shared/data/events are looped to about ``--seconds`` of recording (the dense EVT 3.0 sample
to at most ``--evt3-mib``) and written to temporary files: the EVT ones word by word (their
TIME_HIGH words shifted, so the file is a valid longer recording; EVT 3.0's wrap every 2^24 µs
as a camera's do), the AEDAT 4.0 one through eventcv's writer. Then, on the same file and in
the same run:

* megaevent: ``EventRecording.iter_windows(50 ms, rep)`` — the Rust core decodes the EVT 2.0
  and 3.0 files' range of each batch (eventcv decodes the AEDAT 4.0 one), the Rust kernels render a batch
  of windows (up to 32, at most about 2 M events) per ``render_table`` call;
* eventcv: ``eventcv.open(path, dt_ms=50, repr=...)``, rendered 32 frames per ``batch()`` call
  (accumulate is eventcv's ``redblue``, countmask its ``countmask``, histogram its ``polarity``,
  voxel its ``voxel``);
* kernels only: the ``render_table`` calls of that path alone (each batch read first, untimed).

Prints frames/s, events/s and the ratios (best of ``--repeat`` interleaved runs). Not a test:
the figures belong in notes.
"""

from __future__ import annotations

import argparse
import functools
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
SHARED = Path(os.environ.get("MEGAEVENT_SHARED", ROOT.parent / "shared")) / "data" / "events"
EVENTCV_REPR = {"accumulate": "redblue", "countmask": "countmask", "histogram": "polarity", "voxel": "voxel"}


def _raw_words(src: Path, dtype: str):
    """``src``'s '%' header and its payload as words."""
    data = src.read_bytes()
    pos = 0
    while data[pos:pos + 1] == b"%":
        pos = data.index(b"\n", pos) + 1
    return data[:pos], np.frombuffer(data[pos:], dtype)


def _write_copies(dst: Path, head: bytes, words: np.ndarray, shift: int, base: np.ndarray, span: int, copies: int) -> int:
    """``head`` then ``copies`` copies of ``words``, copy k's TIME_HIGH words (type 8, data below
    bit ``shift``) holding ``base + k * span``."""
    high = (words >> shift) == 0x8
    mask = (1 << shift) - 1
    with open(dst, "wb") as f:
        f.write(head)
        for k in range(copies):
            out = words.copy()
            out[high] = (0x8 << shift) | ((base + k * span) & mask).astype(words.dtype)
            f.write(out.tobytes())
    return copies


def loop_evt2(src: Path, dst: Path, seconds: float) -> int:
    """Repeats an EVT 2.0 payload, adding the span to every TIME_HIGH word (one unit = 64 µs)."""
    head, words = _raw_words(src, "<u4")
    base = (words[(words >> 28) == 0x8] & 0x0FFFFFFF).astype(np.int64)
    span = int(base[-1] - base[0]) + 1
    return _write_copies(dst, head, words, 28, base, span, int(np.ceil(seconds * 1e6 / (span * 64))))


def loop_evt3(src: Path, dst: Path, seconds: float, max_bytes: int = 1 << 62) -> int:
    """Repeats an EVT 3.0 payload from its first TIME_HIGH, adding the span to every TIME_HIGH
    word (one unit = 4096 µs, 12 bits that wrap)."""
    head, words = _raw_words(src, "<u2")
    words = words[int(np.flatnonzero((words >> 12) == 0x8)[0]):]  # what precedes it would join the last copy
    th = (words[(words >> 12) == 0x8] & 0xFFF).astype(np.int64)
    base = th + 4096 * np.concatenate([[0], np.cumsum(np.diff(th) <= -4085)])  # the sample's own wraps
    span = int(base[-1] - base[0]) + 1
    copies = max(1, min(int(np.ceil(seconds * 1e6 / (span * 4096))), max_bytes // words.nbytes))
    return _write_copies(dst, head, words, 12, base, span, copies)


def loop_aedat4(src: Path, dst: Path, seconds: float) -> int:
    import eventcv

    stream = eventcv.load(str(src))
    rows = stream.numpy().astype(np.int64)
    span = int(rows[-1, 2] - rows[0, 2]) + 1
    copies = int(np.ceil(seconds * 1e6 / span))
    looped = np.concatenate([rows + np.array([0, 0, k * span, 0]) for k in range(copies)])
    eventcv.from_numpy(looped, sensor_size=tuple(stream.sensor_size), time_unit="us").save(str(dst))
    return copies


def ours(path: Path, size, rep: str):
    from megaevent.io import EventRecording

    with EventRecording(path, size) as rec:
        start = time.perf_counter()
        frames = events = 0
        for batch in rec.iter_windows(50_000, rep):
            frames += len(batch)
            events += int(batch.n_events.sum())
        return time.perf_counter() - start, frames, events


def kernels_only(path: Path, size, rep: str):
    """The render_table calls of iter_windows alone: each batch is read first, untimed."""
    from megaevent import frames as fr
    from megaevent.io import EventRecording

    with EventRecording(path, size) as rec:
        wins = rec.windows(50_000)
        step = rec._default_batch(wins, rep, 5)
        seconds, n, events = 0.0, 0, 0
        for b in range(0, len(wins), step):
            ev, table = rec._batch_events(wins[b:b + step], None)
            start = time.perf_counter()
            n += len(fr.render_table(ev, size, table, rep))
            seconds += time.perf_counter() - start
            events += int((table[:, 1] - table[:, 0]).sum())
    return seconds, n, events


def theirs(path: Path, size, rep: str):
    import eventcv

    reader = eventcv.open(str(path), dt_ms=50, repr=EVENTCV_REPR[rep], sensor_size=tuple(size))
    n = reader.n_slices
    start = time.perf_counter()
    for b in range(0, n, 32):
        reader.batch(list(range(b, min(n, b + 32))))
    seconds = time.perf_counter() - start
    return seconds, n, int(reader.n_events)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=60.0, help="recording length after looping (default: %(default)s)")
    ap.add_argument("--reps", default="accumulate,histogram", help=f"comma-separated, of {sorted(EVENTCV_REPR)}")
    ap.add_argument("--repeat", type=int, default=2, help="best of this many runs per path, interleaved (default: %(default)s)")
    ap.add_argument("--evt3-mib", type=float, default=200.0, help="the dense EVT 3.0 sample's looped size cap (default: %(default)s)")
    ap.add_argument("--only", default="", help="comma-separated words; run only the inputs whose label holds one (e.g. EVT3)")
    ap.add_argument("--keep", action="store_true", help="keep the looped files (printed)")
    args = ap.parse_args()
    if not SHARED.is_dir():
        print(f"the samples are not at {SHARED} (set MEGAEVENT_SHARED)", file=sys.stderr)
        return 2
    reps = [r.strip() for r in args.reps.split(",") if r.strip()]
    tmp = Path(tempfile.mkdtemp(prefix="megaevent-bench-"))
    dense = functools.partial(loop_evt3, max_bytes=int(args.evt3_mib * 2**20))
    inputs = [("EVT 2.0 sparklers", SHARED / "prophesee_evt2/sparklers_evt2.raw", tmp / "looped.raw", loop_evt2, (640, 480)),
              ("EVT3 pedestrians", SHARED / "prophesee_evt3/expelliarmus_evt3_pedestrians_5000.raw", tmp / "ped3.raw", loop_evt3, (1280, 720)),
              ("EVT3 sample (dense)", SHARED / "prophesee_evt3/expelliarmus_evt3_sample.raw", tmp / "dense3.raw", dense, (1280, 720)),
              ("AEDAT 4.0 davis346", SHARED / "aedat4/aestream_sample_davis346.aedat4", tmp / "looped.aedat4", loop_aedat4, (346, 260))]
    only = [w.strip() for w in args.only.split(",") if w.strip()]
    inputs = [i for i in inputs if not only or any(w in i[0] for w in only)]
    print(f"{os.cpu_count()} CPUs; looping the samples to about {args.seconds:.0f} s in {tmp}")
    try:
        for label, src, dst, loop, size in inputs:
            t = time.perf_counter()
            copies = loop(src, dst, args.seconds)
            print(f"\n{label}: {copies} copies, {dst.stat().st_size / 2**20:.0f} MiB, written in {time.perf_counter() - t:.1f} s")
            print(f"  {'path':<46} {'s':>7} {'frames':>7} {'frames/s':>9} {'M ev/s':>8} {'vs eventcv':>11}")
            for rep in reps:
                paths = ((f"eventcv open(dt_ms=50, repr={EVENTCV_REPR[rep]!r})", theirs),
                         (f"megaevent iter_windows({rep!r})", ours),
                         (f"megaevent kernels only ({rep})", kernels_only))
                best: dict = {}
                for _ in range(args.repeat):  # interleaved, so a busy spell of the machine hits every path
                    for name, fn in paths:
                        run = fn(dst, size, rep)
                        if name not in best or run[0] < best[name][0]:
                            best[name] = run
                base = best[paths[0][0]]
                for name, _ in paths:
                    sec, n, ev = best[name]
                    ratio = (n / sec) / (base[1] / base[0])
                    print(f"  {name:<46} {sec:7.2f} {n:7d} {n / sec:9.1f} {ev / sec / 1e6:8.1f} {ratio:10.2f}x")
    finally:
        if args.keep:
            print(f"kept {tmp}")
        else:
            for p in tmp.iterdir():
                p.unlink()
            tmp.rmdir()
    return 0


if __name__ == "__main__":
    sys.exit(main())
