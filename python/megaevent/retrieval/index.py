"""Reference-set indexes over L2-normalised descriptors: exact (faiss flat) and three approximate kinds.

An :class:`Index` owns a faiss index plus what faiss does not promise: a deterministic answer order
(ties to the lower database index, see :mod:`.exact`), checked inputs, chunked building from a
memory-mapped ``.npy`` whose peak memory stays near the index's own size, a measured agreement of
approximate kinds with exact search, and an atomic single-file save.

File format (``save``/``load``): the 16 bytes ``MEGAEVENT-INDEX1``, a little-endian u64 header
length, a UTF-8 JSON header (kind, name, dim, ntotal, params, build_report, source), then the faiss
index as ``faiss.write_index`` writes it.
"""

from __future__ import annotations

import json
import os
import struct
import sys
import time
import weakref
from pathlib import Path
from typing import Any, Dict, Optional, Tuple, Union

import numpy as np

from .._atomic import atomic_file
from .checks import DescriptorError, check_descriptors, check_shape, checked, release
from .exact import exact_search, order

__all__ = ["Index", "search"]

_MAGIC = b"MEGAEVENT-INDEX1"
_CHUNK_BYTES = 32 << 20  # build chunks also stay under this, so the mapped pages of one chunk add little
_MARGIN = 16  # extra candidates fetched from faiss so that ties across the k-th place can be ordered
# One or two queries skip faiss: below 20 queries its flat search gives each query one thread and
# its own pass over the database, while exact_search reads it once on every core (benches/NOTES.md).
_SMALL_BATCH = 2
_RESCORE_QUERIES = 32
_RECALL_ROWS = 1000

Source = Union[np.ndarray, str, "os.PathLike[str]"]


def _faiss() -> Any:
    try:
        import faiss
    except ImportError as e:  # faiss is the `eval` extra
        raise ImportError("megaevent.retrieval indexes need faiss: pip install 'megaevent[eval]' (or faiss-cpu)") from e
    return faiss


def _divisor_near(d: int, target: int) -> int:
    """The divisor of ``d`` closest to ``target`` (the smaller on a tie)."""
    return min((s for s in range(1, d + 1) if d % s == 0), key=lambda s: (abs(s - target), s))


def _open(source: Source) -> Tuple[np.ndarray, Optional[Path]]:
    if isinstance(source, (str, os.PathLike)):
        path = Path(source)
        if not path.is_file():
            raise FileNotFoundError(f"descriptor file {path} not found")
        try:
            return np.load(path, mmap_mode="r", allow_pickle=False), path
        except ValueError as e:
            raise DescriptorError(f"descriptor file {path} is not a readable .npy array: {e}") from e
    return (source if isinstance(source, np.ndarray) else np.asarray(source)), None


