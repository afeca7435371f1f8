"""``megaevent demo``: the whole idea on a built-in route, from images to "where was this taken?".

    megaevent demo OUT                      # route -> I2E events -> train tiny -> localise queries
    megaevent demo OUT --places 200 --steps 600
    megaevent demo OUT --stream-only        # the old demo: a synthetic stream rendered to frames

1. a geo-tagged synthetic route (``OUT/route``): training places as a folder per place, and the
   held-out places of the route seen as references and as queries that differ by a viewpoint
   shift, a lighting change and clutter, named the VPR way (``@utm_east@utm_north@...@``): a
   dataset a user could swap for a real one;
2. ``megaevent convert`` with the saccade I2E: training views to ``.npz`` event streams
   (``OUT/events``), references and queries to accumulate frames (``OUT/frames``);
3. ``megaevent train`` of the ``tiny`` preset on the event streams (``OUT/train``);
4. ``megaevent eval`` of the queries against the references for the untrained model, the
   trained model and a thumbnail baseline (``OUT/eval/<method>``), and their table and recall
   curves side by side (``OUT/results.md``, ``OUT/recall.png``, ``OUT/demo.json``).
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import resource
import shutil
import sys
import time
from pathlib import Path
from typing import Any, Dict, List

from .._checks import RGB_REPRESENTATIONS
from ._args import count, failure, positive_float, positive_int

NAME = "demo"
HELP = "the whole pipeline on a built-in route: synthetic places -> I2E events -> train the tiny model -> localise queries"
EPILOG = ("Exit codes: 0 done, 1 a stage failed (its message says which), 2 bad arguments, 130 interrupted. A rerun into "
          "the same OUT replaces the previous demo's folders there (route, events, frames, train, eval) and nothing else.")
DEMO_DIRS = ("route", "events", "frames", "train", "untrained", "eval")
STATE = "demo.json"
VIEW_SIZE = 128  # px of the generated views (the tiny model sees 112 x 112)
REFERENCE_VIEWS, QUERY_VIEWS, TRAIN_VIEWS = 2, 1, 4
OFF_ROUTE = 10  # one query place in this many lies off the mapped route: no reference within 25 m
FIRST_TRAIN_PLACE = 100_000  # training places are other streets: their scenes never repeat a test place's
DEMO_STEPS = 150  # about two minutes of the tiny preset on two CPU cores








def add_arguments(p: argparse.ArgumentParser) -> None:
    p.epilog = EPILOG
    p.add_argument("out", nargs="?", default="megaevent-demo", help="output folder (default: %(default)s)")
    p.add_argument("--places", type=positive_int, default=100, help="held-out places along the route (default: %(default)s)")
    p.add_argument("--train-places", type=positive_int, default=None, help="training places (default: 2 x --places)")
    p.add_argument("--steps", type=count, default=DEMO_STEPS, help="training steps; 0 skips training (default: %(default)s)")
    p.add_argument("--device", default="auto", help="auto, cpu, cuda or cuda:N (default: %(default)s)")
    p.add_argument("--seed", type=int, default=0, help="seed of the route, the I2E and the training (default: %(default)s)")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    g = p.add_argument_group("the stream-only demo (--stream-only)")
    g.add_argument("--stream-only", action="store_true", help="only render a built-in synthetic event stream (a moving bar, 346 x 260) to PNG frames")
    g.add_argument("--representation", default=None, choices=RGB_REPRESENTATIONS, help="frame kind (default: accumulate)")
    g.add_argument("--seconds", type=positive_float, default=None, help="stream length in seconds (default: 1)")
    g.add_argument("--window-ms", type=positive_float, default=None, help="window length in ms (default: 50)")


_fail = failure("demo", 1)


# ----------------------------------------------------------------------------- the stream-only demo


def _stream_only(args: argparse.Namespace) -> int:
    """Renders the moving-bar stream second by second, so memory stays bounded at any length."""
    from ..events import synthetic_stream
    from ..frames import render_table, windows
    from .._atomic import write_atomic
    from .._core import encode_png

    seconds, window_ms = args.seconds or 1.0, args.window_ms or 50.0
    representation = args.representation or "accumulate"
    sensor, window = (346, 260), int(window_ms * 1000)
    total_us = int(seconds * 1e6)
    if window > total_us:
        return _fail(f"--window-ms {window_ms:g} is longer than the stream (--seconds {seconds:g}): no frame", 2)
    chunk = max(window, (1_000_000 // window) * window)  # whole windows per chunk
    out = Path(args.out)
    start, frames_written, events = time.perf_counter(), 0, 0
    for k, t0 in enumerate(range(0, total_us - window + 1, chunk)):
        span = min(chunk, (total_us - t0) // window * window)
        ev = synthetic_stream(sensor, duration_us=span, seed=args.seed * 1_000_003 + k)
        events += len(ev)
        table = windows(ev, window, start_us=0, stop_us=span, keep_partial=False)
        for frame in render_table(ev, sensor, table, representation):
            try:
                write_atomic(out / f"{frames_written:06d}.png", encode_png(frame))
            except OSError as exc:
                return _fail(f"{exc.filename or out}: cannot write: {exc.strerror or exc}")
            frames_written += 1
    took = time.perf_counter() - start
    print(f"{events:,} events -> {frames_written} {representation} frames in {took:.1f} s; wrote {out}/", file=sys.stderr)
    return 0


# ----------------------------------------------------------------------------- the pipeline


def _peak_rss_mb() -> float:
    own = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    kids = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss  # DataLoader workers
    return max(own, kids) / 1024


def _clear_previous(out: Path) -> None:
    if (out / STATE).is_file() or any((out / d).is_dir() for d in DEMO_DIRS):
        print(f"megaevent demo: replacing the previous demo in {out}/", file=sys.stderr)
    for d in DEMO_DIRS:
        if (out / d).is_dir() and not (out / d).is_symlink():
            shutil.rmtree(out / d)
    for f in (STATE, "results.md", "recall.png"):
        (out / f).unlink(missing_ok=True)


def _stage(name: str) -> None:
    print(f"\n== {name}", file=sys.stderr, flush=True)


def _route(out: Path, places: int, train_places: int, seed: int) -> Dict[str, Path]:
    from ..train.synthetic import write_places

    route = out / "route"
    write_places(route / "reference", range(places), REFERENCE_VIEWS, size=VIEW_SIZE, seed=seed, layout="utm")
    # the queries revisit every place, and a few more past the end of the mapped route (unscorable)
    queries = range(places + max(1, places // OFF_ROUTE))
    write_places(route / "query", queries, QUERY_VIEWS, size=VIEW_SIZE, seed=seed, layout="utm", first_view=REFERENCE_VIEWS)
    write_places(route / "train", range(FIRST_TRAIN_PLACE, FIRST_TRAIN_PLACE + train_places), TRAIN_VIEWS, size=VIEW_SIZE, seed=seed)
    return {"reference": route / "reference", "query": route / "query", "train": route / "train"}


def _convert(route: Dict[str, Path], out: Path, seed: int, progress: bool) -> Dict[str, Path]:
    from ..convert import Settings, convert

    done = {}
    for name, fmt, dst in (("train", "npz", out / "events" / "train"), ("reference", "png", out / "frames" / "reference"),
                           ("query", "png", out / "frames" / "query")):
        summary = convert(route[name], dst, Settings(format=fmt, size=(VIEW_SIZE, VIEW_SIZE), variant="saccade", seed=seed),
                          progress=progress)
        if summary.exit_code():
            raise RuntimeError(f"converting {route[name]} failed for some images; see {dst}/manifest.jsonl")
        done[name] = dst
    return done


def _evaluate(method: str, model: Any, sets: Dict[str, Path], out: Path, args: argparse.Namespace) -> Dict[str, Any]:
    from ..cli import main as cli

    argv = ["eval", "--reference", str(sets["reference"]), "--query", str(sets["query"]), str(out / "eval" / method),
            "--label", method, "--seed", str(args.seed)]
    argv += ["--baseline", "thumbnail"] if model is None else ["--checkpoint", str(model), "--device", args.device]
    if args.no_progress:
        argv.append("--no-progress")
    with contextlib.redirect_stdout(io.StringIO()):  # the demo prints one table of every method at the end
        code = cli(argv)
    if code != 0:
        raise RuntimeError(f"megaevent eval of the {method} model failed (see above)")
    return json.loads((out / "eval" / method / "metrics.json").read_text())


def run(args: argparse.Namespace) -> int:
    if args.stream_only:
        return _stream_only(args)
    stray = [f"--{k.replace('_', '-')}" for k in ("seconds", "window_ms", "representation") if getattr(args, k) is not None]
    if stray:
        return _fail(f"{', '.join(stray)} go with --stream-only (the stream-only demo); the full demo takes --places, --steps, "
                     "--device and --seed", 2)
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        return _fail(f"{out}: exists and is not a directory", 2)
    try:
        import torch  # noqa: F401

        from .. import train as _train  # noqa: F401
    except ImportError as exc:
        return _fail(f"the demo trains a model: it needs the train extra ({exc.name} is missing): pip install 'megaevent[train]'", 2)
    from ..eval import figures, metrics
    from .._atomic import write_atomic
    from ..train import train

    train_places = args.train_places or 2 * args.places
    progress = not args.no_progress
    times: Dict[str, float] = {}
    started = time.perf_counter()
    try:
        out.mkdir(parents=True, exist_ok=True)
        _clear_previous(out)
        _stage(f"1/4 a synthetic route: {args.places} places to localise, {train_places} other places to train on")
        t = time.perf_counter()
        route = _route(out, args.places, train_places, args.seed)
        times["route_s"] = time.perf_counter() - t

        _stage("2/4 megaevent convert (saccade I2E): training views to event streams, references and queries to frames")
        t = time.perf_counter()
        sets = _convert(route, out, args.seed, progress)
        times["convert_s"] = time.perf_counter() - t

        _stage("3/4 megaevent train --preset tiny on the event streams")
        t = time.perf_counter()
        stream = [str(sets["train"])]
        train("tiny", out / "untrained", streams=stream, steps=0, seed=args.seed, device=args.device, progress=False)
        models: Dict[str, Any] = {"untrained": out / "untrained" / "model"}
        if args.steps != 0:
            train("tiny", out / "train", streams=stream, steps=args.steps, seed=args.seed, device=args.device, progress=progress)
            models["trained"] = out / "train" / "model"
        models["thumbnail"] = None
        times["train_s"] = time.perf_counter() - t

        _stage("4/4 megaevent eval: the queries against the references")
        t = time.perf_counter()
        reports = {m: _evaluate(m, path, sets, out, args) for m, path in models.items()}
        times["eval_s"] = time.perf_counter() - t
    except (ValueError, FileNotFoundError, RuntimeError, OSError) as exc:
        return _fail(str(exc))

    rows = {m: r["pairs"][next(iter(r["pairs"]))] for m, r in reports.items()}
    table = metrics.markdown_table(rows)
    write_atomic(out / "results.md", (f"# megaevent demo: {args.places} places, seed {args.seed}\n\n{table}\n").encode())
    curves = {m: r["curve"]["scorable"] for m, r in rows.items()}
    figures.recall_curve_figure(curves, out / "recall.png", title=f"megaevent demo: {args.places} held-out places, within 25 m")
    times["total_s"] = time.perf_counter() - started
    state = {"places": args.places, "train_places": train_places, "steps": args.steps, "seed": args.seed, "device": args.device,
             "timings": times, "peak_rss_mb": _peak_rss_mb(),
             "recall": {m: r["recall"] for m, r in rows.items()}, "models": {m: str(p) if p else None for m, p in models.items()}}
    write_atomic(out / STATE, json.dumps(state, indent=2).encode())

    print("\n" + table)
    lines: List[str] = [
        f"route (RGB, VPR names)      {out / 'route'}/",
        f"event streams, frames       {out / 'events'}/, {out / 'frames'}/",
        f"trained model               {models.get('trained', models['untrained'])}/",
        f"per-method reports          {out / 'eval'}/<method>/ (metrics.json, predictions.csv, figures/)",
        f"table, recall curves        {out / 'results.md'}, {out / 'recall.png'}",
    ]
    print("\n".join(lines), file=sys.stderr)
    print(f"done in {times['total_s']:.0f} s (route {times['route_s']:.0f}, convert {times['convert_s']:.0f}, train "
          f"{times['train_s']:.0f}, eval {times['eval_s']:.0f}); peak memory {state['peak_rss_mb']:.0f} MB", file=sys.stderr)
    return 0
