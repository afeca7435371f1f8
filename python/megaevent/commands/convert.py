"""``megaevent convert SRC DST``: a folder of images to event streams (``.npz``) or event frames (PNG).

    megaevent convert                                   # the built-in sample set -> ./megaevent-out
    megaevent convert sfxl/ sfxl-events/ --size 224     # 224 x 224 accumulate PNGs, published I2E
    megaevent convert sfxl/ out/ --format npz --variant saccade --saccade-ms 30 --steps 24 --radius 2 --C 0.15
    megaevent convert sfxl/ out/ --shard $SLURM_ARRAY_TASK_ID/64   # one of 64 job-array tasks

Exit status: 0 all converted; 1 some images failed (see the manifest); 2 bad arguments or paths
(a SRC that is no folder or holds no images, a destination converted with other settings, a
manifest or cluster that cannot be used); 130 interrupted (rerun to finish).
"""

from __future__ import annotations

import argparse
import re
import sys
from pathlib import Path
from typing import Optional, Tuple

from .._checks import PERCENTILE, RGB_REPRESENTATIONS
from ..i2e import Published, Saccade

NAME = "convert"
HELP = "convert a folder of images (JPEG, PNG) into synthetic event streams (.npz) or event frames (PNG)"

DEFAULT_DST = "megaevent-out"


def _size(text: str) -> Optional[Tuple[int, int]]:
    """``N`` (N x N), ``WxH``, or ``original`` (no resize)."""
    if text.lower() in ("original", "none"):
        return None
    m = re.fullmatch(r"(\d+)(?:[xX](\d+))?", text.strip())
    if not m:
        raise argparse.ArgumentTypeError(f"size must be N, WxH or 'original', got {text!r}")
    w = int(m.group(1))
    h = int(m.group(2)) if m.group(2) else w
    if w < 1 or h < 1:
        raise argparse.ArgumentTypeError(f"size must be positive, got {text!r}")
    return (w, h)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.formatter_class = argparse.RawDescriptionHelpFormatter
    p.epilog = __doc__.split("\n\n", 1)[1] if __doc__ else None
    p.add_argument("src", nargs="?", metavar="SRC", help="folder of images, walked recursively (default: the built-in sample set)")
    p.add_argument("dst", nargs="?", metavar="DST", help=f"output folder, mirroring SRC's layout (default with no SRC: ./{DEFAULT_DST})")
    out = p.add_argument_group("output")
    out.add_argument("--format", "-f", default="png", choices=["png", "npz"], help="PNG event frames or npz event streams (x, y, t, p, resolution) (default: %(default)s)")
    out.add_argument("--representation", "-r", default="accumulate", choices=RGB_REPRESENTATIONS, help="frame of PNG output (default: %(default)s)")
    out.add_argument("--percentile", type=float, default=PERCENTILE, help="normalisation percentile of the frame (default: %(default)s)")
    out.add_argument("--png-compression", default="fast", choices=["fast", "default", "best"], help="PNG output: zlib effort, fast (larger files) to best (smallest, slowest) (default: %(default)s)")
    out.add_argument("--compress", action="store_true", help="npz: deflate the arrays (np.savez_compressed)")
    geo = p.add_argument_group("size")
    size = geo.add_mutually_exclusive_group()
    size.add_argument("--size", type=_size, default=(224, 224), metavar="N|WxH", help="exact output size, or 'original' (default: 224)")
    size.add_argument("--short-side", type=int, default=None, metavar="N", help="resize the short side to N, keeping the aspect ratio (default: --size)")
    geo.add_argument("--crop", default="none", choices=["none", "center"], help="center: keep the aspect ratio and crop the centre to the output size (default: stretch)")
    geo.add_argument("--filter", default="bicubic", choices=["nearest", "box", "bilinear", "hamming", "bicubic", "lanczos"], help="resize filter, as in Pillow (default: %(default)s)")
    geo.add_argument("--draft", action="store_true", help="decode JPEGs at 1/2, 1/4 or 1/8 scale before resizing when the output is that much smaller (faster; pixels differ slightly from a full decode)")
    i2e = p.add_argument_group("I2E")
    i2e.add_argument("--variant", default="published", choices=["published", "saccade"], help="published I2E (Ma et al.) or the saccade model MegaEvent trained on (default: %(default)s)")
    i2e.add_argument("--ratio", type=float, default=Published.ratio, help="published: threshold ratio (default: %(default)s)")
    i2e.add_argument("--training", action="store_true", help="published: training mode (seeded per-step offset choice)")
    i2e.add_argument("--saccade-ms", type=float, default=Saccade.saccade_ms, help="saccade: duration (default: %(default)s)")
    i2e.add_argument("--steps", type=int, default=Saccade.steps, help="saccade: positions sampled (default: %(default)s)")
    i2e.add_argument("--radius", type=float, default=Saccade.radius, help="saccade: radius in pixels (default: %(default)s)")
    i2e.add_argument("--C", "--c", dest="c", type=float, default=Saccade.C, help="saccade: contrast threshold on log luma (default: %(default)s)")
    i2e.add_argument("--seed", type=int, default=0, help="seed of the I2E's random choices (default: %(default)s)")
    run = p.add_argument_group("run")
    run.add_argument("--workers", "-j", type=int, default=0, help="worker threads (default: all cores)")
    run.add_argument("--shard", default="0/1", metavar="K/N", help="convert every N-th image from the K-th of the sorted list, 0 <= K < N (default: all)")
    run.add_argument("--overwrite", action="store_true", help="reconvert existing outputs (default: skip them)")
    run.add_argument("--fsync", action="store_true", help="flush every output to disk before it appears (survives power loss; slower)")
    run.add_argument("--manifest", default=None, metavar="PATH", help="manifest file (default: DST/manifest.jsonl, or DST/manifest-K-of-N.jsonl for a shard)")
    run.add_argument("--no-progress", action="store_true", help="no progress bar (default: a bar on a terminal only)")
    run.add_argument("--ray", nargs="?", const="auto", default=None, metavar="ADDRESS", help="run on a Ray cluster (shared file system; needs megaevent[ray]); ADDRESS defaults to 'auto' (default: run here)")
    run.add_argument("--ray-cpus-per-task", type=int, default=1, metavar="N", help="CPUs (threads) per Ray task (default: %(default)s)")


