"""Event-frame throughput: megaevent vs a plain NumPy implementation vs eventcv, in one run.

    python -m benches.bench_frames [--quick]

(a) one frame of 2 M events on a 1280 x 720 sensor, (a') one of 10,000 events on the same
sensor; (b) every 50 ms window of a 60 s 346 x 260 stream at 1 M events/s (1,200 frames);
(c) the time frames (surfaces, voxel grid) of the frame of (a), (c') those of the frame of (a').
Prints events/s and ratios; every eventcv time includes its frame's ``.numpy()``, since
megaevent's time includes its NumPy output. Not a test: the machines are noisy, so the figures
belong in notes, not in assertions.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from megaevent import frames
from tests import reference as ref  # the NumPy implementation the tests use
from megaevent.events import make_events  # noqa: E402

try:
    import eventcv
except ImportError:  # the peer is optional
    eventcv = None


def best(fn, repeat):
    times = []
    for _ in range(repeat):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return min(times)


def row(name, seconds, n_events, base=None):
    rate = n_events / seconds
    ratio = f"{base / seconds:8.1f}x" if base else ""
    print(f"  {name:<34} {seconds * 1e3:9.2f} ms {rate / 1e6:9.1f} M ev/s {ratio}")


def clustered(n, w, h, span_us, seed=0):
    """Events along moving edges plus noise, closer to a real scene than uniform noise."""
    rng = np.random.default_rng(seed)
    t = np.sort(rng.integers(0, span_us, n))
    edge = rng.random(n) < 0.8
    phase = (t / span_us * 4 * w) % w
    x = np.where(edge, (phase + rng.normal(0, 3, n) + rng.integers(0, 4, n) * w / 4) % w, rng.integers(0, w, n))
    y = rng.integers(0, h, n)
    return make_events(x.astype(np.int64), y, t, rng.random(n) < 0.5)


def interleaved_runs(fns, repeat):
    """Every time of each function, timed in turn within each repeat after one warm-up call, so
    that every candidate sees the same machine state (a quiet or a busy moment of a shared VM).
    Each repeat runs them in a fresh random order (fixed seed), so that no candidate always
    follows the same one: on this VM a 2-thread call right after a 50 ms single-threaded call
    (eventcv's) finds the second vCPU idle and slow to come back, and can take twice as long.
    Gives the times by name, and by name the function that ran just before each time."""
    for fn in fns.values():
        fn()
    times = {name: [] for name in fns}
    after = {name: [] for name in fns}
    order = np.random.default_rng(0)
    last = list(fns)[-1]
    for _ in range(repeat):
        for name in order.permutation(list(fns)):
            start = time.perf_counter()
            fns[name]()
            times[name].append(time.perf_counter() - start)
            after[name].append(last)
            last = name
    return times, after


def fastest(runs):
    """Best time of each function of :func:`interleaved_runs`."""
    return {name: min(v) for name, v in runs.items()}


def interleaved(fns, repeat):
    """Best time of each function, timed in turn (see :func:`interleaved_runs`)."""
    return fastest(interleaved_runs(fns, repeat)[0])


def paired(runs, after, ours, peer):
    """The ratio within each repeat (both calls ran moments apart), as a median and a range:
    the ratio of best times alone hides how much a shared VM moves it between runs. Split too by
    what ran just before ours: an eventcv call (idle second vCPU, caches full of its data) or not."""
    ratios = np.array(runs[peer]) / np.array(runs[ours])
    print(f"  {'  per repeat, peer time / ours':<34} median {np.median(ratios):.1f}x, {ratios.min():.1f}x to {ratios.max():.1f}x over {len(ratios)} repeats")
    cold = np.array([name.startswith("ecv") for name in after[ours]])
    for label, pick in (("right after an eventcv call", cold), ("after one of ours", ~cold)):
        if pick.any():
            mine = np.array(runs[ours])[pick]
            print(f"  {'    ours ' + label:<34} {mine.min() * 1e3:9.2f} ms best, {np.median(mine) * 1e3:.2f} ms median: median ratio {np.median(ratios[pick]):.1f}x over {pick.sum()}")


def ecv_frame(make):
    """An eventcv frame as a NumPy array, which is what megaevent returns: eventcv hands back
    its own frame object, whose ``.numpy()`` makes the array (about 10 ms of a sparse voxel grid here)."""
    return lambda: make().numpy()


def single_frame(repeat):
    w, h, n = 1280, 720, 2_000_000
    ev = clustered(n, w, h, 50_000)
    print(f"(a) one frame, {n:,} events, {w} x {h}")
    fns = {"me": lambda: frames.accumulate(ev, (w, h)), "me_cm": lambda: frames.countmask(ev, (w, h))}
    if eventcv is not None:
        s = eventcv.from_numpy(np.stack([ev["x"], ev["y"], ev["t"], ev["p"]], 1).astype(np.int64), sensor_size=(w, h), time_unit="us", order="xytp")
        fns.update(ecv=ecv_frame(s.redblue), ecv_cm=ecv_frame(s.countmask))
    runs, after = interleaved_runs(fns, repeat)
    t = fastest(runs)
    t_np = best(lambda: ref.accumulate(ev, w, h), max(1, repeat // 5))
    if eventcv is not None:
        row("eventcv redblue", t["ecv"], n)
        row("megaevent accumulate (vs redblue)", t["me"], n, t["ecv"])
        paired(runs, after, "me", "ecv")
        row("eventcv countmask", t["ecv_cm"], n)
        row("megaevent countmask (vs countmask)", t["me_cm"], n, t["ecv_cm"])
        paired(runs, after, "me_cm", "ecv_cm")
    row("numpy accumulate", t_np, n)
    row("megaevent accumulate (vs numpy)", t["me"], n, t_np)
    raw = ev.view(np.uint8)[: ev.nbytes // 8 * 8].view(np.uint64)
    t_read = best(lambda: raw.max(), repeat)
    print(f"  {'reading the records once (NumPy max)':<34} {t_read * 1e3:9.2f} ms   {ev.nbytes / t_read / 1e9:.1f} GB/s: the floor of any pass")


def sparse_frame(repeat):
    """A quiet 50 ms window of a 1280 x 720 camera: few events against a large sensor, where the
    per-frame passes over the sensor, not the events, set the cost."""
    w, h, n = 1280, 720, 10_000
    ev = clustered(n, w, h, 50_000, seed=2)
    print(f"(a') one sparse frame, {n:,} events, {w} x {h}")
    fns = {"me": lambda: frames.accumulate(ev, (w, h))}
    if eventcv is not None:
        s = eventcv.from_numpy(np.stack([ev["x"], ev["y"], ev["t"], ev["p"]], 1).astype(np.int64), sensor_size=(w, h), time_unit="us", order="xytp")
        fns["ecv"] = ecv_frame(s.redblue)
    t = interleaved(fns, 5 * repeat)
    t_np = best(lambda: ref.accumulate(ev, w, h), repeat)
    if eventcv is not None:
        row("eventcv redblue", t["ecv"], n)
        row("megaevent accumulate (vs redblue)", t["me"], n, t["ecv"])
    row("numpy accumulate", t_np, n)
    row("megaevent accumulate (vs numpy)", t["me"], n, t_np)


def windowed(repeat, seconds):
    w, h, rate = 346, 260, 1_000_000
    n = int(seconds * rate)
    ev = clustered(n, w, h, int(seconds * 1e6), seed=1)
    table = frames.windows(ev, 50_000)
    k = len(table)
    print(f"(b) every 50 ms window of a {seconds:.0f} s {w} x {h} stream at 1 M ev/s: {k} frames, {n:,} events")
    out_bytes = k * h * w * 3
    # The memory floor: stream the event records in once and write the frame bytes once into
    # fresh memory (NumPy's own vectorised passes), timed in turn with megaevent.
    raw = ev.view(np.uint8)[: ev.nbytes // 8 * 8].view(np.uint64)
    t = interleaved({"me": lambda: frames.render_table(ev, (w, h), table), "read": raw.max, "write": lambda: np.ones(out_bytes, np.uint8)}, repeat)
    t_me, t_read, t_write = t["me"], t["read"], t["write"]
    row("megaevent render_windows", t_me, n)
    print(f"  {'':<34} {k / t_me:9.0f} frames/s, output {out_bytes / t_me / 1e9:.2f} GB/s written")
    floor = t_read + t_write
    print(f"  {'memory floor (read events + write frames)':<34} {floor * 1e3:9.2f} ms   read {ev.nbytes / t_read / 1e9:.1f} GB/s, write {out_bytes / t_write / 1e9:.1f} GB/s")
    print(f"  {'megaevent / memory floor':<34} {t_me / floor:9.2f}x")
    # Per-call overhead: the same frames from one call per window.
    some = table[: min(k, 200)]
    t_calls = best(lambda: [frames.accumulate(ev[b:e], (w, h)) for b, e, _, _ in some], 1) * k / len(some)
    row("one frames.accumulate call per window", t_calls, n)
    row("megaevent (vs one call per window)", t_me, n, t_calls)
    t_np = best(lambda: [ref.accumulate(ev[b:e], w, h) for b, e, _, _ in table], 1)
    row("numpy, window by window", t_np, n)
    row("megaevent (vs numpy)", t_me, n, t_np)
    if eventcv is not None:
        with tempfile.TemporaryDirectory() as tmp:
            path = os.path.join(tmp, "stream.npz")
            eventcv.from_numpy(np.stack([ev["t"], ev["x"], ev["y"], ev["p"]], 1).astype(np.int64), sensor_size=(w, h), time_unit="us", order="txyp").save(path)
            reader = eventcv.open(path, dt_ms=50, repr="redblue", sensor_size=(w, h))
            # eventcv's batch path is slow (about half a second a frame here): time its first
            # 50 frames and compare per frame.
            idx = list(range(min(reader.n_slices, k, 50)))
            reader.batch(idx[:2])
            t_ecv = best(lambda: reader.batch(idx), 1) * k / len(idx)
            row(f"eventcv open(dt_ms=50).batch, scaled from {len(idx)}", t_ecv, n)
            row("megaevent (vs eventcv batch)", t_me, n, t_ecv)


def time_frames(repeat, n=2_000_000, seed=0, label="(c) time frames of the frame of (a)"):
    """The frames made from timestamps. eventcv's ``tsurf`` is the same exponential surface
    (2, H, W); its ``voxel`` has the same shape but its own weighting, so only its speed compares.
    The 10-channel surface has no eventcv peer; the fresh zeroed output is its floor."""
    w, h = 1280, 720
    ev = clustered(n, w, h, 50_000, seed=seed)
    t_end = int(ev["t"].max()) + 1
    print(f"{label}: {n:,} events, {w} x {h}")
    fns = {
        "exp": lambda: frames.exp_time_surface(ev, (w, h), 5_000.0),
        "vox": lambda: frames.voxel_grid(ev, (w, h), 5),
        "lin": lambda: frames.time_surface(ev, (w, h), 30.0),
    }
    if eventcv is not None:
        s = eventcv.from_numpy(np.stack([ev["x"], ev["y"], ev["t"], ev["p"]], 1).astype(np.int64), sensor_size=(w, h), time_unit="us", order="xytp")
        fns.update(ecv_exp=ecv_frame(lambda: s.tsurf(tau_us=5_000.0)), ecv_vox=ecv_frame(lambda: s.voxel(bins=5)))
    t = interleaved(fns, repeat)
    few = max(1, repeat // 5)
    peers = {
        "exp": ("exponential surface", lambda: ref.exp_time_surface(ev, w, h, t_end, 5_000.0), "ecv_exp", "tsurf"),
        "vox": ("voxel grid, 5 bins", lambda: ref.voxel(ev, w, h, 5), "ecv_vox", "voxel"),
        "lin": ("10-channel linear surface", lambda: ref.time_surface(ev, w, h, t_end, 30.0), None, None),
    }
    for key, (name, numpy_fn, ecv, ecv_name) in peers.items():
        if ecv in t:
            row(f"eventcv {ecv_name}", t[ecv], n)
            row(f"megaevent {name} (vs eventcv)", t[key], n, t[ecv])
        t_np = best(numpy_fn, few)
        row(f"numpy {name}", t_np, n)
        row(f"megaevent {name} (vs numpy)", t[key], n, t_np)
    row("fresh zeroed (10, H, W) float32 output", best(lambda: np.empty((10, h, w), np.float32).fill(0.0), repeat), n)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="fewer repeats and a 10 s stream")
    args = ap.parse_args()
    repeat = 3 if args.quick else 10
    print(f"threads: RAYON_NUM_THREADS={os.environ.get('RAYON_NUM_THREADS', 'all')}, cores {os.cpu_count()}")
    # Three times the repeats: a 5 ms call on a shared VM needs more tries to find its floor.
    single_frame(3 * repeat)
    sparse_frame(repeat)
    windowed(max(2, repeat // 3), 10.0 if args.quick else 60.0)
    time_frames(repeat)
    time_frames(3 * repeat, 10_000, seed=2, label="(c') time frames of the sparse frame of (a')")


if __name__ == "__main__":
    main()
