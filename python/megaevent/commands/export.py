"""``megaevent export CKPT MODEL``: a training checkpoint -> a model folder.

    megaevent export runs/tiny/best.pt tiny-model
    megaevent export runs/tiny tiny-model          # a run folder: its best.pt, else latest.pt
    megaevent eval --checkpoint tiny-model --reference REF --query QUERY out/

MODEL receives ``model.safetensors`` and ``config.json`` (``MegaEvent.save``), carrying the
input size and the training mean / std, so ``MegaEvent.from_checkpoint(MODEL)`` and
``megaevent eval --checkpoint MODEL`` give the descriptors the trained network gives.

Exit status: 0 written, 2 a checkpoint that is missing or cannot be read, or an unwritable MODEL.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ._args import failure

NAME = "export"
HELP = "write a training checkpoint as a model folder (model.safetensors + config.json) for megaevent eval"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.formatter_class = argparse.RawDescriptionHelpFormatter
    p.epilog = __doc__.split("\n\n", 1)[1] if __doc__ else None
    p.add_argument("checkpoint", metavar="CKPT", help="a training checkpoint (latest.pt, best.pt, step-N.pt) or a run folder")
    p.add_argument("model", metavar="MODEL", help="output folder")


_fail = failure("export", 2)


def run(args: argparse.Namespace) -> int:
    try:
        import torch  # noqa: F401
    except ImportError as exc:
        return _fail(f"megaevent export needs the model extra ({exc.name} is missing): pip install 'megaevent[model]'")
    from ..train.checkpoint import CheckpointError, export

    src, dst = Path(args.checkpoint), Path(args.model)
    if not src.exists():
        return _fail(f"{src}: does not exist")
    if dst.exists() and not dst.is_dir():
        return _fail(f"{dst}: exists and is not a folder")
    try:
        path = export(src, dst)
    except (CheckpointError, KeyError, ValueError, RuntimeError, OSError) as exc:
        return _fail(str(exc))
    print(f"megaevent export: wrote {path}/model.safetensors and config.json", file=sys.stderr)
    return 0
