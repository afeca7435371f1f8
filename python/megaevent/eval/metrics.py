"""Ground truth and retrieval metrics: positives within 25 m, Recall@N under both conventions.

A retrieval is correct when the reference lies within ``radius_m`` of the query in UTM metres,
boundary included: ``dx*dx + dy*dy <= r*r`` in float64, the one rule used everywhere here so that
positives, recall and recall-at-distance agree exactly. Positives come from a KD-tree over the
references (never a dense queries x references matrix: Springfield is 5,557 x 132,569).

Two Recall@N conventions (``docs/eval.md``), both reported and labelled:

- ``"scorable"``: queries with no reference within the radius are left out; the authors' code
  and so the paper's tables.
- ``"all"``: such queries count as misses and every query is in the denominator
  (VPR-methods-evaluation). ``all <= scorable`` always.

``ids`` is the (Q, k) int64 array of retrieved reference indices, best first. Negative ids (faiss
pads with -1 when k exceeds the gallery) are refused rather than silently scored.
"""

from __future__ import annotations

import itertools
import math
from typing import Any, Dict, List, Mapping, Sequence, Tuple

import numpy as np

RADIUS_M = 25.0
NS: Tuple[int, ...] = (1, 5, 10, 20)
CONVENTIONS: Tuple[str, ...] = ("scorable", "all")
THRESHOLDS_M: Tuple[float, ...] = (25.0, 50.0, 75.0, 100.0)
QUANTILES: Tuple[float, ...] = (0.25, 0.5, 0.75, 0.9, 0.95)
_CHUNK = 512  # queries per KD-tree ball search


# ----------------------------------------------------------------------------- validation


