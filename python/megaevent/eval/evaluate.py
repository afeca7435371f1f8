"""One evaluation run: describe each pair's sets, search, score, and write the report.

OUT receives ``predictions.csv`` (one row per query and rank), ``results.md`` (the paper's
layout, both conventions), ``figures/`` (recall curves, error maps, preview grids) and, last,
``metrics.json``: an OUT with a ``metrics.json`` holds a complete report, and a rerun removes
the old one before it writes anything.
"""

from __future__ import annotations

import csv
import io
import json
import platform
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Dict, List, Optional, Sequence, Tuple, Union

import numpy as np

from .._atomic import write_atomic
from ..retrieval import Index
from . import figures, metrics
from .sets import FrameSet, check_pair

PathLike = Union[str, Path]
METRICS_NAME, PREDICTIONS_NAME, TABLE_NAME = "metrics.json", "predictions.csv", "results.md"
PREVIEW_ROWS, PREVIEW_K = 6, 5


@dataclass
class PairResult:
    name: str
    reference: FrameSet
    query: FrameSet
    scores: np.ndarray  # (Q, k) float32, best first
    ids: np.ndarray  # (Q, k) int64 reference rows
    summary: Dict[str, Any]
    distances: np.ndarray  # (Q, k) metres
    scorable: np.ndarray = field(repr=False, default_factory=lambda: np.zeros(0, bool))  # (Q,) a reference within the radius
    timings: Dict[str, float] = field(default_factory=dict)

    @property
    def correct(self) -> np.ndarray:
        """(Q, k) bool: retrieved reference within the radius (boundary included)."""
        r = float(self.summary["radius_m"])
        return self.distances * self.distances <= r * r


def score_pair(name: str, reference: FrameSet, query: FrameSet, ref_desc: np.ndarray, query_desc: np.ndarray, *,
               radius_m: float = metrics.RADIUS_M, ns: Sequence[int] = metrics.NS, index_kind: str = "flat",
               k: Optional[int] = None) -> PairResult:
    """Searches ``query_desc`` against ``ref_desc`` and scores it against the positions."""
    check_pair(reference, query)
    k = min(int(k or max(ns)), len(reference))
    t0 = time.perf_counter()
    index = Index.build(ref_desc, index_kind, name=f"reference descriptors of {reference.source}", progress=False)
    t1 = time.perf_counter()
    scores, ids = index.search(query_desc, k)
    t2 = time.perf_counter()
    ns = tuple(n for n in ns if n <= k)
    summary = metrics.summary(ids, reference.positions, query.positions, radius_m=radius_m, ns=ns, max_n=min(20, k))
    if index.build_report:
        summary["index"] = {"kind": index_kind, **index.build_report}
    dist = metrics.retrieved_distances(reference.positions, query.positions, ids)
    return PairResult(name, reference, query, scores, ids, summary, dist,
                      metrics.has_positive(reference.positions, query.positions, radius_m),
                      {"index_build_s": t1 - t0, "search_s": t2 - t1})


def write_predictions(path: Path, results: Sequence[PairResult]) -> None:
    text = io.StringIO(newline="")
    w = csv.writer(text)
    w.writerow(["pair", "query_index", "query", "rank", "reference_index", "reference", "score", "distance_m", "correct"])
    for res in results:
        correct = res.correct
        for q in range(len(res.ids)):
            for r in range(res.ids.shape[1]):
                ref = int(res.ids[q, r])
                w.writerow([res.name, q, res.query.labels[q], r + 1, ref, res.reference.labels[ref], f"{res.scores[q, r]:.6f}",
                            f"{res.distances[q, r]:.3f}", int(correct[q, r])])
    write_atomic(path, text.getvalue().encode())


def _previews(res: PairResult, folder: Path, seed: int) -> Dict[str, str]:
    rng = np.random.default_rng(seed)
    k = min(PREVIEW_K, res.ids.shape[1])
    correct = res.correct[:, :k]
    picks = {"random": rng.permutation(len(res.ids))[:PREVIEW_ROWS],
             "failed": rng.permutation(np.flatnonzero(~correct[:, 0] & res.scorable))[:PREVIEW_ROWS]}
    out = {}
    for kind, rows in picks.items():
        if len(rows) == 0:
            continue
        rows = np.sort(rows)
        queries = res.query.load(rows)
        refs = res.reference.load(np.unique(res.ids[rows, :k]))
        by_id = dict(zip(np.unique(res.ids[rows, :k]).tolist(), refs))
        matches = [[by_id[int(i)] for i in res.ids[q, :k]] for q in rows]
        titles = [[f"{res.distances[q, j]:.0f} m" for j in range(k)] for q in rows]
        path = folder / f"{res.name}_top{k}_{kind}.png"
        figures.preview_grid(queries, matches, correct[rows], path, titles=titles,
                             query_labels=[_short(res.query.labels[q]) for q in rows])
        out[f"preview_{kind}"] = str(path.relative_to(folder.parent))
    return out


