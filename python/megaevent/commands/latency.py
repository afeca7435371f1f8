"""``megaevent latency``: the paper's descriptor-to-match latency, one query at a time.

    megaevent latency                                   # ViT/S, random weights, synthetic 346 x 260 stream
    megaevent latency --recording drive.raw --sensor-size 1280 720 --checkpoint megaevent_vitb14.pt --json lat.json

Per query: read (one window of raw events), render (accumulate), tensor (preprocess), encode (to
device + forward), match (top-1, flat index over a resident gallery of random unit descriptors),
and beside it the authors' torch matmul + argmax on the same gallery. Prints a Markdown table of
median / p90 / min ms per stage and device (see ``megaevent.eval.latency``).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import List

from ._args import count, failure, positive_int

NAME = "latency"
HELP = "descriptor-to-match latency per query: read / render / tensor / encode / match (median of distinct windows)"
EPILOG = ("Without --checkpoint the network has random weights (its speed does not depend on them). --device auto measures "
          "the CPU, and CUDA as well when present. The gallery (random unit descriptors of the model's width, seeded) is "
          "held twice, in the flat index and as a torch tensor for the authors' matmul + argmax; a gallery over half the "
          "available memory is refused. Every timed and warm-up window is distinct: a recording needs at least "
          "--warmup + --repeats complete windows."
          " Exit codes: 0 measured, 1 the measurement failed, 2 bad arguments, paths or a recording too short, 130 interrupted.")






def _positive_ms(text: str) -> float:
    """argparse type: a window length in ms, at least 1 µs."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"invalid number: {text!r}") from None
    if not value * 1000 >= 1:  # also refuses NaN
        raise argparse.ArgumentTypeError(f"must be a positive length of at least 0.001 ms, got {text}")
    return value


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.epilog = EPILOG
    p.add_argument("--recording", metavar="FILE", default=None, help="event file to read windows from (default: a synthetic stream)")
    p.add_argument("--sensor-size", type=positive_int, nargs=2, metavar=("W", "H"),
                   help="sensor size: for a file that states none, or of the synthetic stream (default 346 260)")
    model = p.add_mutually_exclusive_group()
    model.add_argument("--checkpoint", metavar="CKPT", default=None, help="any checkpoint MegaEvent.from_checkpoint loads")
    model.add_argument("--backbone", choices=["vits14", "vitb14"], default="vits14",
                       help="random-weight network of this backbone (default: %(default)s)")
    p.add_argument("--device", choices=["auto", "cpu", "cuda"], default="auto",
                   help="auto: the CPU, plus CUDA when present (default: %(default)s)")
    p.add_argument("--gallery", type=positive_int, default=83_952, help="gallery rows (default: %(default)s)")
    p.add_argument("--repeats", type=positive_int, default=50, help="timed windows, all distinct (default: %(default)s)")
    p.add_argument("--warmup", type=count, default=10, help="distinct warm-up windows before them (default: %(default)s)")
    p.add_argument("--window-ms", type=_positive_ms, default=50.0, help="window length (default: %(default)s)")
    p.add_argument("--json", metavar="OUT.json", default=None, help="also write the reports as JSON (atomically)")
    p.add_argument("--threads", type=positive_int, default=None, help="torch (and faiss) CPU threads (default: torch's own)")
    p.add_argument("--seed", type=int, default=0, help="seed of the gallery, the synthetic stream and random weights")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


_fail = failure("latency", 2)


def run(args: argparse.Namespace) -> int:
    if args.recording is not None and not Path(args.recording).exists():
        return _fail(f"recording not found: {args.recording}")
    if args.checkpoint is not None and not Path(args.checkpoint).exists():
        return _fail(f"checkpoint not found: {args.checkpoint}")
    try:
        import torch

        from ..eval.latency import LatencyError, format_table, measure
        from ..io import RecordingError
        from ..model import MegaEvent
        from ..retrieval import Index  # noqa: F401  (faiss, checked before any work)
    except ImportError as exc:
        return _fail(f"needs the model, io and eval extras ({exc}): pip install 'megaevent[model,io,eval]'")

    if args.threads is not None:
        torch.set_num_threads(args.threads)
        try:
            import faiss

            faiss.omp_set_num_threads(args.threads)
        except (ImportError, AttributeError):
            pass
    if args.device == "cuda" and not torch.cuda.is_available():
        return _fail("--device cuda: torch sees no CUDA device")
    devices: List[str] = ["cpu"] if args.device in ("auto", "cpu") else []
    if args.device == "cuda" or (args.device == "auto" and torch.cuda.is_available()):
        devices.append("cuda")
    try:
        if args.checkpoint is not None:
            net = MegaEvent.from_checkpoint(args.checkpoint)
            from ..model.config import backbone_name

            label = f"{Path(args.checkpoint).name} ({backbone_name(net.vit) or 'custom ViT'})"
        else:
            torch.manual_seed(args.seed)
            net = MegaEvent(args.backbone)
            label = f"{args.backbone} (random weights)"
    except (OSError, ValueError, TypeError, RuntimeError) as exc:
        return _fail(f"cannot load checkpoint {args.checkpoint}: {exc}")
    reports = []
    for dev in devices:
        try:
            reports.append(measure(net, device=dev, recording=args.recording,
                                   sensor_size=None if args.sensor_size is None else tuple(args.sensor_size),
                                   window_us=max(1, round(args.window_ms * 1000)), gallery=args.gallery,
                                   repeats=args.repeats, warmup=args.warmup, seed=args.seed,
                                   progress=not args.no_progress, model_name=label))
        except (LatencyError, RecordingError, FileNotFoundError) as exc:
            hint = " (on the command line: --sensor-size W H)" if "pass sensor_size" in str(exc) else ""
            return _fail(f"{exc}{hint}")
        except (ValueError, OSError, RuntimeError, MemoryError) as exc:
            return _fail(f"{dev}: {type(exc).__name__}: {exc}", 1)
    r = reports[0]
    print(f"{r.model}, {r.image_size} x {r.image_size}, descriptor {r.descriptor_dim}; gallery {r.gallery:,} rows; "
          f"{r.source}, {r.window_us / 1000:g} ms windows; median of {r.repeats} distinct windows after {r.warmup} warm-ups")
    print("; ".join(f"{x.device}: {x.device_name}, {x.threads} torch threads" for x in reports))
    print()
    print(format_table(reports))
    if args.json:
        from .._atomic import write_atomic

        doc = {"model": label, "checkpoint": args.checkpoint, "torch": torch.__version__,
               "reports": {x.device: x.to_dict() for x in reports}}
        try:
            write_atomic(Path(args.json), (json.dumps(doc, indent=2) + "\n").encode())
        except OSError as exc:
            return _fail(f"cannot write {args.json}: {exc.strerror or exc}", 1)
    return 0