class Index:
    """A searchable reference set: faiss storage, the ordering rule, checks, build, save and load.

    Kinds: ``flat`` (exact, faiss ``IndexFlatIP``), ``fp16`` (``IndexScalarQuantizer`` QT_fp16, half
    the memory), ``ivfpq`` (``IndexIVFPQ`` over a flat IP quantizer; ``nlist`` lists, ``m`` sub-codes
    of ``nbits``, ``nprobe`` lists visited) and ``hnsw`` (``IndexHNSWFlat`` with ``hnsw_m`` links,
    ``ef_search``). All use the inner product. ``ivfpq`` is trained before its first rows are stored:
    :meth:`build` trains on a seeded sample of the whole set, a bare :meth:`add` on its first chunk.
    """

    KINDS = ("flat", "fp16", "ivfpq", "hnsw")

    def __init__(
        self,
        dim: int,
        kind: str = "flat",
        *,
        name: str = "reference",
        nlist: Optional[int] = None,
        m: Optional[int] = None,
        nbits: int = 8,
        nprobe: int = 16,
        hnsw_m: int = 32,
        ef_search: int = 128,
        seed: int = 0,
    ) -> None:
        if kind not in self.KINDS:
            raise ValueError(f"unknown index kind {kind!r}; expected one of {', '.join(self.KINDS)}")
        if isinstance(dim, bool) or not isinstance(dim, (int, np.integer)) or dim < 1:
            raise ValueError(f"index dimension must be a positive integer, got {dim!r}")
        if m is not None and (m < 1 or dim % m):
            near = sorted(sorted((s for s in range(1, dim + 1) if dim % s == 0), key=lambda s: abs(s - m))[:4])
            raise ValueError(f"ivfpq m={m} must divide the dimension {dim}; divisors near it: {near}")
        for label, v, lo in (("nlist", nlist, 1), ("nbits", nbits, 1), ("nprobe", nprobe, 1), ("hnsw_m", hnsw_m, 2), ("ef_search", ef_search, 1)):
            if v is not None and v < lo:
                raise ValueError(f"{label}={v} must be at least {lo}")
        if nbits > 16:
            raise ValueError(f"nbits={nbits} must be at most 16")
        self.dim, self.kind, self.name = int(dim), kind, name
        given = dict(nlist=nlist, m=m, nbits=nbits, nprobe=nprobe, hnsw_m=hnsw_m, ef_search=ef_search, seed=seed)
        self.params: Dict[str, Any] = {k: None if v is None else int(v) for k, v in given.items()}
        self.build_report: Optional[Dict[str, Any]] = None
        self._source: Any = None  # the exact rows behind an approximate index: a path or a weakref to an array
        self._index: Any = None
        if kind != "ivfpq":
            self._index = self._make()

    # -- construction ------------------------------------------------------------------------------

    def _make(self) -> Any:
        faiss, d, p = _faiss(), self.dim, self.params
        if self.kind == "flat":
            return faiss.IndexFlatIP(d)
        if self.kind == "fp16":
            return faiss.IndexScalarQuantizer(d, faiss.ScalarQuantizer.QT_fp16, faiss.METRIC_INNER_PRODUCT)
        if self.kind == "hnsw":
            index = faiss.IndexHNSWFlat(d, p["hnsw_m"], faiss.METRIC_INNER_PRODUCT)
            index.hnsw.efSearch = p["ef_search"]
            return index
        index = faiss.IndexIVFPQ(faiss.IndexFlatIP(d), d, p["nlist"], p["m"], p["nbits"], faiss.METRIC_INNER_PRODUCT)
        index.cp.seed = index.pq.cp.seed = p["seed"]
        index.nprobe = p["nprobe"]
        return index

    def _train(self, data: np.ndarray, label: str, row0: int = 0) -> int:
        """Size (when not given), create and train the ivfpq index on a seeded sample of ``data``.

        ~sqrt(N) coarse lists (a power of two, >= 39 rows each); sub-vectors of ~16 dimensions (~d/8
        for d < 128): faiss trains 8-dimensional sub-quantizers ~20x slower per dimension on this
        2-core VM (1024-d, 12,800 rows: 100 s for m=128, 4.6 s for m=64); 50 training rows per list
        and per PQ centroid (at most all N).
        """
        n, p = len(data), self.params
        if p["nlist"] is None:
            p["nlist"] = max(1, min(1 << (int(np.sqrt(n)).bit_length() - 1), n // 39))
        if p["m"] is None:
            p["m"] = self.dim // _divisor_near(self.dim, min(16, max(1, self.dim // 8)))
        size = min(n, 50 * max(p["nlist"], 1 << p["nbits"]))
        if size < max(p["nlist"], 1 << p["nbits"]):
            raise ValueError(
                f"{label}: an ivfpq index with nlist={p['nlist']}, nbits={p['nbits']} needs at least "
                f"{max(p['nlist'], 1 << p['nbits'])} rows to train, got {n}; lower nbits/nlist or use another kind"
            )
        rows = np.sort(np.random.default_rng([p["seed"], 0]).choice(n, size, replace=False))
        sample = checked(data[rows], label, dim=self.dim, rows=rows + row0)
        release(data)
        self._index = self._make()
        self._index.train(sample)
        return size

    def _reserve(self, n: int) -> None:
        """Allocate the final code storage of the flat kinds once, so it never grows by copying.
        It stays in small pages: huge pages sped a batch-1 scan a little and slowed the build more."""
        if self.kind == "ivfpq":
            return
        flat = _faiss().downcast_index(self._index.storage) if self.kind == "hnsw" else self._index
        flat.codes.resize((flat.ntotal + n) * flat.code_size)  # the capacity stays when the size shrinks back
        flat.codes.resize(flat.ntotal * flat.code_size)

    def _add(self, chunk: object, label: str, row0: int = 0) -> None:
        x = checked(chunk, label, dim=self.dim, row0=row0)
        if self._index is None:
            self._train(x, label, row0)
        self._index.add(x)
        release(x)

    def add(self, chunk: object) -> None:
        """Check ``chunk`` (rows numbered within it in errors) and append it; ids continue from :attr:`ntotal`."""
        label = _label(self.name)
        a = check_shape(chunk, label)
        if a.shape[1] != self.dim:
            raise DescriptorError(f"{label}: dimension {a.shape[1]}, but the {self.name} index has dimension {self.dim}")
        self._add(a, label)
        self._source = None  # rows not from the build source: agreement needs database= now

    @classmethod
    def build(
        cls,
        source: Source,
        kind: str = "flat",
        *,
        name: Optional[str] = None,
        chunk_rows: int = 16384,
        progress: bool = False,
        check_recall: bool = True,
        **params: Any,
    ) -> "Index":
        """Build an index from an array or a ``.npy`` path (memory-mapped), adding it in checked chunks.

        Chunks hold at most ``chunk_rows`` rows and at most 32 MiB of float32, and the storage of the
        flat kinds is allocated once up front, so the peak memory is the index plus one chunk.
        ``ivfpq`` first trains on a sample (``np.random.default_rng([seed, 0])``, 50 rows per list
        and per PQ centroid). With ``check_recall`` the approximate kinds then search
        ``min(1000, N)`` database rows, drawn sorted by ``np.random.default_rng([seed, 1]).choice(N,
        size, replace=False)``, and compare with exact search (:meth:`agreement`); :attr:`build_report`
        gets ``recall@1``, ``recall@10``, ``queries``, ``build_s``, ``check_s``, ``seed`` (and
        ``train_rows`` for ivfpq), stderr one line. ``name`` defaults to the file name, else ``"reference"``.
        """
        data, path = _open(source)
        if name is None:
            name = path.name if path else "reference"
            label = f"descriptors {path}" if path else _label(name)
        else:
            label = f"{_label(name)} {path}" if path else _label(name)
        if chunk_rows < 1:
            raise ValueError(f"chunk_rows={chunk_rows} must be at least 1")
        data = check_shape(data, label)
        n, d = data.shape
        self = cls(d, kind, name=name, **params)
        t0 = time.perf_counter()
        report: Dict[str, Any] = {}
        if self._index is None:
            report["train_rows"] = self._train(data, label)
        self._reserve(n)
        step = max(1, min(chunk_rows, _CHUNK_BYTES // (4 * d)))
        bar = _bar(progress, n, f"{kind} index {name}")
        for i in range(0, n, step):
            self._add(data[i : i + step], label, row0=i)
            release(data)
            if bar is not None:
                bar.update(min(step, n - i))
        if bar is not None:
            bar.close()
        if kind != "flat":
            self._source = str(path.resolve()) if path else weakref.ref(data)
        if check_recall and kind != "flat":
            t1 = time.perf_counter()
            rows = np.sort(np.random.default_rng([self.params["seed"], 1]).choice(n, min(_RECALL_ROWS, n), replace=False))
            queries = checked(data[rows], label, rows=rows)
            release(data)
            k = min(10, n)
            report.update(self.agreement(queries, k, database=data))
            report.update(build_s=t1 - t0, check_s=time.perf_counter() - t1, seed=self.params["seed"])
            self.build_report = report
            print(
                f"{kind} index of {n} x {d}: recall@1 {report['recall@1']:.3f}, recall@{k} {report[f'recall@{k}']:.3f} "
                f"against exact search on {len(rows)} sampled rows",
                file=sys.stderr,
            )
        return self

    # -- search ------------------------------------------------------------------------------------

    @property
    def ntotal(self) -> int:
        """Rows stored."""
        return 0 if self._index is None else int(self._index.ntotal)

    @property
    def nbytes(self) -> int:
        """Bytes of what the index stores: vectors or codes, plus ids, centroids and graph links where it has them."""
        if self._index is None:
            return 0
        n, d = self.ntotal, self.dim
        if self.kind == "flat":
            return 4 * n * d
        if self.kind == "fp16":
            return 2 * n * d
        if self.kind == "hnsw":
            h = self._index.hnsw
            return 4 * n * d + 4 * h.neighbors.size() + 4 * h.levels.size() + 8 * h.offsets.size()
        p = self.params
        return n * (self._index.code_size + 8) + 4 * p["nlist"] * d + 4 * d * (1 << p["nbits"])

    def _check_queries(self, queries: object, k: int) -> Tuple[np.ndarray, int]:
        a = check_shape(queries, "query descriptors")
        if a.shape[1] != self.dim:
            raise DescriptorError(f"query descriptors: dimension {a.shape[1]}, but the {self.name} index has dimension {self.dim}")
        return check_descriptors(a, "query descriptors"), _check_k(k, self.ntotal, f"the {self.name} index")

    def _exact_rows(self) -> Optional[np.ndarray]:
        """A NumPy view of the exact float32 rows faiss stores (flat and hnsw), else None."""
        if self.kind not in ("flat", "hnsw") or self._index is None:
            return None
        faiss = _faiss()
        flat = faiss.downcast_index(self._index.storage) if self.kind == "hnsw" else self._index
        return faiss.rev_swig_ptr(flat.get_xb(), flat.ntotal * self.dim).reshape(flat.ntotal, self.dim)

    def search(self, queries: object, k: int) -> Tuple[np.ndarray, np.ndarray]:
        """Top-k of each query: (float32 scores (Q, k), int64 ids (Q, k)), best first, ties to the lower id.

        fp16 and ivfpq return their codes' approximate scores, hnsw the exact scores of the rows its
        graph search found; where an approximate kind finds fewer than k rows the rest are id -1.
        """
        q, k = self._check_queries(queries, k)
        n = self.ntotal
        if self.kind == "flat" and len(q) <= _SMALL_BATCH:
            return exact_search(self._exact_rows(), q, k)
        fetch = min(n, k + _MARGIN)
        d, i, redo = order(*self._candidates(q, fetch), k, n)
        while len(redo):  # a tie run longer than the margin: fetch twice as many for those queries
            fetch = min(n, 2 * fetch)
            d[redo], i[redo], again = order(*self._candidates(q[redo], fetch), k, n)
            redo = redo[again]
        return d, i

    def _candidates(self, q: np.ndarray, fetch: int) -> Tuple[np.ndarray, np.ndarray]:
        """faiss's ``fetch`` best of each query. HNSW's scores are rescored from the stored rows:
        faiss scores a graph's neighbours four at a time, with other rounding than one at a time,
        so the score of a row would depend on the path the search took, and so on how the graph
        was added (an ulp apart between a memory-mapped build in chunks and one of the array)."""
        d, i = self._index.search(q, fetch)
        if self.kind == "hnsw":
            rows, found = self._exact_rows(), i >= 0
            for a in range(0, len(q), _RESCORE_QUERIES):  # bounded memory: 32 queries' candidate rows
                b = slice(a, a + _RESCORE_QUERIES)
                exact = np.einsum("qkd,qd->qk", rows[np.where(found[b], i[b], 0)], q[b])
                d[b] = np.where(found[b], exact, d[b])
        return d, i

    def agreement(self, queries: object, k: int = 10, *, database: Optional[Source] = None) -> Dict[str, float]:
        """Agreement of this index with exact search on ``queries``: recall@1 and recall@k.

        recall@1 is the share of queries whose top-1 id equals the exact top-1; recall@k the mean
        overlap of the two top-k sets over k. The exact rows are ``database`` when given, else the set
        the index was built from (its ``.npy`` path, or the array while it is alive), else the
        index's own rows for flat and hnsw.
        """
        q, k = self._check_queries(queries, k)
        exact = self._database(database)
        _, got = self.search(q, k)
        _, want = exact_search(exact, q, k)
        overlap = [len(np.intersect1d(a, b)) for a, b in zip(got, want)]
        return {"recall@1": float(np.mean(got[:, 0] == want[:, 0])), f"recall@{k}": float(np.mean(overlap)) / k, "queries": len(q)}

    def _database(self, database: Optional[Source]) -> np.ndarray:
        if database is None and isinstance(self._source, weakref.ref):
            database = self._source()
        elif database is None and isinstance(self._source, str) and Path(self._source).is_file():
            database = self._source
        if database is not None:
            data, path = _open(database)
            data = check_shape(data, f"exact descriptors {path}" if path else "exact descriptors")
            if data.shape != (self.ntotal, self.dim):
                raise ValueError(f"exact descriptors have shape {data.shape}, but the {self.name} index holds {self.ntotal} x {self.dim}")
            return data
        rows = self._exact_rows()
        if rows is None:
            raise ValueError(f"agreement of the {self.kind} index {self.name} needs the exact descriptors it holds: pass database=")
        return rows

    # -- persistence -------------------------------------------------------------------------------

    def save(self, path: Union[str, "os.PathLike[str]"]) -> None:
        """Write the index to ``path`` atomically (a temporary file beside it, then ``os.replace``)."""
        if self._index is None:
            raise ValueError(f"the {self.kind} index {self.name} is empty and untrained: nothing to save")
        faiss, path = _faiss(), Path(path)
        header = json.dumps(
            dict(
                kind=self.kind, name=self.name, dim=self.dim, ntotal=self.ntotal, params=self.params, build_report=self.build_report,
                source=self._source if isinstance(self._source, str) else None,
            )
        ).encode()
        with atomic_file(path, fsync=True) as f:
            f.write(_MAGIC + struct.pack("<Q", len(header)) + header)
            faiss.write_index(self._index, faiss.PyCallbackIOWriter(f.write))

    @classmethod
    def load(cls, path: Union[str, "os.PathLike[str]"]) -> "Index":
        """Read an index written by :meth:`save`; a missing, foreign, truncated or corrupt file is refused naming it."""
        faiss, path = _faiss(), Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"index file {path} not found")
        with open(path, "rb") as f:
            if f.read(len(_MAGIC)) != _MAGIC:
                raise ValueError(f"{path} is not a megaevent index file (it does not start with {_MAGIC.decode()})")
            try:
                (size,) = struct.unpack("<Q", f.read(8))
                if size > path.stat().st_size:
                    raise ValueError(f"header length {size} exceeds the file")
                h = json.loads(f.read(size).decode())
                self = cls(h["dim"], h["kind"], name=h["name"], **h["params"])
                self._index = faiss.read_index(faiss.PyCallbackIOReader(f.read))
            except (struct.error, UnicodeDecodeError, KeyError, TypeError, ValueError, RuntimeError, MemoryError, OverflowError) as e:
                why = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
                raise ValueError(f"index file {path} is truncated or corrupt: {why}") from None
        if (self._index.ntotal, self._index.d) != (h["ntotal"], h["dim"]):
            raise ValueError(f"index file {path} is corrupt: its header says {h['ntotal']} x {h['dim']}, the index holds {self._index.ntotal} x {self._index.d}")
        if self.kind == "ivfpq":
            self._index.nprobe = self.params["nprobe"]
        elif self.kind == "hnsw":
            self._index.hnsw.efSearch = self.params["ef_search"]
        self.build_report, self._source = h.get("build_report"), h.get("source")
        return self

    def __repr__(self) -> str:
        return f"Index(kind={self.kind!r}, name={self.name!r}, ntotal={self.ntotal}, dim={self.dim})"


def _label(name: str) -> str:
    """How errors name an index's rows: ``"<name> descriptors"`` unless the name says so already."""
    return name if "descriptors" in name else f"{name} descriptors"


def _check_k(k: object, n: int, holder: str) -> int:
    if isinstance(k, bool) or not isinstance(k, (int, np.integer)):
        raise TypeError(f"k must be an integer, got {k!r}")
    if not 1 <= k <= n:
        raise ValueError(f"k={k} is out of range: {holder} holds {n} rows (need 1 <= k <= {n})")
    return int(k)


def _bar(progress: bool, total: int, desc: str) -> Any:
    if not progress:
        return None
    try:
        from tqdm import tqdm
    except ImportError:
        return None
    return tqdm(total=total, unit="rows", desc=desc)


def search(database: Source, queries: object, k: int, *, kind: str = "flat") -> Tuple[np.ndarray, np.ndarray]:
    """Top-k of ``queries`` in ``database`` (an array or a ``.npy`` path): the contract of :meth:`Index.search`.

    Builds an :class:`Index` of ``kind`` (no recall check) and searches it; an exact search of one or
    two queries reads the checked database in place instead (the same path, without the copy).
    """
    data, path = _open(database)
    label = f"reference descriptors {path}" if path else "reference descriptors"
    data = check_shape(data, label)
    q = check_shape(queries, "query descriptors")
    if q.shape[1] != data.shape[1]:
        raise DescriptorError(f"query descriptors: dimension {q.shape[1]}, but the reference set has dimension {data.shape[1]}")
    k = _check_k(k, len(data), "the reference set")
    if kind == "flat" and len(q) <= _SMALL_BATCH:
        return exact_search(checked(data, label), check_descriptors(q, "query descriptors"), k)
    return Index.build(data if path is None else path, kind, check_recall=False).search(q, k)