def check_positions(utm: Any, name: str) -> np.ndarray:
    """``utm`` as a C-contiguous (N, 2) float64 array, N >= 1, every value finite."""
    try:
        a = np.asarray(utm, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise ValueError(f"{name}: not an (N, 2) array of UTM metres ({e})") from None
    if a.ndim != 2 or a.shape[1] != 2:
        raise ValueError(f"{name}: expected shape (N, 2) (easting, northing), got {a.shape}")
    if a.shape[0] == 0:
        raise ValueError(f"{name}: no positions")
    bad = np.flatnonzero(~np.isfinite(a).all(axis=1))
    if bad.size:
        i = int(bad[0])
        raise ValueError(f"{name}: row {i} is not finite ({a[i].tolist()}); {bad.size} bad row(s)")
    return np.ascontiguousarray(a)


def _check_radius(r: Any, name: str) -> float:
    try:
        v = float(r)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: must be a number of metres, got {r!r}") from None
    if not (math.isfinite(v) and v > 0):
        raise ValueError(f"{name}: must be finite and > 0, got {r!r}")
    return v


def _check_ids(ids: Any, n_refs: int | None = None, n_queries: int | None = None) -> np.ndarray:
    a = np.asarray(ids)
    if a.ndim != 2:
        raise ValueError(f"ids: expected a (Q, k) array of reference indices, got shape {a.shape}")
    if a.size and not np.issubdtype(a.dtype, np.integer):
        raise ValueError(f"ids: expected integer reference indices, got dtype {a.dtype}")
    a = a.astype(np.int64, copy=False)
    if a.shape[1] < 1:
        raise ValueError("ids: k (columns) must be >= 1")
    if n_queries is not None and a.shape[0] != n_queries:
        raise ValueError(f"ids: {a.shape[0]} rows but query_utm has {n_queries} queries")
    if a.size:
        lo, hi = int(a.min()), int(a.max())
        if lo < 0:
            raise ValueError(f"ids: negative index {lo} (faiss pads with -1 when k exceeds the gallery)")
        if n_refs is not None and hi >= n_refs:
            raise ValueError(f"ids: index {hi} out of range for {n_refs} references")
    return a


def _check_positives(positives: Sequence[Any], n_queries: int) -> List[np.ndarray]:
    if len(positives) != n_queries:
        raise ValueError(f"positives: {len(positives)} entries but ids has {n_queries} queries (rows)")
    out = []
    for i, p in enumerate(positives):
        a = np.asarray(p)
        if a.ndim != 1 or (a.size and not np.issubdtype(a.dtype, np.integer)):
            raise ValueError(f"positives[{i}]: expected a 1-D array of integer reference indices")
        a = a.astype(np.int64, copy=False)
        if a.size and int(a.min()) < 0:
            raise ValueError(f"positives[{i}]: negative reference index")
        out.append(a)
    return out


def _check_ns(ns: Any, k: int | None, name: str = "ns") -> Tuple[int, ...]:
    vals = (ns,) if isinstance(ns, (int, np.integer)) else tuple(ns)
    if not vals:
        raise ValueError(f"{name}: empty")
    out = []
    for n in vals:
        if isinstance(n, (bool, np.bool_)) or not isinstance(n, (int, np.integer)):
            raise ValueError(f"{name}: N must be an integer, got {n!r}")
        if n < 1:
            raise ValueError(f"{name}: N must be >= 1, got {n}")
        if k is not None and n > k:
            raise ValueError(f"{name}: N = {n} exceeds the {k} retrieved per query (k)")
        out.append(int(n))
    return tuple(out)


def _check_convention(convention: str) -> str:
    if convention not in CONVENTIONS:
        raise ValueError(f"convention: expected one of {CONVENTIONS}, got {convention!r}")
    return convention


# ----------------------------------------------------------------------------- ground truth


def _tree(reference: np.ndarray) -> Any:
    from scipy.spatial import cKDTree

    return cKDTree(reference)


def _slack(radius_m: float) -> float:
    # The tree's own distance arithmetic may round differently at the boundary: search a hair
    # wider, then keep exactly the float64 rule.
    return radius_m * (1 + 1e-9) + 1e-9


def _within(tree: Any, reference: np.ndarray, query: np.ndarray, radius_m: float) -> Tuple[np.ndarray, np.ndarray]:
    """Flat reference indices within the radius, grouped by query and sorted within each, with the
    per-query counts."""
    flats, counts = [], []
    # Chunks bound the transient Python lists the tree returns (dense where the vehicle stops).
    for s in range(0, len(query), _CHUNK):
        q = query[s : s + _CHUNK]
        lists = tree.query_ball_point(q, _slack(radius_m), return_sorted=True)
        c = np.fromiter(map(len, lists), dtype=np.int64, count=len(lists))
        f = np.fromiter(itertools.chain.from_iterable(lists), dtype=np.int64, count=int(c.sum()))
        qi = np.repeat(np.arange(len(q), dtype=np.int64), c)
        d = reference[f] - q[qi]
        keep = d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1] <= radius_m * radius_m
        flats.append(f[keep])
        counts.append(np.bincount(qi[keep], minlength=len(q)).astype(np.int64))
    return np.concatenate(flats), np.concatenate(counts)


def _any_within(tree: Any, reference: np.ndarray, query: np.ndarray, thresholds: Sequence[float]) -> Dict[float, np.ndarray]:
    """Per threshold, whether each query has any reference within it (the float64 rule, exactly).

    The nearest neighbour decides every query but those whose nearest lies within rounding of a
    threshold, which get an exact ball search; listing every reference within 100 m would cost far
    more where sessions overlap or the vehicle stops."""
    dist, j = tree.query(query, k=1)
    d = reference[j] - query
    d2 = d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1]
    out = {}
    for t in thresholds:
        yes = d2 <= t * t
        unsure = np.flatnonzero(~yes & (dist <= _slack(t)))
        if unsure.size:
            yes[unsure] = _within(tree, reference, query[unsure], t)[1] > 0
        out[t] = yes
    return out


def _split(flat: np.ndarray, counts: np.ndarray) -> List[np.ndarray]:
    return np.split(flat, np.cumsum(counts)[:-1])


