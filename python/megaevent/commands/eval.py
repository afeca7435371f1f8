"""``megaevent eval``: localise event queries against a reference set and report Recall@N.

    megaevent eval --reference REF --query QUERY --checkpoint CKPT OUT
    megaevent eval DATA --dataset brisbane --protocol paper --checkpoint CKPT OUT

REF and QUERY are ``megaevent frames`` exports (a set folder with ``frames.csv``, or an export
holding one set) or image folders with ``@utm_east@utm_north@...`` names: event frames, or with
``--i2e`` intensity images turned into frames by the Rust I2E. DATA is a dataset as downloaded;
``--protocol paper`` runs the pairs of the paper's tables (``docs/protocols.md``), ``pooled`` the authors' pooled database. With
``--i2e`` a dataset's windows are described by the I2E of the intensity frames recorded beside
their events (Real2Sim: DAVIS frames in AEDAT 4.0 files, Brisbane's ``/dvs/image_raw``).
"""

from __future__ import annotations

import argparse
import functools
import importlib
import os
import sys
import time
from pathlib import Path
from typing import Any, Callable, Dict, List, Optional, Tuple

from ._args import failure, positive_float, positive_int

NAME = "eval"
HELP = "localise event queries against a reference set: Recall@N (both conventions), predictions, figures"
EPILOG = ("Writes OUT/predictions.csv, OUT/results.md, OUT/figures/ and, last, OUT/metrics.json (a rerun removes the old "
          "metrics.json first). Descriptors are cached under OUT/cache (or --cache), keyed by checkpoint, set and options, "
          "so a rerun or an interrupted run does not recompute them. Under torchrun every rank describes its share. "
          "Exit codes: 0 done, 1 the evaluation failed (the message names the file), 2 bad arguments or paths, 130 interrupted.")
PROTOCOLS = ("paper", "pooled")
TAIL_POSITIONALS = "paths"  # OUT may follow the options (see megaevent.cli)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.epilog = EPILOG
    p.add_argument("paths", nargs="+", metavar="[DATA] OUT", help="output folder; with --dataset, the dataset folder first")
    p.add_argument("--checkpoint", help="anything MegaEvent.from_checkpoint loads (MegaEvent, MegaLoc, a saved model folder)")
    p.add_argument("--baseline", choices=["thumbnail"], help="instead of a model: each frame's 16 x 16 thumbnail as its descriptor")
    p.add_argument("--reference", help="reference set: a megaevent frames export or an image folder with @utm@ names")
    p.add_argument("--query", help="query set, as --reference")
    p.add_argument("--dataset", help="dataset adapter for DATA: brisbane, nsavp, nyc, springfield, generic or auto")
    p.add_argument("--protocol", default="paper", choices=PROTOCOLS, help="paper: the pairs of the paper's tables (docs/protocols.md); pooled: the authors' pooled database")
    p.add_argument("--i2e", action="store_true", help="Real2Sim: REF/QUERY hold intensity images, or DATA's windows take the intensity "
                   "frames recorded beside their events (AEDAT 4.0 DAVIS frames, Brisbane's /dvs/image_raw); the Rust I2E converts them")
    p.add_argument("--i2e-variant", default="saccade", choices=["saccade", "published"],
                   help="I2E variant for --i2e (default: %(default)s, the one MegaEvent trained on)")
    p.add_argument("--i2e-max-gap-ms", type=positive_float, default=None,
                   help="with --i2e and DATA: a window takes the intensity frame nearest its time within this (default: the window length)")
    p.add_argument("--seed", type=int, default=0, help="seed of the I2E conversion and the preview picks")
    p.add_argument("--radius-m", type=positive_float, default=25.0, help="a match is correct within this distance (default: %(default)s)")
    p.add_argument("--index", default="flat", choices=["flat", "fp16", "ivfpq", "hnsw"], help="search index (default: exact)")
    p.add_argument("--batch-size", type=positive_int, default=16, help="frames per forward pass (default: %(default)s)")
    p.add_argument("--workers", type=int, default=None, help="DataLoader workers rendering frames (default: 1 on CPU, 4 on CUDA)")
    p.add_argument("--device", default="auto", help="auto, cpu, cuda or cuda:N")
    p.add_argument("--cache", default=None, help="descriptor cache folder (default: OUT/cache)")
    p.add_argument("--stride", type=positive_int, default=None, help="every N-th window of a dataset set (pooled default: 5)")
    p.add_argument("--window-ms", type=positive_float, default=50.0, help="dataset window length (default: %(default)s)")
    p.add_argument("--clock", default=None, choices=["video", "utc"],
                   help="Brisbane event-to-GPS clock, as megaevent frames --clock (default: video)")
    p.add_argument("--clock-offsets", default=None, metavar="NAME=S,...",
                   help="Brisbane: seconds added per traverse to the event time before the GPS is looked up (default: 0)")
    p.add_argument("--camera", default=None, choices=["left", "right"], help="NSAVP: which DVXplorer (default: left)")
    p.add_argument("--sessions", default=None, help="NYC: comma-separated session folders to read (default: all)")
    p.add_argument("--sweeps", default=None, help="Springfield: comma-separated query sweeps (default: day,dawn; pooled: all three)")
    p.add_argument("--percentile", type=float, default=99.0, help="accumulate normalisation percentile of dataset windows")
    p.add_argument("--label", default=None, help="row label of the results table (default: the checkpoint's name)")
    p.add_argument("--no-figures", action="store_true", help="skip the recall curve, error map and preview figures")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")


