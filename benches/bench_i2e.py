"""I2E throughput in images/s, in one run: the published I2E in PyTorch on the CPU (``docs/i2e.md``,
the reference's convolution form) against megaevent's kernels for each output form, at
224 x 224 and 322 x 322, batch 64.

    python -m benches.bench_i2e [--threads 2] [--batch 64] [--repeat 7] [--json out.json]

Thread count applies to both sides (``RAYON_NUM_THREADS`` and ``torch.set_num_threads``); it
is set before megaevent is imported. Each figure is the median over ``--repeat`` timed batches
after a warm-up batch. PyTorch is timed on float tensors prepared in advance (its best case);
megaevent starts from the uint8 images.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time


def _args():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--batch", type=int, default=64)
    ap.add_argument("--repeat", type=int, default=7)
    ap.add_argument("--sizes", type=int, nargs="+", default=[224, 322])
    ap.add_argument("--no-torch", action="store_true", help="skip the PyTorch baseline")
    ap.add_argument("--json", help="also write the figures to this file")
    return ap.parse_args()


ARGS = _args()
os.environ["RAYON_NUM_THREADS"] = str(ARGS.threads)

import numpy as np  # noqa: E402

import megaevent.i2e as i2e  # noqa: E402

# Brief §2.1, evaluation mode: (ay, ax) -> (by, bx) per output step.
PAIRS = [((1, 1), (0, -1)), ((0, -1), (-1, 1)), ((-1, 1), (1, 0)), ((1, 0), (-1, -1)),
         ((0, 0), (0, 1)), ((0, 0), (-1, 0)), ((0, 0), (-1, 1)), ((0, 0), (-1, -1))]


def photographs(n: int, side: int, seed: int = 0) -> np.ndarray:
    """Photograph-like images: gradients, soft blobs, fine texture and a few hard edges."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:side, 0:side].astype(np.float32) / side
    out = np.empty((n, side, side, 3), dtype=np.uint8)
    for i in range(n):
        img = rng.uniform(40, 200, 3).astype(np.float32) + (rng.uniform(-80, 80) * yy + rng.uniform(-80, 80) * xx)[..., None]
        for _ in range(4):
            cy, cx, r = rng.uniform(0, 1, 3)
            img += (np.exp(-((yy - cy) ** 2 + (xx - cx) ** 2) / (0.02 + 0.1 * r)) * rng.uniform(-90, 90))[..., None]
        x0, x1 = sorted(rng.uniform(0, 1, 2))
        img[:, (xx[0] > x0) & (xx[0] < x1)] += rng.uniform(-60, 60)
        img += rng.normal(0, 7, img.shape).astype(np.float32) + (20 * np.sin(xx * side / rng.uniform(2, 6)))[..., None]
        out[i] = np.clip(img, 0, 255).astype(np.uint8)
    return out


def median_rate(fn, n_images: int, repeat: int) -> float:
    fn()  # warm-up: thread pools, page faults of reused buffers
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return n_images / statistics.median(times)


def torch_i2e():
    import torch
    import torch.nn.functional as F

    torch.set_num_threads(ARGS.threads)
    weight = torch.zeros(8, 1, 3, 3)
    for t, ((ay, ax), (by, bx)) in enumerate(PAIRS):
        weight[t, 0, ay + 1, ax + 1] = -1
        weight[t, 0, by + 1, bx + 1] = 1

    @torch.no_grad()
    def forward(img, ratio=0.12):  # img: float [B, 3, H, W] in [0, 1]
        v, _ = torch.max(img, 1, keepdim=True)
        v = F.pad(v, (1, 1, 1, 1), mode="replicate")
        rng = (v.amax(dim=(2, 3), keepdim=True) - v.amin(dim=(2, 3), keepdim=True)).unsqueeze(0)
        d = F.conv2d(v, weight).permute(1, 0, 2, 3)
        out = torch.stack([d * d.ge(0).float(), -d * d.lt(0).float()], dim=2)
        return out.ge(rng * ratio)

    return torch, forward


def main() -> int:
    rows = []
    torch_mod = None if ARGS.no_torch else torch_i2e()
    n = ARGS.batch
    print(f"megaevent I2E, batch {n}, {ARGS.threads} threads (images/s, median of {ARGS.repeat})")
    for side in ARGS.sizes:
        imgs = photographs(n, side, seed=side)
        fig = {"size": side}
        if torch_mod is not None:
            torch, forward = torch_mod
            x = torch.from_numpy(imgs).permute(0, 3, 1, 2).float().div(255).contiguous()
            ref = forward(x).numpy()
            assert np.array_equal(ref, i2e.kernel(imgs)), "PyTorch and megaevent disagree"
            fig["torch_bool"] = median_rate(lambda: forward(x), n, max(3, ARGS.repeat // 2))
        out = np.empty((8, n, 2, side, side), dtype=bool)
        fig["bool_array"] = median_rate(lambda: i2e.kernel(imgs), n, ARGS.repeat)
        fig["bool_array_out"] = median_rate(lambda: i2e.kernel(imgs, out=out), n, ARGS.repeat)
        fig["events_published"] = median_rate(lambda: i2e.to_events(imgs, "published"), n, ARGS.repeat)
        fig["events_saccade"] = median_rate(lambda: i2e.to_events(imgs, "saccade"), n, ARGS.repeat)
        fig["fused_published"] = median_rate(lambda: i2e.to_frames(imgs, "accumulate", "published"), n, ARGS.repeat)
        fig["fused_saccade"] = median_rate(lambda: i2e.to_frames(imgs, "accumulate", "saccade"), n, ARGS.repeat)
        cells = i2e.kernel(imgs)
        fig["event_rate_published"] = float(cells.mean())
        fig["events_per_image_saccade"] = float(np.mean([len(e) for e in i2e.to_events(imgs[:8], "saccade")]))
        rows.append(fig)
        print(f"\n{side} x {side}   (published event rate {fig['event_rate_published']:.3f} of cells, "
              f"saccade {fig['events_per_image_saccade']:.0f} events/image)")
        base = fig.get("torch_bool")
        for key, label in [
            ("torch_bool", "PyTorch CPU, bool array (reference form)"),
            ("bool_array", "bool array (8, N, 2, H, W), fresh array"),
            ("bool_array_out", "bool array, reused out="),
            ("events_published", "event list, published"),
            ("events_saccade", "event list, saccade"),
            ("fused_published", "fused accumulate frame, published"),
            ("fused_saccade", "fused accumulate frame, saccade"),
        ]:
            if key not in fig:
                continue
            speed = f"  {fig[key] / base:7.1f}x PyTorch" if base and key != "torch_bool" else ""
            mbs = f"  ({fig[key] * 16 * side * side / 1e9:.1f} GB/s written)" if key.startswith("bool") else ""
            print(f"  {label:45s} {fig[key]:10.0f}{speed}{mbs}")
    r224 = next((r for r in rows if r["size"] == 224), None)
    if r224:
        print("\ntargets at 224 (2 cores):")
        print(f"  fused image->frame >= 10,000 img/s: {r224['fused_published']:.0f} "
              f"{'met' if r224['fused_published'] >= 10_000 else 'NOT met'}")
        if "torch_bool" in r224:
            ratio = r224["bool_array"] / r224["torch_bool"]
            print(f"  bool array >= 50x PyTorch: {ratio:.1f}x {'met' if ratio >= 50 else 'NOT met'}")
    if ARGS.json:
        with open(ARGS.json, "w") as f:
            json.dump({"threads": ARGS.threads, "batch": n, "rows": rows}, f, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
