"""Exact top-20 retrieval on the CPU: megaevent.retrieval against the authors' torch matching and NumPy.

A random unit float32 database is written in chunks to a temporary memory-mapped ``.npy``; queries
are noisy copies of database rows (so the exact top-1 means something for the approximate kinds).
Peers run in one process, interleaved in a fresh random order each repeat; medians are reported:

* batch 256 over all queries (seconds): ours (``Index`` flat built from the ``.npy``), the authors'
  matching (torch on the CPU, 2 threads: chunked ``q @ r.T`` + ``topk``) and NumPy (``q @ db.T`` in
  chunks + ``argpartition``);
* batch 1 (ms per query, >= 20 distinct queries after warm-up): the same three, raw faiss flat
  search, and the floor "read the database once from memory" (the faster of a NumPy reduction and
  a 2-thread read, same query slot);
* peak memory: each candidate loads or builds in a fresh process; the peak RSS (``VmHWM``: a child's
  ``ru_maxrss`` starts from its parent's peak at the fork) relative to the database's bytes;
* fp16 and ivfpq beside exact (each in its own process): build, search, recall@1 against exact.

    python -m benches.bench_retrieval --size small             # 20,000 x 1024, quick check
    python -m benches.bench_retrieval --size brisbane --json b.json
    python -m benches.bench_retrieval --size springfield        # 132,569 x 8448: ~10 GB RAM, 5 GB in --dir
"""

from __future__ import annotations

import argparse
import json
import os
import random
import re
import statistics
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any, Callable, Dict, List

import numpy as np

REPO_PYTHON = Path(__file__).resolve().parents[1] / "python"
sys.path.insert(0, str(REPO_PYTHON))  # the working tree's megaevent, as the tests use it

SIZES = {"small": (20_000, 1024, 1000), "brisbane": (20_000, 8448, 3000), "springfield": (132_569, 8448, 5557)}
K, BATCH, NOISE = 20, 256, 0.75


def vmhwm() -> int:
    """Peak resident bytes of this process (Linux ``VmHWM``)."""
    return int(re.search(r"VmHWM:\s+(\d+)", Path("/proc/self/status").read_text()).group(1)) * 1024


def unit(x: np.ndarray) -> np.ndarray:
    return (x / np.linalg.norm(x, axis=1, keepdims=True)).astype(np.float32)


def make_data(folder: Path, n: int, d: int, nq: int) -> None:
    """``db.npy`` (n x d unit rows, written 4096 rows at a time) and ``q.npy`` (noisy copies of random rows)."""
    rng = np.random.default_rng(0)
    db = np.lib.format.open_memmap(folder / "db.npy", mode="w+", dtype=np.float32, shape=(n, d))
    for i in range(0, n, 4096):
        db[i : i + 4096] = unit(rng.standard_normal((min(4096, n - i), d), dtype=np.float32))
    rows = np.sort(rng.choice(n, nq, replace=False))
    q = unit(db[rows] + NOISE * rng.standard_normal((nq, d), dtype=np.float32) / np.sqrt(d))
    db.flush()
    del db
    np.save(folder / "q.npy", rng.permutation(q))


# -- candidates: top-20 ids of a batch of queries ------------------------------------------------


def numpy_topk(db: np.ndarray, q: np.ndarray, k: int = K) -> np.ndarray:
    s = q @ db.T
    part = np.argpartition(-s, k - 1, axis=1)[:, :k]
    o = np.argsort(-np.take_along_axis(s, part, axis=1), axis=1, kind="stable")
    return np.take_along_axis(part, o, axis=1)


def torch_topk(r: Any, q: Any, k: int = K) -> Any:
    import torch

    with torch.inference_mode():
        return torch.topk(q @ r.T, k, dim=1).indices


def in_batches(fn: Callable[[Any], Any], q: Any, batch: int = BATCH) -> List[Any]:
    return [fn(q[i : i + batch]) for i in range(0, len(q), batch)]