def positives(reference_utm: Any, query_utm: Any, radius_m: float = RADIUS_M) -> List[np.ndarray]:
    """Per query, the sorted int64 indices of the references within ``radius_m`` (boundary included)."""
    ref = check_positions(reference_utm, "reference_utm")
    qry = check_positions(query_utm, "query_utm")
    radius = _check_radius(radius_m, "radius_m")
    return _split(*_within(_tree(ref), ref, qry, radius))


def has_positive(reference_utm: Any, query_utm: Any, radius_m: float = RADIUS_M) -> np.ndarray:
    """(Q,) bool: whether each query has a reference within ``radius_m`` (the rule of :func:`positives`,
    from the nearest neighbour alone, without listing every positive)."""
    ref = check_positions(reference_utm, "reference_utm")
    qry = check_positions(query_utm, "query_utm")
    radius = _check_radius(radius_m, "radius_m")
    return _any_within(_tree(ref), ref, qry, (radius,))[radius]


# ----------------------------------------------------------------------------- recall


def first_hit(ids: Any, positives: Sequence[Any]) -> np.ndarray:
    """(Q,) int64: the 0-based rank of each query's first retrieved positive, ``k`` when none."""
    ids = _check_ids(ids)
    pos = _check_positives(positives, ids.shape[0])
    q, k = ids.shape
    counts = np.fromiter((p.size for p in pos), dtype=np.int64, count=q)
    flat = np.concatenate(pos) if q else np.empty(0, np.int64)
    m = max(int(ids.max(initial=-1)), int(flat.max(initial=-1))) + 1
    if q * m >= 2**62:  # keys would overflow int64: plain per-query loop
        hit = np.stack([np.isin(ids[i], pos[i]) for i in range(q)]) if q else np.zeros((0, k), bool)
    else:
        # One sorted array of (query, reference) keys answers every membership test in one search.
        keys = np.sort(np.repeat(np.arange(q, dtype=np.int64), counts) * m + flat)
        probe = np.arange(q, dtype=np.int64)[:, None] * m + ids
        if keys.size:
            at = np.minimum(np.searchsorted(keys, probe), keys.size - 1)
            hit = keys[at] == probe
        else:
            hit = np.zeros(ids.shape, dtype=bool)
    return np.where(hit.any(axis=1), hit.argmax(axis=1), k).astype(np.int64)


def _curve(hits: np.ndarray, scorable: np.ndarray, max_n: int, convention: str) -> np.ndarray:
    mask = scorable if convention == "scorable" else np.ones_like(scorable)
    denom = int(mask.sum())
    if denom == 0:
        return np.full(max_n, np.nan)
    found = np.cumsum(np.bincount(hits[mask], minlength=max_n + 1)[:max_n])
    return found / denom


def recall_at(ids: Any, positives: Sequence[Any], ns: Sequence[int] = NS, convention: str = "scorable") -> Dict[int, float]:
    """Recall@N for each N in ``ns``: the share of queries with a positive among their top N.

    ``"scorable"`` divides by the queries with at least one positive (NaN when none has one),
    ``"all"`` by every query. Every N must lie in 1..k."""
    ids = _check_ids(ids)
    pos = _check_positives(positives, ids.shape[0])
    _check_convention(convention)
    ns = _check_ns(ns, ids.shape[1])
    hits = first_hit(ids, pos)
    scorable = np.fromiter((p.size > 0 for p in pos), dtype=bool, count=len(pos))
    curve = _curve(hits, scorable, max(ns), convention)
    return {n: float(curve[n - 1]) for n in ns}


def recall_curve(ids: Any, positives: Sequence[Any], max_n: int = 20, convention: str = "scorable") -> np.ndarray:
    """(max_n,) float64: Recall@1 .. Recall@max_n; ``max_n`` must lie in 1..k."""
    ids = _check_ids(ids)
    pos = _check_positives(positives, ids.shape[0])
    _check_convention(convention)
    (max_n,) = _check_ns((max_n,), ids.shape[1], "max_n")
    scorable = np.fromiter((p.size > 0 for p in pos), dtype=bool, count=len(pos))
    return _curve(first_hit(ids, pos), scorable, max_n, convention)