_fail = failure("eval", 1)


def _dataset_pairs(args: argparse.Namespace, data: Path) -> List[Tuple[str, Any, Any]]:
    """The (name, reference, query) frame sets of a dataset's protocol."""
    import numpy as np

    from ..datasets import DatasetFileError, detect, open_dataset
    from ..eval.sets import intensity_set, pool, subset, window_set

    from .frames import dataset_selection

    name = detect(data) if (args.dataset or "auto") == "auto" else args.dataset
    kw: Dict[str, Any] = {"window_us": int(args.window_ms * 1000), **dataset_selection(args, name)}
    # the authors subsample only their pooled Brisbane (every 5th window)
    stride = args.stride or (5 if (args.protocol, name) == ("pooled", "brisbane") else 1)
    if args.i2e:
        gap = None if args.i2e_max_gap_ms is None else args.i2e_max_gap_ms * 1000
        kind: Callable[..., Any] = functools.partial(intensity_set, variant=args.i2e_variant, seed=args.seed, max_gap_us=gap)
    else:
        kind = window_set
    opts = {"percentile": args.percentile, "stride": stride}
    frames = functools.partial(kind, **opts)
    if args.protocol == "paper":
        if name in ("brisbane", "nsavp"):  # only the pairs' traverses/sequences are read (a bag is indexed as it opens)
            from ..datasets import brisbane, nsavp

            protocol = brisbane.PROTOCOL if name == "brisbane" else nsavp.PROTOCOL
            present = open_dataset(data, name, **kw).present()
            runs = [(r, q) for r, q in protocol if r in present and q in present]
            skipped = [f"{r}-vs-{q} (missing {', '.join(s for s in (r, q) if s not in present)})" for r, q in protocol if (r, q) not in runs]
            if not runs:
                raise DatasetFileError(f"{data}: none of the paper's {name} pairs {', '.join(f'{r}-vs-{q}' for r, q in protocol)} has "
                                       f"both recordings there (found: {', '.join(present) or 'none'})")
            if skipped:
                print(f"megaevent eval: note: {data}: the paper pairs {'; '.join(skipped)} are not run: their recordings are not there",
                      file=sys.stderr)
            kw["traverses" if name == "brisbane" else "sequences"] = list(dict.fromkeys(s for pair in runs for s in pair))
        ds = open_dataset(data, name, **kw)
        return [(p.name, frames(p.reference), frames(p.query)) for p in ds.pairs()]
    if name in ("brisbane", "nsavp"):  # query sunset1 / R0_FA0 against the five others, every one needed
        if name == "brisbane":
            from ..datasets.brisbane import TRAVERSES

            query, others, what = "sunset1", [t for t in TRAVERSES if t != "sunset1"], "traverse"
        else:
            query, others, what = "R0_FA0", ["R0_FN0", "R0_FS0", "R0_RA0", "R0_RN0", "R0_RS0"], "sequence"
        ds = open_dataset(data, name, **{k: v for k, v in kw.items() if k not in ("traverses", "sequences")})
        present = ds.present()
        missing = [t for t in [query] + others if t not in present]
        if missing:
            hint = " (the HuggingFace parquet release has no night traverse: take it from the Zenodo bag or the HDF5 re-release)" \
                if "night" in missing else ""
            raise DatasetFileError(f"{data}: the pooled {name} protocol queries {query} against {', '.join(others)}, and the event "
                                   f"recording of {what} {', '.join(missing)} is not there{hint}; --protocol paper runs the pairs present")
        key = "traverses" if name == "brisbane" else "sequences"
        sets = open_dataset(data, name, **{**kw, key: [query] + others}).window_sets()
        ref = pool("pooled", [sets[t] for t in others])
        return [(f"{query}-vs-pooled", frames(ref), frames(sets[query]))]
    if name == "springfield":  # the 7 database sessions against each query sweep
        sets = open_dataset(data, name, **{"sweeps": ("day", "dawn", "night"), **kw}).window_sets()
        db, queries = frames(sets["database"]), frames(sets["queries"])
        names = sets["queries"].recording_names()
        sweeps = [sw for sw in ("day", "dawn", "night") if any(n.startswith(f"queries/query_{sw}/") for n in names)]
        return [(f"database-vs-{sw}", db, subset(queries, np.char.startswith(names.astype(str), f"queries/query_{sw}/"), sw))
                for sw in sweeps]
    if name == "nyc":  # leave one session out: each session's places against every other session's
        sets = open_dataset(data, name, **kw).window_sets()
        everything = pool("places", [sets["database"], sets["queries"]])
        places = frames(everything)
        session = np.array([n.split("/")[0] for n in everything.recording_names()])
        return [(f"{s}-vs-rest", subset(places, session != s, "rest"), subset(places, session == s, s)) for s in np.unique(session)
                if (session != s).any()]
    raise ValueError(f"no pooled protocol is defined for the {name} dataset; use --protocol paper")


