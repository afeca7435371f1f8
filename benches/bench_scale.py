"""Inputs larger than memory (issue 26): a long EVT 2.0 recording through ``megaevent frames`` and
window by window, and a folder of many small images through ``megaevent convert``, with the
wall time, the throughput and the peak RSS of each child process.

    python -m benches.bench_scale                         # 1 and 4 GB .raw; 10k and 100k images
    python -m benches.bench_scale --raw-gb 30 --images 1000000 --dir /big/scratch
    python -m benches.bench_scale --only raw --raw-gb 8 --keep

(a) The EVT 2.0 sample (``prophesee_evt2/sparklers_evt2.raw``, 96 ms, 640 x 480) is looped word
by word, its TIME_HIGH words shifted, until the file has ``--raw-gb`` GB (a valid recording at the
sample's event rate, about 22 MB/s: 4 GB is ~190 s, 30 GB ~24 min; the 28-bit TIME_HIGH wraps
after 4.7 h, about 380 GB, beyond any size asked here). Then, in child processes:
``megaevent frames REC OUT --window-ms 50`` (one PNG per window) and ``EventRecording.iter_windows``
counting events. (b) ``--images`` tiny JPEGs (32 x 32, 1000 per subfolder) go through
``megaevent convert SRC DST --size 32``, then the same command again, which lists, reads the
journal and skips every image (a resume with nothing left).

Each is run at two sizes (``--raw-small-gb``, ``--images-small``) and the peak RSS ratio is
printed: memory that does not grow with the input stays near 1x while the input grows 4x or
10x. Disk: the recording, plus ~40 kB of PNG per 50 ms window, plus ~8 kB per image and its
output; everything is deleted at the end unless ``--keep``. ``--dir`` must have room (``df -h``).
Not a test: the figures belong in notes.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import List, Tuple

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
SHARED = Path(os.environ.get("MEGAEVENT_SHARED", ROOT.parent / "shared")) / "data" / "events"
SAMPLE = SHARED / "prophesee_evt2" / "sparklers_evt2.raw"
ENV = {**os.environ, "PYTHONPATH": str(ROOT / "python")}


def child(cmd: List[str]) -> Tuple[float, int, str]:
    """Runs ``cmd``; its wall seconds, its peak RSS in bytes (``wait4``'s rusage of that child
    alone) and its summary line. A failure stops the bench."""
    t = time.perf_counter()
    with tempfile.TemporaryFile("w+") as err:
        proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=err, env=ENV)
        _, status, usage = os.wait4(proc.pid, 0)
        proc.returncode = os.waitstatus_to_exitcode(status)
        wall = time.perf_counter() - t
        err.seek(0)
        text = err.read()
    if proc.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)}: exit {proc.returncode}\n{text[-3000:]}")
    lines = text.strip().splitlines()
    summary = [line for line in lines if any(w in line for w in ("converted", "wrote", "windows"))]
    return wall, usage.ru_maxrss * 1024, (summary or lines or [""])[-1]


def loop_evt2(dst: Path, size: int) -> Tuple[int, float]:
    """The sample's payload repeated until ``dst`` has about ``size`` bytes, each copy's TIME_HIGH
    words moved past the one before (one unit = 64 µs); (events, seconds recorded)."""
    from megaevent.io.headers import read_raw_header

    head = read_raw_header(SAMPLE).header_bytes
    data = SAMPLE.read_bytes()
    words = np.frombuffer(data, "<u4", offset=head)
    kind = words >> 28
    is_high = kind == 0x8
    highs = (words[is_high] & 0x0FFFFFFF).astype(np.int64)
    span = int(highs.max() - highs.min()) + 1
    copies = max(1, round((size - head) / words.nbytes))
    group = 16  # copies (~32 MB) per write, so the writer's own memory stays small
    with open(dst, "wb") as f:
        f.write(data[:head])
        for k0 in range(0, copies, group):
            n = min(group, copies - k0)
            out = np.tile(words, n)
            moved = np.tile(highs, n) + np.repeat(np.arange(k0, k0 + n, dtype=np.int64) * span, len(highs))
            out[np.tile(is_high, n)] = np.uint32(0x8 << 28) | (moved & 0x0FFFFFFF).astype(np.uint32)
            f.write(out.tobytes())
    return copies * int((kind <= 1).sum()), copies * span * 64 / 1e6


WINDOWS = """
import sys, time
from megaevent.io import open_recording
n = w = 0
with open_recording(sys.argv[1]) as rec:
    for batch in rec.iter_windows(50_000, "accumulate"):
        n += int(batch.n_events.sum()); w += len(batch)
