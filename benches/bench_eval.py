"""Is frame rendering ever the bottleneck of ``megaevent eval``? Frames/s rendered against forwards/s.

For each sensor (DAVIS346 as Brisbane, EVK4 1280 x 720 as NYC), a synthetic recording at a
real event rate is cut into 50 ms windows and rendered the way ``megaevent eval``'s DataLoader
workers do it: ``EventRecording.iter_windows`` (Rust kernels) then the model's preprocessing
(normalise + bicubic resize to 322), on one thread, as one worker has. Beside it, in the same
run, the MegaEvent forward on the same machine at batch 16, ViT/S and ViT/B, 2 threads. The
ratio says how many workers keep one forward busy; below 1 rendering is the bottleneck.

    python -m benches.bench_eval                 # both sensors, ViT/S and ViT/B
    python -m benches.bench_eval --quick         # ViT/S only, fewer repeats
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

import numpy as np

SENSORS = {"davis346": ((346, 260), 1_000_000), "evk4": ((1280, 720), 6_000_000)}  # events per second


def _stream(sensor, rate: int, seconds: float) -> np.ndarray:
    from megaevent.events import synthetic_stream

    return synthetic_stream(sensor, duration_us=int(seconds * 1e6), rate_hz=float(rate))


def render_rate(sensor, rate: int, seconds: float, repeats: int) -> dict:
    import torch

    from megaevent.io import EventRecording
    from megaevent.model import preprocess

    torch.set_num_threads(1)
    ev = _stream(sensor, rate, seconds)
    times_render, times_full = [], []
    for _ in range(repeats):
        with EventRecording(ev, sensor) as rec:
            t0 = time.perf_counter()
            frames = [f for b in rec.iter_windows(50_000, prefetch=False) for f in b.frames]
            t1 = time.perf_counter()
            for s in range(0, len(frames), 16):
                preprocess(frames[s:s + 16], 322)
            t2 = time.perf_counter()
        times_render.append((t1 - t0) / len(frames))
        times_full.append((t2 - t0) / len(frames))
    torch.set_num_threads(2)
    return {"frames": len(frames), "events_per_s": len(ev) / seconds, "render_fps": 1 / statistics.median(times_render),
            "render_preprocess_fps": 1 / statistics.median(times_full)}


def forward_rate(backbone: str, repeats: int) -> float:
    import torch

    from megaevent.model import MegaEvent

    torch.set_num_threads(2)
    torch.manual_seed(0)
    net = MegaEvent(backbone).eval()
    x = torch.randn(16, 3, 322, 322)
    times = []
    with torch.inference_mode():
        net(x)
        for _ in range(repeats):
            t0 = time.perf_counter()
            net(x)
            times.append(time.perf_counter() - t0)
    return 16 / statistics.median(times)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--json")
    args = ap.parse_args()
    repeats = 2 if args.quick else 3
    backbones = ["vits14"] if args.quick else ["vits14", "vitb14"]
    fwd = {b: forward_rate(b, repeats) for b in backbones}
    rows = []
    for name, (sensor, rate) in SENSORS.items():
        r = render_rate(sensor, rate, 10.0, repeats)
        for b, f in fwd.items():
            rows.append({"sensor": name, "backbone": b, **r, "forward_fps": f, "ratio": r["render_preprocess_fps"] / f})
    print(f"{'sensor':9} {'Mev/s':>6} {'render fps':>11} {'+preproc fps':>13} {'backbone':>8} {'forward fps':>12} {'ratio':>7}")
    for r in rows:
        print(f"{r['sensor']:9} {r['events_per_s'] / 1e6:6.1f} {r['render_fps']:11.0f} {r['render_preprocess_fps']:13.0f} "
              f"{r['backbone']:>8} {r['forward_fps']:12.2f} {r['ratio']:6.0f}x")
    print("ratio: frames one worker thread renders and preprocesses per forward frame on 2 threads (>= 1: never the bottleneck)")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(rows, f, indent=2)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