def _device(text: str) -> str:
    import torch

    if text == "auto":
        return "cuda" if torch.cuda.is_available() else "cpu"
    if text.startswith("cuda") and not torch.cuda.is_available():
        raise ValueError(f"--device {text}: CUDA is not available on this machine")
    return text


def _init_distributed(device: str) -> Tuple[int, int]:
    import torch

    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world > 1 and not torch.distributed.is_initialized():
        backend = "nccl" if device.startswith("cuda") else "gloo"
        torch.distributed.init_process_group(backend)
        if device.startswith("cuda"):
            torch.cuda.set_device(int(os.environ.get("LOCAL_RANK", "0")))
    if torch.distributed.is_initialized():
        return torch.distributed.get_rank(), torch.distributed.get_world_size()
    return 0, 1


def _check_args(args: argparse.Namespace) -> Optional[str]:
    """The first problem with the command line, else None."""
    if len(args.paths) > 2:
        return f"expected [DATA] OUT, got {len(args.paths)} paths: {args.paths}"
    dataset_mode = len(args.paths) == 2
    if dataset_mode and (args.reference or args.query):
        return "give either DATA with --dataset, or --reference and --query, not both"
    if not dataset_mode and not (args.reference and args.query):
        return "name the sets: --reference REF --query QUERY OUT, or DATA --dataset NAME OUT"
    if args.i2e_max_gap_ms is not None and not (dataset_mode and args.i2e):
        return "--i2e-max-gap-ms applies to --i2e with a dataset (DATA) only"
    if bool(args.checkpoint) == bool(args.baseline):
        return "give one of --checkpoint CKPT (a model) or --baseline thumbnail"
    paths = [Path(args.paths[0])] if dataset_mode else [Path(args.reference), Path(args.query)]
    for p in paths + ([Path(args.checkpoint)] if args.checkpoint else []):
        if not p.exists():
            return f"{p} does not exist"
    out = Path(args.paths[-1])
    if out.exists() and not out.is_dir():
        return f"{out}: exists and is not a directory"
    if args.workers is not None and args.workers < 0:
        return f"--workers must be >= 0, got {args.workers}"
    return None


def _model_describer(args: argparse.Namespace, device: str, out: Path) -> Tuple[Callable[[Any], Any], Dict[str, Any], str]:
    """A function describing a frame set with the checkpoint's model, what the report says of it, its label."""
    from ..eval.descriptors import checkpoint_sha256, describe
    from ..model import MegaEvent

    model = MegaEvent.from_checkpoint(args.checkpoint).to(device).eval()
    if model.representation != "accumulate":
        raise ValueError(f"{args.checkpoint}: the model expects {model.representation!r} frames; megaevent eval renders accumulate frames")
    sha = checkpoint_sha256(args.checkpoint)
    workers = args.workers if args.workers is not None else (4 if device.startswith("cuda") else 1)
    kw = dict(checkpoint_sha=sha, cache_dir=Path(args.cache) if args.cache else out / "cache", batch_size=args.batch_size,
              device=device, workers=workers, progress=not args.no_progress)
    meta = {"path": str(args.checkpoint), "sha256": sha, "model": model.describe(), "layout": getattr(model.load_report, "layout", None)}
    return (lambda frames: describe(model, frames, **kw)), meta, args.label or Path(args.checkpoint).stem