print(f"{w} windows, {n} events", file=sys.stderr)
"""


def bench_raw(tmp: Path, gbs: List[float], keep: bool) -> None:
    print(f"\n(a) EVT 2.0 recordings looped from {SAMPLE.name}, 50 ms windows")
    print(f"  {'file':>9} {'events':>13} {'recorded':>9}  {'what':<24} {'wall s':>8} {'MB/s':>7} {'M ev/s':>7} {'peak RSS':>10}")
    rss = {}
    for gb in gbs:
        rec = tmp / f"looped-{gb:g}GB.raw"
        t = time.perf_counter()
        n_events, seconds = loop_evt2(rec, int(gb * 1e9))
        size = rec.stat().st_size
        print(f"  {size / 1e9:>7.2f}GB {n_events:>13,} {seconds:>8.0f}s  {'written':<24} {time.perf_counter() - t:>8.1f}")
        for what, cmd in (("iter_windows", [sys.executable, "-c", WINDOWS, str(rec)]),
                          ("megaevent frames", [sys.executable, "-m", "megaevent", "frames", str(rec), str(tmp / "frames"),
                                                "--window-ms", "50", "--no-progress"])):
            wall, peak, last = child(cmd)
            rss[(gb, what)] = peak
            print(f"  {'':>9} {'':>13} {'':>9}  {what:<24} {wall:>8.1f} {size / 1e6 / wall:>7.0f} {n_events / 1e6 / wall:>7.1f} "
                  f"{peak / 2**20:>7.0f}MiB   {last}")
            shutil.rmtree(tmp / "frames", ignore_errors=True)
        if not keep:
            rec.unlink()
    if len(gbs) == 2:
        for what in ("iter_windows", "megaevent frames"):
            print(f"  peak RSS {gbs[1]:g} GB / {gbs[0]:g} GB, {what}: {rss[(gbs[1], what)] / rss[(gbs[0], what)]:.2f}x "
                  f"(file {gbs[1] / gbs[0]:g}x)")


def image_folder(src: Path, n: int) -> None:
    from megaevent import _core
    from megaevent.samples import scene

    jpegs = [_core.encode_jpeg(scene(i, 32, 32), 90) for i in range(64)]
    for i in range(n):
        if i % 1000 == 0:
            (src / f"{i // 1000:04d}").mkdir(parents=True)
        (src / f"{i // 1000:04d}" / f"{i:07d}.jpg").write_bytes(jpegs[i % 64])


def bench_images(tmp: Path, counts: List[int], workers: int) -> None:
    print(f"\n(b) folders of 32 x 32 JPEGs -> megaevent convert --size 32, {workers} worker(s)")
    print(f"  {'images':>9}  {'what':<28} {'wall s':>8} {'ms/image':>9} {'images/s':>9} {'peak RSS':>10}")
    rss = {}
    for n in counts:
        src, dst = tmp / f"images-{n}", tmp / f"events-{n}"
        t = time.perf_counter()
        image_folder(src, n)
        print(f"  {n:>9,}  {'written':<28} {time.perf_counter() - t:>8.1f}")
        cmd = [sys.executable, "-m", "megaevent", "convert", str(src), str(dst), "--size", "32", "--workers", str(workers), "--no-progress"]
        for what in ("convert", "rerun (all already done)"):
            wall, peak, last = child(cmd)
            rss[(n, what)] = peak
            print(f"  {'':>9}  {what:<28} {wall:>8.1f} {wall * 1e3 / n:>9.3f} {n / wall:>9.0f} {peak / 2**20:>7.0f}MiB   {last}")
        shutil.rmtree(src)
        shutil.rmtree(dst)
    if len(counts) == 2:
        for what in ("convert", "rerun (all already done)"):
            print(f"  peak RSS {counts[1]:,} / {counts[0]:,} images, {what}: {rss[(counts[1], what)] / rss[(counts[0], what)]:.2f}x "
                  f"(images {counts[1] / counts[0]:g}x)")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--raw-gb", type=float, default=4.0, help="size of the large recording, GB (default: %(default)s; 30 for the issue's figure)")
    ap.add_argument("--raw-small-gb", type=float, default=1.0, help="size of the small recording, GB (0: skip it) (default: %(default)s)")
    ap.add_argument("--images", type=int, default=100_000, help="images of the large folder (default: %(default)s; 1000000 for the issue's)")
    ap.add_argument("--images-small", type=int, default=10_000, help="images of the small folder (0: skip it) (default: %(default)s)")
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 1, help="convert --workers (default: all CPUs)")
    ap.add_argument("--only", choices=["raw", "images"], default=None, help="run one half")
    ap.add_argument("--dir", default=None, help="scratch folder (default: the system's temporary folder)")
    ap.add_argument("--keep", action="store_true", help="keep the recordings")
    args = ap.parse_args()
    if not SAMPLE.is_file():
        print(f"the sample is not at {SAMPLE} (set MEGAEVENT_SHARED)", file=sys.stderr)
        return 2
    tmp = Path(tempfile.mkdtemp(prefix="megaevent-scale-", dir=args.dir))
    free = shutil.disk_usage(tmp).free
    print(f"{os.cpu_count()} CPUs, {os.sysconf('SC_PAGE_SIZE') * os.sysconf('SC_PHYS_PAGES') / 2**30:.0f} GiB memory; "
          f"scratch {tmp} ({free / 1e9:.0f} GB free)")
    try:
        if args.only in (None, "raw"):
            bench_raw(tmp, [g for g in (args.raw_small_gb, args.raw_gb) if g > 0], args.keep)
        if args.only in (None, "images"):
            bench_images(tmp, [n for n in (args.images_small, args.images) if n > 0], args.workers)
    finally:
        if not args.keep:
            shutil.rmtree(tmp, ignore_errors=True)
        else:
            print(f"kept {tmp}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