# -- children: one candidate per fresh process ---------------------------------------------------


def child_peak(name: str, db_path: str) -> Dict[str, Any]:
    """Load or build one candidate's database and report the process's peak RSS."""
    if name == "authors":
        import torch

        base = vmhwm()
        kept = torch.from_numpy(np.load(db_path))
    elif name == "numpy":
        base = vmhwm()
        kept = np.load(db_path)
    else:
        import faiss  # noqa: F401  (its libraries count in the baseline, not the build)
        from megaevent.retrieval import Index

        base = vmhwm()
        kept = Index.build(db_path, "flat")
    peak = vmhwm()
    del kept
    return {"peak_bytes": peak, "baseline_bytes": base}


def child_approx(kind: str, db_path: str, q_path: str, out: str, nq: str) -> Dict[str, Any]:
    """Build an approximate index from the file (with its recall check), search the first ``nq`` queries, save the ids."""
    import faiss  # noqa: F401
    from megaevent.retrieval import Index

    q = np.load(q_path)[: int(nq)]
    base = vmhwm()
    t = time.perf_counter()
    index = Index.build(db_path, kind)
    build_s = time.perf_counter() - t
    peak = vmhwm()
    t = time.perf_counter()
    ids = np.concatenate([index.search(c, K)[1] for c in in_batches(lambda c: c, q)])
    search_s = time.perf_counter() - t
    one = []
    for i in range(23):
        t = time.perf_counter()
        index.search(q[i : i + 1], K)
        one.append(time.perf_counter() - t)
    np.save(out, ids)
    return {
        "kind": kind, "build_s": build_s, "search_s": search_s, "searched": len(q), "batch1_ms": 1e3 * statistics.median(one[3:]),
        "peak_bytes": peak, "baseline_bytes": base, "nbytes": index.nbytes, "params": index.params, "build_report": index.build_report,
    }


def run_child(*args: str) -> Dict[str, Any]:
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(REPO_PYTHON), os.environ.get("PYTHONPATH", "")]))
    done = subprocess.run([sys.executable, __file__, "--child", *args], env=env, capture_output=True, text=True)
    if done.returncode:
        raise SystemExit(f"child {args[0]} failed:\n{done.stderr}")
    return json.loads(done.stdout.strip().splitlines()[-1])


# -- the interleaved exact comparison ------------------------------------------------------------


def interleaved(cands: Dict[str, Callable[[], Any]], repeats: int) -> Dict[str, List[float]]:
    times: Dict[str, List[float]] = {n: [] for n in cands}
    for _ in range(repeats):
        order = list(cands)
        random.shuffle(order)
        for n in order:
            t = time.perf_counter()
            cands[n]()
            times[n].append(time.perf_counter() - t)
    return times


