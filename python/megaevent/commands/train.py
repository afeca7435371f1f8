"""``megaevent train OUT``: train the MegaEvent network on event-frame or RGB place streams.

    megaevent train runs/tiny --preset tiny --stream places/ --steps 300 --seed 0
    megaevent train runs/vits --config vits.yaml --set data.streams.0.path=/data/gsv-cities
    megaevent train runs/tiny --resume auto                       # continue latest.pt exactly
    torchrun --nproc-per-node 4 -m megaevent train runs/vitb --preset vitb14 --config paths.yaml

A STREAM is a folder per place (subfolder name = place), a CSV of image,place, or VPR-style
``@utm_east@utm_north@`` names binned into 20 m cells; it holds event frames (PNG, as
``megaevent convert`` writes them), ``.npz`` event streams, or RGB images, which the Rust I2E
converts on the fly (saccade variant unless ``--set data.streams.N.variant=published``).

Exit status: 0 done, 1 the run failed (a non-finite loss, a place whose images all fail, a
checkpoint that cannot be written: the previous one is kept), 2 bad arguments, config, streams
or checkpoint, or an OUT that cannot be written, 130 stopped by SIGTERM / Ctrl-C after writing
OUT/latest.pt (rerun with --resume auto).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ._args import count, failure

NAME = "train"
HELP = "train the MegaEvent network (multi-similarity, P x K per stream) on event-frame or RGB place streams"




def add_arguments(p: argparse.ArgumentParser) -> None:
    p.formatter_class = argparse.RawDescriptionHelpFormatter
    p.epilog = __doc__.split("\n\n", 1)[1] if __doc__ else None
    p.add_argument("out", metavar="OUT", help="run folder: latest.pt, best.pt, step-N.pt, metrics.jsonl, config.yaml, model/")
    p.add_argument("--preset", default=None, help="tiny, vits14 or vitb14 (default: the config's preset, else tiny)")
    p.add_argument("--config", default=None, metavar="YAML", help="config file; its keys replace the preset's")
    p.add_argument("--stream", action="append", default=None, metavar="DIR", help="a generic stream (repeatable); replaces the config's streams")
    p.add_argument("--steps", type=count, default=None, help="length of the schedule (optim.steps); 0 writes the untrained model")
    p.add_argument("--seed", type=int, default=None, help="seed of every draw (run.seed)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE", help="override a config key, e.g. optim.lr=1e-4 (repeatable)")
    p.add_argument("--validate", nargs=2, action="append", default=None, metavar=("REFERENCE", "QUERY"), help="validation pair, as megaevent eval --reference/--query take them (repeatable)")
    p.add_argument("--resume", default=None, metavar="auto|CKPT", help="auto: continue OUT/latest.pt when present; or a checkpoint")
    p.add_argument("--stop-at", type=count, default=None, metavar="STEP", help="stop after STEP steps, writing latest.pt (the schedule still spans --steps)")
    p.add_argument("--device", default=None, help="auto, cpu, cuda or cuda:N (run.device)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--print-config", action="store_true", help="print the resolved config (YAML) and exit")


_fail = failure("train", 2)


def run(args: argparse.Namespace) -> int:
    try:
        import pytorch_metric_learning  # noqa: F401
        import torch  # noqa: F401
        import yaml  # noqa: F401
    except ImportError as exc:
        return _fail(f"megaevent train needs the train extra ({exc.name} is missing): pip install 'megaevent[train]'")
    import logging

    from ..train import checkpoint as ckpt_io
    from ..train.config import ConfigError, load_config
    from ..train.loop import TrainError, TrainInterrupted, Trainer, resolve
    from ..train.streams import StreamError

    out = Path(args.out)
    if out.exists() and not out.is_dir():
        return _fail(f"{out}: exists and is not a folder")
    if args.config and not Path(args.config).is_file():
        return _fail(f"--config {args.config}: no such file")
    for s in args.stream or []:
        if not Path(s).exists():
            return _fail(f"--stream {s}: does not exist")
    logging.basicConfig(level=logging.INFO, format="megaevent train: %(message)s", stream=sys.stderr)
    try:
        base = args.config
        if base is None and args.preset is None and args.resume is not None:
            latest = out / ckpt_io.LATEST if args.resume == "auto" else Path(args.resume)
            base = ckpt_io.load(latest)["config"] if latest.exists() else None
        config = load_config(base, preset_name=args.preset if args.preset or base is not None else "tiny")
        cfg = resolve(config, streams=args.stream, steps=args.steps, seed=args.seed, device=args.device,
                      validate=[tuple(v) for v in args.validate] if args.validate else None, overrides=args.overrides)
        if args.print_config:
            print(cfg.to_yaml(), end="")
            return 0
        trainer = Trainer(cfg, out, resume=args.resume, progress=not args.no_progress)
    except (ConfigError, StreamError, ckpt_io.CheckpointError, TrainError, FileNotFoundError, RuntimeError) as exc:
        return _fail(str(exc))
    except OSError as exc:  # an OUT that cannot be written (read-only, full)
        return _fail(f"{exc.filename or out}: {exc.strerror or exc}")
    try:
        from tqdm.contrib.logging import logging_redirect_tqdm

        with logging_redirect_tqdm():
            path = trainer.run(args.stop_at)
    except TrainInterrupted as exc:
        print(f"megaevent train: {exc}", file=sys.stderr)
        return 130
    except (TrainError, ValueError, RuntimeError) as exc:
        return _fail(str(exc), 1)
    except OSError as exc:
        return _fail(f"{exc.filename or out}: {exc.strerror or exc}")
    print(f"megaevent train: step {trainer.step} of {cfg.optim.steps}: {path}" +
          (f"; model in {out / 'model'}" if trainer.step >= cfg.optim.steps else ""), file=sys.stderr)
    return 0