def _short(label: str, width: int = 28) -> str:
    return label if len(label) <= width else label[: width - 1] + "…"


def _versions() -> Dict[str, str]:
    import faiss
    import torch

    from .. import __version__

    return {"megaevent": __version__, "torch": torch.__version__, "faiss": faiss.__version__, "numpy": np.__version__,
            "python": platform.python_version()}


def write_report(out: PathLike, results: Sequence[PairResult], meta: Dict[str, Any], *, label: str = "MegaEvent",
                 seed: int = 0, figures_on: bool = True) -> Dict[str, Any]:
    """Writes predictions, table, figures and, last, ``metrics.json``; returns what it holds."""
    out = Path(out)
    fig_dir = out / "figures"
    fig_dir.mkdir(parents=True, exist_ok=True)
    write_predictions(out / PREDICTIONS_NAME, results)
    table = metrics.markdown_table({f"{label} {r.name}" if len(results) > 1 else label: r.summary for r in results})
    write_atomic(out / TABLE_NAME, (f"# {label}: recall within {results[0].summary['radius_m']:g} m\n\n" + table + "\n").encode())
    pairs: Dict[str, Any] = {}
    for res in results:
        entry: Dict[str, Any] = {"reference": _set_entry(res.reference), "query": _set_entry(res.query),
                                 **res.summary, "timings": res.timings, "figures": {}}
        if figures_on:
            curves = {c: np.asarray(res.summary["curve"][c], float) for c in metrics.CONVENTIONS}
            counts = {"scorable": res.summary["scorable"], "all": res.summary["queries"]}
            entry["figures"]["recall_curve"] = str(figures.recall_curve_figure(
                {f"{c} ({counts[c]} queries)": v for c, v in curves.items()},
                fig_dir / f"{res.name}_recall.png", title=f"{label}: {res.name}, within {res.summary['radius_m']:g} m",
                convention=None).relative_to(out))
            entry["figures"]["map"] = str(figures.error_map(res.query.positions, res.correct[:, 0], fig_dir / f"{res.name}_map.png",
                                                            reference_utm=res.reference.positions, title=f"{res.name}: top-1").relative_to(out))
            entry["figures"].update(_previews(res, fig_dir, seed))
        pairs[res.name] = entry
    report: Dict[str, Any] = {"format": "megaevent-eval", "version": 1, **meta, "versions": _versions(), "pairs": pairs}
    if len(results) == 1:  # one pair: its numbers at the top, where a reader looks first
        report.update({k: pairs[results[0].name][k] for k in ("recall", "queries", "scorable", "unscorable", "radius_m")})
    write_atomic(out / METRICS_NAME, json.dumps(report, indent=2, allow_nan=False).encode())
    return report


def _jsonable(value: Any) -> Any:
    """NumPy scalars and containers of them as plain JSON values (NaN as None)."""
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not np.isfinite(value):
        return None
    return value if isinstance(value, (str, int, float, bool)) or value is None else str(value)


def _set_entry(frames: FrameSet) -> Dict[str, Any]:
    """What the report says of a set: its name, source, size and, for I2E frames, how they were made."""
    entry: Dict[str, Any] = {"name": frames.name, "source": frames.source, "frames": len(frames)}
    meta = getattr(frames, "windows_meta", None) or getattr(getattr(frames, "parent", None), "windows_meta", None)
    if meta:  # a dataset's windows: the clock convention, offsets and files they were placed with
        entry["windows"] = _jsonable(meta)
    if frames.options.get("i2e"):
        entry["i2e"] = {k: v for k, v in frames.options.items() if k != "i2e"}
    return entry


def clear_report(out: PathLike) -> None:
    """Removes a previous ``metrics.json`` first, so a run that fails never leaves one looking complete."""
    (Path(out) / METRICS_NAME).unlink(missing_ok=True)


def print_summary(results: Sequence[PairResult], file: Any = sys.stdout) -> None:
    print(metrics.markdown_table({r.name: r.summary for r in results}), file=file)