def exact_comparison(folder: Path, repeats: int, queries1: int) -> Dict[str, Any]:
    import faiss
    import torch

    from megaevent.retrieval import Index

    torch.set_num_threads(2)
    t = time.perf_counter()
    index = Index.build(folder / "db.npy", "flat")
    build_s = time.perf_counter() - t
    db = np.load(folder / "db.npy")  # in RAM for NumPy and torch (torch shares it)
    r = torch.from_numpy(db)
    q = np.load(folder / "q.npy")
    qt = torch.from_numpy(q)
    got: Dict[str, np.ndarray] = {}

    def keep(name: str, parts: List[Any]) -> None:
        got[name] = np.concatenate([np.asarray(p) for p in parts])

    big = interleaved(
        {
            "ours": lambda: keep("ours", in_batches(lambda c: index.search(c, K)[1], q)),
            "authors": lambda: keep("authors", in_batches(lambda c: torch_topk(r, c).numpy(), qt)),
            "numpy": lambda: keep("numpy", in_batches(lambda c: numpy_topk(db, c), q)),
        },
        repeats,
    )
    stored = index._exact_rows()  # the rows our batch-1 search reads
    halves = [stored[: len(stored) // 2], stored[len(stored) // 2 :]]
    pool = ThreadPoolExecutor(2)

    def read2() -> None:
        list(pool.map(lambda h: h.sum(dtype=np.float32), halves))

    one: Dict[str, List[float]] = {n: [] for n in ("ours", "faiss", "authors", "numpy", "read1", "read2")}
    picks = np.random.default_rng(1).choice(len(q), 5 + queries1, replace=False)
    for j, p in enumerate(picks):
        qq, qqt = q[p : p + 1], qt[p : p + 1]
        times = interleaved(
            {
                "ours": lambda: index.search(qq, K), "faiss": lambda: index._index.search(qq, K),
                "authors": lambda: torch_topk(r, qqt), "numpy": lambda: numpy_topk(db, qq),
                "read1": lambda: stored.sum(dtype=np.float32), "read2": read2,
            },
            1,
        )
        if j >= 5:  # warm-up first
            for n, v in times.items():
                one[n] += v
    floor = [min(a, b) for a, b in zip(one["read1"], one["read2"])]
    same = {n: float(np.mean((got[n] == got["ours"]).all(axis=1))) for n in ("authors", "numpy") if got}
    return {
        "ours_build_s": build_s, "threads_faiss": faiss.omp_get_max_threads(), "threads_torch": torch.get_num_threads(),
        "batch256_s": {n: statistics.median(v) for n, v in big.items() if v}, "batch256_all_s": big,
        "batch1_ms": {n: 1e3 * statistics.median(v) for n, v in one.items()}, "read_once_ms": 1e3 * statistics.median(floor),
        "batch1_queries": queries1, "same_top20_as_ours": same, "exact_top1": got["ours"][:, 0].tolist() if got else [],
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", choices=SIZES, default="small")
    ap.add_argument("--repeats", type=int, default=None, help="batch-256 repeats (default 3, 1 at springfield; 0: skip)")
    ap.add_argument("--queries1", type=int, default=25, help="distinct batch-1 queries measured (after 5 warm-ups)")
    ap.add_argument("--dir", default=None, help="folder for the temporary database (default: the system temp)")
    ap.add_argument("--skip-approx", action="store_true", help="leave out fp16 and ivfpq")
    ap.add_argument("--approx-queries", type=int, default=None, help="queries fp16/ivfpq search (default all, 1000 at springfield)")
    ap.add_argument("--json", help="also write the figures here")
    ap.add_argument("--child", nargs="+", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        what, *rest = args.child
        print(json.dumps(child_peak(rest[0], rest[1]) if what == "peak" else child_approx(*rest)))
        return 0

    n, d, nq = SIZES[args.size]
    repeats = args.repeats if args.repeats is not None else (1 if args.size == "springfield" else 3)
    if repeats == 0:
        args.skip_approx = True  # their recall needs the exact batch-256 answers
    with tempfile.TemporaryDirectory(dir=args.dir, prefix="bench_retrieval_") as tmp:
        folder = Path(tmp)
        t = time.perf_counter()
        make_data(folder, n, d, nq)
        db_bytes = 4 * n * d
        print(f"exact top-{K}, {args.size}: {n} x {d} float32 ({db_bytes / 1e9:.2f} GB), {nq} queries; "
              f"data written in {time.perf_counter() - t:.1f} s; load {os.getloadavg()[0]:.1f}", flush=True)
        res: Dict[str, Any] = {"size": args.size, "n": n, "dim": d, "queries": nq, "db_bytes": db_bytes, "repeats": repeats}
        res["peak"] = {c: run_child("peak", c, str(folder / "db.npy")) for c in ("ours", "authors", "numpy")}
        approx = {}
        if not args.skip_approx:
            for kind in ("fp16", "ivfpq"):
                nqa = str(args.approx_queries or (1000 if args.size == "springfield" else nq))
                approx[kind] = run_child("approx", kind, str(folder / "db.npy"), str(folder / "q.npy"), str(folder / f"{kind}.npy"), nqa)
                print(f"  {kind} built and searched", flush=True)
        ex = exact_comparison(folder, repeats, args.queries1)
        top1 = np.asarray(ex.pop("exact_top1"))
        for kind, a in approx.items():
            ids = np.load(folder / f"{kind}.npy")
            a["recall@1"] = float(np.mean(ids[:, 0] == top1[: len(ids)]))
        res.update(exact=ex, approx=approx, load_end=os.getloadavg()[0])

    b1, b256, pk = ex["batch1_ms"], ex["batch256_s"], res["peak"]
    print(f"\n{'candidate':18} {'batch 256, all (s)':>18} {'batch 1 (ms/query)':>19} {'peak RSS / db (less baseline)':>30}")
    for c, label in (("ours", "ours (flat)"), ("faiss", "faiss flat, raw"), ("authors", "authors (torch)"), ("numpy", "numpy")):
        p = pk.get(c)
        mem = f"{p['peak_bytes'] / db_bytes:.3f}x ({(p['peak_bytes'] - p['baseline_bytes']) / db_bytes:.3f}x)" if p else "-"
        s256 = f"{b256[c]:.2f}" if c in b256 else "-"
        print(f"{label:18} {s256:>18} {b1[c]:>19.1f} {mem:>30}")
    print(f"{'read once (floor)':18} {'':>18} {ex['read_once_ms']:>19.1f}   (1 thread {b1['read1']:.1f}, 2 threads {b1['read2']:.1f})")
    nan = float("nan")
    ratios = {
        "batch1_over_read_once": b1["ours"] / ex["read_once_ms"], "ours_over_authors_batch1": b1["ours"] / b1["authors"],
        "ours_over_authors_batch256": b256["ours"] / b256["authors"] if b256 else nan,
        "ours_over_numpy_batch256": b256["ours"] / b256["numpy"] if b256 else nan,
        "ours_over_faiss_batch1": b1["ours"] / b1["faiss"], "peak_over_db": pk["ours"]["peak_bytes"] / db_bytes,
    }
    res["ratios"] = ratios
    print(f"ratios: ours batch 1 / read once {ratios['batch1_over_read_once']:.2f} (target <= 1.5); ours / authors "
          f"{ratios['ours_over_authors_batch1']:.2f} at batch 1, {ratios['ours_over_authors_batch256']:.2f} at batch 256 "
          f"(target <= 1.0); ours / raw faiss at batch 1 {ratios['ours_over_faiss_batch1']:.2f}; peak / db {ratios['peak_over_db']:.3f} (target < 1.2)")
    print(f"same top-{K} as ours (share of queries): {ex['same_top20_as_ours']}; flat built in {ex['ours_build_s']:.1f} s; "
          f"threads faiss {ex['threads_faiss']}, torch {ex['threads_torch']}; load at end {res['load_end']:.1f}")
    if approx:
        print(f"\n{'kind':6} {'build (s)':>9} {'check (s)':>9} {'search (s)':>10} {'queries':>7} {'batch 1 (ms)':>12} "
              f"{'recall@1 vs exact':>17} {'build_report r@1/r@10':>21} {'index MB':>9} {'peak / db':>9}")
        for kind, a in approx.items():
            rep = a["build_report"]
            print(f"{kind:6} {rep['build_s']:>9.1f} {rep['check_s']:>9.1f} {a['search_s']:>10.2f} {a['searched']:>7} "
                  f"{a['batch1_ms']:>12.1f} {a['recall@1']:>17.3f} {rep['recall@1']:>10.3f}/{rep['recall@10']:.3f} "
                  f"{a['nbytes'] / 2**20:>9.0f} {a['peak_bytes'] / db_bytes:>9.3f}")
        print(f"(each kind in its own process, after the exact peers; exact flat at batch 256 took {b256['ours']:.2f} s for all "
              f"{nq} queries; build_report: {min(1000, n)} database rows as queries; check: that recall check)")
    if args.json:
        Path(args.json).write_text(json.dumps(res, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