def run(args: argparse.Namespace) -> int:
    from ..convert import ConvertError, Settings, convert, sample_source

    if args.src is None:
        src, dst = sample_source(), Path(DEFAULT_DST)
        print(f"megaevent convert: no SRC given, converting the built-in sample set {src} into ./{DEFAULT_DST}", file=sys.stderr)
    elif args.dst is None:
        print("megaevent convert: error: DST is required when SRC is given", file=sys.stderr)
        return 2
    else:
        src, dst = Path(args.src), Path(args.dst)
    try:
        settings = Settings(
            format=args.format,
            size=None if args.short_side is not None else args.size,
            short_side=args.short_side,
            crop=args.crop,
            filter=args.filter,
            draft=args.draft,
            variant=args.variant,
            ratio=args.ratio,
            training=args.training,
            saccade_ms=args.saccade_ms,
            steps=args.steps,
            radius=args.radius,
            c=args.c,
            seed=args.seed,
            representation=args.representation,
            percentile=args.percentile,
            png_compression=args.png_compression,
            compress=args.compress,
        )
        common = dict(shard=args.shard, overwrite=args.overwrite, fsync=args.fsync, manifest=args.manifest, progress=False if args.no_progress else None)
        if args.ray is not None:
            from ..convert.ray import convert_ray

            summary = convert_ray(src, dst, settings, address=args.ray, cpus_per_task=args.ray_cpus_per_task, **common)
        else:
            summary = convert(src, dst, settings, workers=args.workers, **common)
    except ConvertError as e:
        print(f"megaevent convert: error: {e}", file=sys.stderr)
        return 2
    except OSError as e:  # a file system error the library did not word (the path is in it)
        where = f"{e.filename}: " if e.filename is not None else ""
        print(f"megaevent convert: error: {where}{e.strerror or e}", file=sys.stderr)
        return 2
    print(summary.describe(), file=sys.stderr)
    return summary.exit_code()
