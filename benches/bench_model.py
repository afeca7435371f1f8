"""CPU forward time of the MegaEvent network at 322 x 322: ViT/S and ViT/B, batch 1 and 16.

Each configuration runs in a fresh process, so its peak RSS (``ru_maxrss``) is its own. Three
RSS figures separate the costs: after importing torch + timm (the CUDA build of torch alone
maps ~0.5 GB), after building the model (+ the weights) and the peak (+ the forward's
activations). Time is the median over repeats after one warm-up forward (the minimum is kept
too: the machine is shared), split into backbone (ViT), aggregator (SALAD incl. Sinkhorn) and
projection (Linear + L2). The 1-minute load average is recorded with each run. Random weights:
a dense network's speed does not depend on their values.

    python -m benches.bench_model                      # all four configurations, 2 threads
    python -m benches.bench_model --threads 2 --json bench.json
    python -m benches.bench_model --one vitb14 16      # a single configuration
    OMP_WAIT_POLICY=PASSIVE python -m benches.bench_model   # when other jobs share the cores
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import statistics
import subprocess
import sys
import time
from typing import Dict, List

SIZE = 322
CONFIGS = [("vits14", 1), ("vits14", 16), ("vitb14", 1), ("vitb14", 16)]


def _cpu() -> str:
    try:
        with open("/proc/cpuinfo") as fh:
            return next(line.split(":", 1)[1].strip() for line in fh if line.startswith("model name"))
    except (OSError, StopIteration):
        return platform.processor() or platform.machine()


def _rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # KiB on Linux


def run_one(backbone: str, batch: int, repeats: int, threads: int) -> Dict[str, object]:
    import torch
    import torch.nn.functional as F
    from megaevent.model import MegaEvent

    torch.set_num_threads(threads)
    torch.manual_seed(0)
    rss_import = _rss_mb()
    t0 = time.perf_counter()
    model = MegaEvent(backbone).eval()
    build_s = time.perf_counter() - t0
    rss_model = _rss_mb()
    x = torch.randn(batch, 3, SIZE, SIZE)
    stages: Dict[str, List[float]] = {"backbone": [], "aggregator": [], "projection": []}
    with torch.inference_mode():
        for i in range(repeats + 1):  # the first pass is warm-up
            a = time.perf_counter()
            model.check_input(x)
            cls, patches = model.backbone.forward_tokens(x)
            b = time.perf_counter()
            s = model.aggregator(patches, cls)
            c = time.perf_counter()
            d = F.normalize(model.proj(s), dim=-1)
            e = time.perf_counter()
            if i:
                for name, dt in zip(stages, (b - a, c - b, e - c)):
                    stages[name].append(dt)
    assert d.shape == (batch, 8448)
    med = {k: statistics.median(v) for k, v in stages.items()}
    total = sum(med.values())
    fastest = min(sum(run) for run in zip(*stages.values()))
    return {
        "backbone": backbone, "batch": batch, "size": SIZE, "threads": threads, "repeats": repeats,
        "forward_ms": 1e3 * total, "forward_min_ms": 1e3 * fastest, "per_image_ms": 1e3 * total / batch,
        "share": {k: v / total for k, v in med.items()}, "stage_ms": {k: 1e3 * v for k, v in med.items()},
        "rss_import_mb": rss_import, "rss_model_mb": rss_model, "rss_peak_mb": _rss_mb(), "build_s": build_s,
        "load_avg_1m": os.getloadavg()[0],
        "params": sum(p.numel() for p in model.parameters()),
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=None, help="default: 5 at batch 1, 2 at batch 16")
    ap.add_argument("--json", help="also write the results here")
    ap.add_argument("--one", nargs=2, metavar=("BACKBONE", "BATCH"), help="run one configuration in this process")
    args = ap.parse_args()

    def repeats(batch: int) -> int:
        return args.repeats or (5 if batch == 1 else 2)

    if args.one:
        backbone, batch = args.one[0], int(args.one[1])
        print(json.dumps(run_one(backbone, batch, repeats(batch), args.threads)))
        return 0

    import torch

    # OpenMP spins at barriers by default; on a shared machine OMP_WAIT_POLICY=PASSIVE is far faster.
    print(f"MegaEvent forward at {SIZE} x {SIZE} on CPU: torch {torch.__version__}, {args.threads} threads, "
          f"OMP_WAIT_POLICY={os.environ.get('OMP_WAIT_POLICY', 'unset')}, {_cpu()}")
    header = (f"{'backbone':8} {'batch':>5} {'forward ms':>11} {'min ms':>9} {'ms/img':>8} {'backbone':>9} "
              f"{'SALAD':>6} {'proj':>6} {'RSS import/model/peak MB':>25} {'load':>5}")
    print(header)
    results = []
    for backbone, batch in CONFIGS:
        cmd = [sys.executable, __file__, "--one", backbone, str(batch), "--threads", str(args.threads)]
        if args.repeats:
            cmd += ["--repeats", str(args.repeats)]
        out = subprocess.run(cmd, check=True, capture_output=True, text=True).stdout
        r = json.loads(out.strip().splitlines()[-1])
        results.append(r)
        sh = r["share"]
        rss = f"{r['rss_import_mb']:.0f} / {r['rss_model_mb']:.0f} / {r['rss_peak_mb']:.0f}"
        print(f"{backbone:8} {batch:>5} {r['forward_ms']:>11.1f} {r['forward_min_ms']:>9.1f} {r['per_image_ms']:>8.1f} "
              f"{sh['backbone']:>8.1%} {sh['aggregator']:>6.1%} {sh['projection']:>6.1%} {rss:>25} "
              f"{r['load_avg_1m']:>5.1f}")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(results, fh, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