# ----------------------------------------------------------------------------- distances


def _retrieved_d2(ref: np.ndarray, qry: np.ndarray, ids: np.ndarray) -> np.ndarray:
    d = ref[ids] - qry[:, None, :]
    return d[..., 0] * d[..., 0] + d[..., 1] * d[..., 1]


def retrieved_distances(reference_utm: Any, query_utm: Any, ids: Any) -> np.ndarray:
    """(Q, k) float64: metres between each query and each of its retrieved references."""
    ref = check_positions(reference_utm, "reference_utm")
    qry = check_positions(query_utm, "query_utm")
    ids = _check_ids(ids, len(ref), len(qry))
    return np.sqrt(_retrieved_d2(ref, qry, ids))


def _check_thresholds(thresholds: Any) -> Tuple[float, ...]:
    vals = (thresholds,) if isinstance(thresholds, (int, float, np.number)) else tuple(thresholds)
    if not vals:
        raise ValueError("thresholds: empty")
    return tuple(_check_radius(t, "thresholds") for t in vals)


def _at_distances(
    rd2: np.ndarray, any_within: Mapping[float, np.ndarray], ns: Sequence[int], convention: str
) -> Dict[float, Dict[int, float]]:
    out: Dict[float, Dict[int, float]] = {}
    for t, scorable in any_within.items():
        ok = rd2 <= t * t
        # A query is scorable at t when any reference lies within t (not only a retrieved one).
        mask = scorable if convention == "scorable" else np.ones(len(scorable), dtype=bool)
        denom = int(mask.sum())
        out[float(t)] = {n: (float(ok[mask, :n].any(axis=1).sum() / denom) if denom else math.nan) for n in ns}
    return out


def recall_at_distances(
    ids: Any,
    reference_utm: Any,
    query_utm: Any,
    thresholds: Sequence[float] = THRESHOLDS_M,
    ns: Sequence[int] = (1,),
    convention: str = "scorable",
) -> Dict[float, Dict[int, float]]:
    """Recall@N with the correctness radius set to each threshold in turn: ``{threshold: {N: recall}}``.

    For ``"scorable"`` the denominator at each threshold is the queries with a reference within it."""
    ref = check_positions(reference_utm, "reference_utm")
    qry = check_positions(query_utm, "query_utm")
    ids = _check_ids(ids, len(ref), len(qry))
    _check_convention(convention)
    ns = _check_ns(ns, ids.shape[1])
    ts = _check_thresholds(thresholds)
    return _at_distances(_retrieved_d2(ref, qry, ids), _any_within(_tree(ref), ref, qry, ts), ns, convention)


def _quantile_key(q: float) -> str:
    return f"p{100 * q:g}"


def distance_quantiles(distances: Any, qs: Sequence[float] = QUANTILES) -> Dict[str, float]:
    """Quantiles of the top-1 distances, keyed ``"p25"``, ``"p50"``, ...; ``distances`` is either
    the (Q, k) array of :func:`retrieved_distances` (its first column is used) or (Q,) top-1 metres."""
    d = np.asarray(distances, dtype=np.float64)
    if d.ndim == 2:
        d = d[:, 0] if d.shape[1] else np.empty(0)
    elif d.ndim != 1:
        raise ValueError(f"distances: expected (Q,) or (Q, k), got shape {d.shape}")
    qs = tuple(float(q) for q in qs)
    if not all(0.0 <= q <= 1.0 for q in qs):
        raise ValueError(f"qs: quantiles must lie in [0, 1], got {qs}")
    if d.size == 0:
        return {_quantile_key(q): math.nan for q in qs}
    return {_quantile_key(q): float(v) for q, v in zip(qs, np.quantile(d, qs))}


# ----------------------------------------------------------------------------- reports


def _json_float(v: float) -> float | None:
    v = float(v)
    return v if math.isfinite(v) else None


