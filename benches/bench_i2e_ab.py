"""Interleaved A/B of several builds of the Rust core in one process: the fused I2E at 224
(accumulate frames, published and saccade variants), one batch per build in turn, the order
reversed every round so drift on a shared machine falls on every build alike.

    python -m benches.bench_i2e_ab OLD=path/to/old_core.so [NAME=other.so ...] [--rounds 15]

The build on ``PYTHONPATH`` (``megaevent._core``) runs as ``new``; every ``NAME=path`` is a copy
of ``lib_core.so`` from another build, loaded under its own module name. Prints each build's
median img/s with its interquartile range and its min-max; checks that all builds give the same
frames first. ``RAYON_NUM_THREADS`` defaults to 2.
"""

from __future__ import annotations

import importlib.machinery
import importlib.util
import os
import statistics
import sys
import time

os.environ.setdefault("RAYON_NUM_THREADS", "2")
ROUNDS = int(sys.argv[sys.argv.index("--rounds") + 1]) if "--rounds" in sys.argv else 15
OTHERS = [a.split("=", 1) for a in sys.argv[1:] if "=" in a]
sys.argv = sys.argv[:1]  # bench_i2e parses its own arguments on import

import numpy as np  # noqa: E402

import megaevent.i2e as i2e  # noqa: E402
from benches.bench_i2e import photographs  # noqa: E402
from megaevent import _core as new  # noqa: E402


def load(path: str, name: str):
    loader = importlib.machinery.ExtensionFileLoader(name, path)
    spec = importlib.util.spec_from_file_location(name, path, loader=loader)
    module = importlib.util.module_from_spec(spec)
    loader.exec_module(module)
    return module


def main() -> int:
    cores = [("new", new)] + [(name, load(path, f"{name}._core")) for name, path in OTHERS]
    imgs = photographs(64, 224, seed=224)
    rep = i2e._representation("accumulate")
    args = {v: i2e._checked(v) for v in ("published", "saccade")}
    for v, a in args.items():
        want = new.i2e_frames(imgs, a, rep, 0, 0)
        for name, core in cores:
            assert np.array_equal(core.i2e_frames(imgs, a, rep, 0, 0), want), f"{name} differs on {v}"
    rates = {(name, v): [] for name, _ in cores for v in args}
    for r in range(ROUNDS):
        for name, core in cores if r % 2 == 0 else cores[::-1]:
            for v, a in args.items():
                t0 = time.perf_counter()
                core.i2e_frames(imgs, a, rep, 0, 0)
                rates[(name, v)].append(len(imgs) / (time.perf_counter() - t0))
    print(f"fused I2E -> accumulate frame at 224, batch 64, {os.environ['RAYON_NUM_THREADS']} threads, {ROUNDS} rounds (img/s)")
    for (name, v), xs in rates.items():
        xs.sort()
        q = len(xs) // 4
        print(f"  {name:8s} {v:9s} median {statistics.median(xs):8.0f}  IQR {xs[q]:.0f}-{xs[-1 - q]:.0f}  min-max {xs[0]:.0f}-{xs[-1]:.0f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