def _baseline_describer(args: argparse.Namespace) -> Tuple[Callable[[Any], Any], Dict[str, Any], str]:
    from ..eval.baseline import THUMBNAIL, describe_thumbnails

    meta = {"baseline": args.baseline, "size": THUMBNAIL}
    return describe_thumbnails, meta, args.label or f"{args.baseline} baseline ({THUMBNAIL} x {THUMBNAIL})"


def run(args: argparse.Namespace) -> int:
    problem = _check_args(args)
    if problem:
        return _fail(problem, 2)
    out = Path(args.paths[-1])
    needs = ["faiss"] + ([] if args.baseline else ["torch"])
    try:
        for name in needs:
            importlib.import_module(name)
    except ImportError as exc:
        return _fail(f"megaevent eval needs the eval extra{'' if args.baseline else ' and the model extra'} ({exc.name} is "
                     f"missing): pip install 'megaevent[{'eval' if args.baseline else 'model,eval'}]'", 2)
    from ..datasets.base import DatasetOptionError
    from ..eval.evaluate import clear_report, score_pair, write_report
    from ..eval.sets import open_set

    started = time.perf_counter()
    if os.environ.get("RANK", "0") == "0":
        try:
            clear_report(out)  # before anything can fail: a stale report never outlives the run meant to replace it
        except OSError as exc:
            return _fail(f"{out}: cannot remove the previous metrics.json: {exc.strerror or exc}", 2)
    try:
        device = "cpu" if args.baseline else _device(args.device)
        rank, world = (0, 1) if args.baseline else _init_distributed(device)
        if len(args.paths) == 2:
            pairs = _dataset_pairs(args, Path(args.paths[0]))
        else:
            kw = dict(i2e=args.i2e, variant=args.i2e_variant, seed=args.seed)
            ref, query = open_set(args.reference, **kw), open_set(args.query, **kw)
            pairs = [(f"{ref.name}-vs-{query.name}" if ref.name != query.name else ref.name, ref, query)]
        if not pairs:
            return _fail(f"{args.paths[0]}: the dataset defines no reference/query pair")
        out.mkdir(parents=True, exist_ok=True)
        describe_set, described, label = _baseline_describer(args) if args.baseline else _model_describer(args, device, out)
        results = []
        described_sets: Dict[int, Any] = {}

        def descriptors(frames: Any) -> Any:  # a subset is described as its whole set, once
            base = getattr(frames, "parent", frames)
            if id(base) not in described_sets:
                described_sets[id(base)] = describe_set(base)
            whole = described_sets[id(base)]
            return whole if base is frames else whole[frames.rows]

        for name, ref, query in pairs:
            t0 = time.perf_counter()
            ref_desc = descriptors(ref)
            t1 = time.perf_counter()
            query_desc = descriptors(query)
            t2 = time.perf_counter()
            if rank == 0:
                res = score_pair(name, ref, query, ref_desc, query_desc, radius_m=args.radius_m, index_kind=args.index)
                res.timings.update({"describe_reference_s": t1 - t0, "describe_query_s": t2 - t1})
                results.append(res)
        if rank != 0:
            return 0
        meta = {"checkpoint" if args.checkpoint else "baseline": described,
                "options": {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()},
                "device": _device_name(device), "world_size": world, "timings": {"total_s": time.perf_counter() - started}}
        write_report(out, results, meta, label=label, seed=args.seed, figures_on=not args.no_figures)
    except DatasetOptionError as exc:
        return _fail(str(exc), 2)
    except (ValueError, FileNotFoundError, RuntimeError) as exc:  # SetError, DescriptorError, CheckpointMismatchError, DatasetFileError ...
        return _fail(str(exc))
    except OSError as exc:
        return _fail(f"{exc.filename or out}: {exc.strerror or exc}")
    from ..eval.metrics import markdown_table

    print(markdown_table({f"{label} {r.name}" if len(results) > 1 else label: r.summary for r in results}))
    for r in results:
        print(f"{r.name}: {r.summary['queries']} queries, {r.summary['unscorable']} without a reference within "
              f"{args.radius_m:g} m (left out by 'scorable', misses in 'all')", file=sys.stderr)
    print(f"wrote {out}/metrics.json, predictions.csv, results.md and figures/ in {time.perf_counter() - started:.1f} s", file=sys.stderr)
    return 0


def _device_name(device: str) -> str:
    import platform

    cpu = f"cpu: {platform.processor() or platform.machine()}, {os.cpu_count()} cores"
    if "torch" not in sys.modules:
        return cpu
    import torch

    if device.startswith("cuda"):
        return f"{device}: {torch.cuda.get_device_name(torch.device(device))}"
    return f"{cpu}, {torch.get_num_threads()} torch threads"