def summary(
    ids: Any,
    reference_utm: Any,
    query_utm: Any,
    radius_m: float = RADIUS_M,
    ns: Sequence[int] = NS,
    max_n: int = 20,
    thresholds: Sequence[float] = THRESHOLDS_M,
) -> Dict[str, Any]:
    """Every metric of one evaluation as a JSON-ready dict (plain numbers, NaN as None).

    ``max_n`` larger than k is clipped to k, and N in ``ns`` larger than k are left out (a run
    retrieving 10 has no R@20); recall at distance is R@1."""
    ref = check_positions(reference_utm, "reference_utm")
    qry = check_positions(query_utm, "query_utm")
    ids = _check_ids(ids, len(ref), len(qry))
    radius = _check_radius(radius_m, "radius_m")
    ts = _check_thresholds(thresholds)
    k = ids.shape[1]
    ns_k = tuple(n for n in _check_ns(ns, None) if n <= k)
    (max_n,) = _check_ns((min(int(max_n), k),), None, "max_n")

    tree = _tree(ref)
    pos = _split(*_within(tree, ref, qry, radius))
    hits = first_hit(ids, pos)
    scorable = np.fromiter((p.size > 0 for p in pos), dtype=bool, count=len(pos))
    rd2 = _retrieved_d2(ref, qry, ids)
    any_within = _any_within(tree, ref, qry, ts)
    top1 = np.sqrt(rd2[:, 0])

    recall, curve, at_dist = {}, {}, {}
    for c in CONVENTIONS:
        cv = _curve(hits, scorable, max(max_n, *ns_k) if ns_k else max_n, c)
        recall[c] = {f"R@{n}": _json_float(cv[n - 1]) for n in ns_k}
        curve[c] = [_json_float(v) for v in cv[:max_n]]
        at_dist[c] = {
            f"{t:g}": {f"R@{n}": _json_float(v) for n, v in r.items()}
            for t, r in _at_distances(rd2, any_within, (1,), c).items()
        }
    top1_stats: Dict[str, float | None] = {key: _json_float(v) for key, v in distance_quantiles(top1).items()}
    top1_stats["mean"] = _json_float(top1.mean())
    return {
        "radius_m": radius,
        "queries": int(len(qry)),
        "references": int(len(ref)),
        "k": int(k),
        "scorable": int(scorable.sum()),
        "unscorable": int((~scorable).sum()),
        "recall": recall,
        "curve": curve,
        "recall_at_distance": at_dist,
        "top1_distance_m": top1_stats,
    }


def markdown_table(rows: Mapping[str, Mapping[str, Any]], ns: Sequence[int] = NS) -> str:
    """A Markdown table of :func:`summary` dicts in the paper's layout: one row per label, R@N in %
    for the scorable convention (the paper's), then for ``all``, then queries (scorable/total)."""
    if not rows:
        raise ValueError("rows: no summaries to tabulate")
    ns = _check_ns(ns, None)
    radii = sorted({float(s["radius_m"]) for s in rows.values()})
    within = f"{radii[0]:g} m" if len(radii) == 1 else "each row's radius"

    def cell(s: Mapping[str, Any], conv: str, n: int) -> str:
        v = s.get("recall", {}).get(conv, {}).get(f"R@{n}")
        return "–" if v is None else f"{100 * v:.1f}"

    head = ["", *(f"scorable R@{n}" for n in ns), *(f"all R@{n}" for n in ns), "queries (scorable/total)"]
    lines = [
        f"Recall@N (%), correct within {within}. scorable = the paper's tables (queries with no reference "
        f"within the radius left out, as in the authors' code); all = those queries count as misses "
        f"(VPR-methods-evaluation).",
        "",
        "| " + " | ".join(head) + " |",
        "|" + "---|" + "---:|" * (len(head) - 1),
    ]
    for label, s in rows.items():
        vals = [cell(s, c, n) for c in CONVENTIONS for n in ns]
        name = str(label).replace("|", "\\|")
        lines.append("| " + " | ".join([name, *vals, f"{s['scorable']}/{s['queries']}"]) + " |")
    return "\n".join(lines) + "\n"
