"""Exact inner-product top-k in NumPy, and the ordering rule every search result follows.

The rule: best (highest inner product) first, equal scores towards the lower database index,
including ties that straddle the k-th place. :func:`order` applies it to candidate lists (from
faiss), :func:`exact_search` computes it from scratch: what the "flat" index runs for one or two
queries and what approximate indexes are measured against. A few queries against a database in
memory go to the Rust core's scan, which reads the database once and keeps each thread's best
rows as it goes; more queries, or a memory-mapped database, go through matrix products.
"""

from __future__ import annotations

from typing import Tuple

import numpy as np

from .. import _core
from .checks import RELEASE_BYTES, release

_BLOCK_BYTES = 8 << 20  # database rows per product: a few MB (fits L3 beside the queries)
_SCORES_BYTES = 128 << 20  # queries per pass: their (Q, N) float32 score matrix stays under this
_SCAN_QUERIES = 4  # up to this many queries, the core's single scan beats a matrix product (benches/bench_retrieval.py)


def scores(database: np.ndarray, queries: np.ndarray) -> np.ndarray:
    """``queries @ database.T`` as float32 (Q, N): blocks of database rows (converted to float32 as
    they go) meet all queries in one product each, so the database is streamed once; pages of a
    read-only memory-mapped database are released as it is read. (A few queries against an
    in-memory database take the core's scan instead, in :func:`exact_search`.)
    """
    n, d = database.shape
    out = np.empty((len(queries), n), np.float32)
    step = max(64, _BLOCK_BYTES // (4 * d))
    read = 0
    for i in range(0, n, step):
        block = database[i : i + step]
        if block.dtype != np.float32:
            block = block.astype(np.float32)
        out[:, i : i + len(block)] = block @ queries[0] if len(queries) == 1 else (block @ queries.T).T
        read += block.nbytes
        if read >= RELEASE_BYTES:
            release(database)
            read = 0
    release(database)
    return out


def top_k(s: np.ndarray, k: int) -> Tuple[np.ndarray, np.ndarray]:
    """The k best of each row of a (Q, N) score matrix by the ordering rule: (float32 scores, int64 ids)."""
    nq, n = s.shape
    if k < n:
        ids = np.argpartition(s, n - k, axis=1)[:, n - k :]
        vals = np.take_along_axis(s, ids, axis=1)
        kth = vals.min(axis=1, keepdims=True)
        # argpartition keeps an arbitrary subset of the scores equal to the k-th: redo rows where it had to choose.
        for r in np.flatnonzero((s == kth).sum(axis=1) > (vals == kth).sum(axis=1)):
            cand = np.flatnonzero(s[r] >= kth[r, 0])
            ids[r] = cand[np.lexsort((cand, -s[r, cand]))[:k]]
            vals[r] = s[r, ids[r]]
    else:
        ids = np.broadcast_to(np.arange(n), (nq, n)).copy()
        vals = s.copy()
    o = np.lexsort((ids, -vals), axis=1)
    return np.take_along_axis(vals, o, axis=1), np.take_along_axis(ids, o, axis=1).astype(np.int64)


def exact_search(database: np.ndarray, queries: np.ndarray, k: int) -> Tuple[np.ndarray, np.ndarray]:
    """Exact top-k of float32 ``queries`` against ``database`` (any float dtype, may be memory-mapped).

    Queries go in passes whose score matrix fits :data:`_SCORES_BYTES`; inputs are assumed checked.
    """
    n = len(database)
    if (len(queries) <= _SCAN_QUERIES and database.dtype == np.float32 and database.flags.c_contiguous
            and not isinstance(database, np.memmap)):
        return _core.inner_product_top_k(database, np.ascontiguousarray(queries, np.float32), k)
    per = max(1, _SCORES_BYTES // (4 * n))
    out_s = np.empty((len(queries), k), np.float32)
    out_i = np.empty((len(queries), k), np.int64)
    for a in range(0, len(queries), per):
        out_s[a : a + per], out_i[a : a + per] = top_k(scores(database, queries[a : a + per]), k)
    return out_s, out_i


def order(d: np.ndarray, i: np.ndarray, k: int, n: int) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Sort fetched candidates (Q, F) by the ordering rule and keep k.

    Also returns the rows whose answer may be incomplete: the last fetched score still equals the
    k-th (a tie run longer than the fetch), the fetch did not cover all ``n`` rows, and the last
    candidate is a real one (faiss pads missing results with id -1).
    """
    o = np.lexsort((i, -d), axis=1)
    d = np.take_along_axis(d, o, axis=1)
    i = np.take_along_axis(i, o, axis=1)
    f = d.shape[1]
    redo = np.flatnonzero((d[:, f - 1] == d[:, k - 1]) & (i[:, f - 1] >= 0)) if f < n else np.empty(0, np.int64)
    return d[:, :k].astype(np.float32, copy=False), i[:, :k].astype(np.int64, copy=False), redo
