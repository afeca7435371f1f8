"""End-to-end dataset conversion: 640 x 480 JPEGs to 224 x 224 accumulate PNGs (published I2E),
through ``megaevent.convert.convert`` exactly as ``megaevent convert`` runs it.

    python -m benches.bench_convert [--images 800] [--workers 0] [--quick]

Prints images/s of the whole run (walk, plan, Rust batches, manifest) and the time per image of
each stage measured inside the core: read, decode, resize, I2E, render, encode, write. Each stage
is given as wall time and as the worker thread's CPU time; on a shared machine the wall time
grows with other people's load while the CPU time does not, so ``cores / CPU ms per image`` is
also printed as the rate the stages allow on idle cores. Rows:

* ``fused``: the default, I2E straight into the frame (I2E and render are one stage);
* ``unfused``: the event list, then the renderer (same frames; splits I2E from render);
* ``draft``: ``--draft`` JPEG decoding at 1/2 scale in the DCT domain (not bit-faithful);
* ``npz``: event streams instead of frames (no render, npz encode).

Inputs are procedurally generated street scenes (``megaevent.samples.scene``) encoded at quality
90 with 4:2:0 chroma, with texture added so that each is about 100 KB, as photos of that size are. Not a test: the figures
belong in notes.
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path
from typing import Dict

import numpy as np

from megaevent import _core
from megaevent.convert import Settings, convert
from megaevent.samples import scene


def textured(seed: int) -> np.ndarray:
    """A scene with fine texture added (asphalt, foliage, sensor noise), so that the JPEG's
    entropy-coded size, which sets the decoder's cost, is that of a photo (~100 KB)."""
    rng = np.random.default_rng(seed)
    img = scene(100 + seed, 480, 640).astype(np.float32)
    img += rng.normal(0, 7, (240, 320, 3)).repeat(2, 0).repeat(2, 1) + rng.normal(0, 3.5, img.shape)
    return np.clip(img, 0, 255).astype(np.uint8)


def make_inputs(folder: Path, n: int, distinct: int) -> None:
    """``n`` JPEGs in folders of 100, cycling through ``distinct`` generated scenes."""
    blobs = [_core.encode_jpeg(textured(i), 90) for i in range(distinct)]
    for i in range(n):
        p = folder / f"{i // 100:03d}" / f"@{551000 + i:.2f}@{4181000 + i:.2f}@10@S@.jpg"
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_bytes(blobs[i % distinct])


def run(name: str, src: Path, out: Path, settings: Settings, workers: int, fused: bool = True) -> Dict[str, float]:
    shutil.rmtree(out, ignore_errors=True)
    start = time.perf_counter()
    s = convert(src, out, settings, workers=workers, progress=False, fused=fused)
    wall = time.perf_counter() - start
    assert s.ok and s.converted > 0, s.describe()
    n = s.converted
    cores = workers or os.cpu_count() or 1
    cpu_ms = {k: v * 1e3 / n for k, v in s.stage_cpu_seconds.items()}
    wall_ms = {k: v * 1e3 / n for k, v in s.stage_seconds.items()}
    total_cpu = sum(cpu_ms.values())
    size = sum(p.stat().st_size for p in out.rglob("*.png")) + sum(p.stat().st_size for p in out.rglob("*.npz"))
    print(f"\n{name}: {n} images in {wall:.2f} s = {n / wall:,.0f} images/s end to end "
          f"({cores} workers); stages allow {cores / total_cpu * 1e3:,.0f} images/s on idle cores; "
          f"{size / n / 1e3:.1f} KB per output")
    print(f"  {'stage':<8} {'wall ms':>8} {'cpu ms':>8} {'cpu %':>6}")
    for k in cpu_ms:
        print(f"  {k:<8} {wall_ms[k]:8.3f} {cpu_ms[k]:8.3f} {100 * cpu_ms[k] / total_cpu:5.1f}%")
    print(f"  {'total':<8} {sum(wall_ms.values()):8.3f} {total_cpu:8.3f}")
    return {"images_per_s": n / wall, "cpu_ms": total_cpu}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--images", type=int, default=800)
    ap.add_argument("--distinct", type=int, default=32, help="distinct scenes among the inputs")
    ap.add_argument("--workers", type=int, default=0, help="threads (default: all cores)")
    ap.add_argument("--quick", action="store_true", help="200 images, fused row only")
    ap.add_argument("--keep", type=Path, default=None, help="work folder to keep (default: a temporary one)")
    args = ap.parse_args()
    n = 200 if args.quick else args.images
    root = args.keep or Path(tempfile.mkdtemp(prefix="megaevent-bench-convert-"))
    try:
        src = root / "src"
        if not src.is_dir():
            t = time.perf_counter()
            make_inputs(src, n, min(args.distinct, n))
            print(f"generated {n} JPEGs 640 x 480 in {time.perf_counter() - t:.1f} s "
                  f"({sum(p.stat().st_size for p in src.rglob('*.jpg')) / n / 1e3:.0f} KB each)", file=sys.stderr)
        png = Settings(size=(224, 224), representation="accumulate", variant="published")
        print(f"cpu count {os.cpu_count()}, load average {os.getloadavg()[0]:.2f} at start")
        run("fused", src, root / "out", png, args.workers)
        if not args.quick:
            run("unfused", src, root / "out", png, args.workers, fused=False)
            run("draft", src, root / "out", Settings(size=(224, 224), draft=True), args.workers)
            run("npz", src, root / "out", Settings(format="npz", size=(224, 224)), args.workers)
        print(f"load average {os.getloadavg()[0]:.2f} at end")
    finally:
        if args.keep is None:
            shutil.rmtree(root, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
