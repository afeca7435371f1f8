"""megaevent.retrieval against a plain NumPy brute force: exact order, ties, approximate agreement, build, I/O, errors."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

faiss = pytest.importorskip("faiss")

import megaevent  # noqa: E402
from megaevent.retrieval import DescriptorError, Index, check_descriptors, search  # noqa: E402

RNG = np.random.default_rng(20240611)


def unit(x: np.ndarray) -> np.ndarray:
    return (x / np.linalg.norm(x, axis=1, keepdims=True)).astype(np.float32)


def randn(n: int, d: int) -> np.ndarray:
    return unit(RNG.standard_normal((n, d)))


def brute(db: np.ndarray, q: np.ndarray):
    """Every database row of every query, in float64, ordered by (-score, id): (scores, ids), each (Q, N)."""
    s = q.astype(np.float64) @ db.astype(np.float64).T
    o = np.lexsort((np.broadcast_to(np.arange(len(db)), s.shape), -s), axis=1)
    return np.take_along_axis(s, o, axis=1), o, s


def assert_exact(scores, ids, db, q, k, atol=1e-5):
    """``(scores, ids)`` is the exact top-k up to float32 rounding: where the brute force has no near-tie, ids are its ids."""
    rs, ri, full = brute(db, q)
    assert scores.dtype == np.float32 and ids.dtype == np.int64 and scores.shape == ids.shape == (len(q), k)
    np.testing.assert_allclose(scores, rs[:, :k], atol=atol)
    np.testing.assert_allclose(np.take_along_axis(full, ids, axis=1), rs[:, :k], atol=atol)
    assert all(len(set(row)) == k for row in ids.tolist())
    gap = rs[:, :-1] - rs[:, 1:] > atol
    clear = (np.c_[np.ones((len(q), 1), bool), gap] & np.c_[gap, np.ones((len(q), 1), bool)])[:, :k]
    assert clear.mean() > 0.9, "the data leaves too few clear places for the comparison to mean anything"
    np.testing.assert_array_equal(ids[clear], ri[:, :k][clear])


@pytest.mark.parametrize(
    "n,nq,k",
    [(50, 1, 50), (50, 100, 50), (2000, 1, 1), (2000, 1, 20), (2000, 2, 20), (2000, 30, 10), (2000, 100, 1), (300, 3, 300)],
)
def test_flat_search_is_the_numpy_brute_force(n, nq, k):
    db, q = randn(n, 48), randn(nq, 48)
    assert_exact(*search(db, q, k), db, q, k)
    index = Index.build(db)
    assert_exact(*index.search(q, k), db, q, k)
    assert index.nbytes == 4 * n * 48 and index.ntotal == n and index.build_report is None


@pytest.mark.parametrize("d", [3, 15, 17, 33, 8448])
def test_the_few_query_scan_is_the_brute_force_for_dimensions_on_and_off_its_lanes(d):
    db, q = randn(2100, d), randn(2, d)  # 2100 rows: three of the scan's tasks, the last one partial
    for qq in (q[:1], q):
        assert_exact(*search(db, qq, 20), db, qq, 20)


def dyadic(n: int, d: int) -> np.ndarray:
    """Unit rows of four +-0.5 entries or one +-1: every dot product is a multiple of 1/4, exact in float32 in any order."""
    x = np.zeros((n, d), np.float32)
    for r in range(n):
        if r % 3 == 0:
            x[r, RNG.integers(d)] = RNG.choice([-1.0, 1.0])
        else:
            x[r, RNG.choice(d, 4, replace=False)] = RNG.choice([-0.5, 0.5], 4)
    return x


@pytest.mark.parametrize("kind", ["flat", "fp16"])
@pytest.mark.parametrize("nq", [1, 2, 3, 80])  # the core's scan (1, 2) and faiss with the refetch (3, 80)
def test_ties_go_to_the_lower_index_exactly_as_the_reference(kind, nq):
    pool = dyadic(12, 16)
    db = pool[RNG.integers(0, len(pool), 700)]  # ~60 exact duplicates of each row, scattered
    q = np.concatenate([pool, dyadic(nq, 16)])[:nq]
    index = Index.build(db, kind, check_recall=False)
    for k in (1, 5, 20, 100, 700):
        scores, ids = index.search(q, k)
        rs, ri, _ = brute(db, q)
        np.testing.assert_array_equal(ids, ri[:, :k])
        np.testing.assert_array_equal(scores, rs[:, :k].astype(np.float32))


def test_a_tie_run_across_the_kth_place_keeps_the_lowest_ids():
    e = np.eye(8, dtype=np.float32)
    db = np.concatenate([np.repeat(e[1:2], 10, 0), np.repeat(e[0:1], 50, 0), e[2:], np.repeat(e[0:1], 40, 0)])
    q = np.repeat(e[0:1], 70, 0)  # 70 queries: the faiss path, whose tie run (90) outlasts the 16 extra fetched
    for k in (1, 20, 60, 75):
        for qq in (q, q[:1]):
            scores, ids = Index.build(db).search(qq, k)
            want = np.r_[np.arange(10, 60), np.arange(66, 106)][:k]
            assert (ids == want).all() and (scores == 1).all()


def clustered(n: int = 4000, d: int = 64) -> np.ndarray:
    centres = randn(50, d)
    return unit(centres[RNG.integers(0, 50, n)] + RNG.standard_normal((n, d)) / 8)


@pytest.mark.parametrize("kind,floor", [("fp16", 0.99), ("ivfpq", 0.9), ("hnsw", 0.98)])
def test_approximate_kinds_agree_with_exact_and_report_it(kind, floor, capsys):
    x = clustered()
    index = Index.build(x, kind, nbits=6)
    report = index.build_report
    assert f"{kind} index of 4000 x 64: recall@1 {report['recall@1']:.3f}" in capsys.readouterr().err
    # recompute the report: the documented sample, the index's answers and the brute force's
    rows = np.sort(np.random.default_rng([0, 1]).choice(4000, 1000, replace=False))
    _, got = index.search(x[rows], 10)
    want = brute(x, x[rows])[1][:, :10]
    r1 = np.mean(got[:, 0] == want[:, 0])
    r10 = np.mean([len(set(a) & set(b)) / 10 for a, b in zip(got.tolist(), want.tolist())])
    assert report["recall@1"] >= floor and report["queries"] == 1000
    assert report["recall@1"] == pytest.approx(r1, abs=2e-3) and report["recall@10"] == pytest.approx(r10, abs=2e-3)
    again = index.agreement(x[rows])
    assert again["recall@1"] == report["recall@1"] and again["recall@10"] == report["recall@10"]
    vectors = 4 * 4000 * 64
    assert {"fp16": index.nbytes == vectors // 2, "ivfpq": 0 < index.nbytes < vectors // 2, "hnsw": index.nbytes > vectors}[kind]


def test_ivfpq_sizes_itself_and_refuses_an_m_that_does_not_divide_the_dimension():
    index = Index.build(clustered(), "ivfpq", nbits=6, check_recall=False)
    assert index.params["nlist"] == 32 and index.params["m"] == 8 and index.build_report is None
    with pytest.raises(ValueError, match="m=7 must divide the dimension 64"):
        Index(64, "ivfpq", m=7)
    with pytest.raises(ValueError, match="unknown index kind 'ivf'"):
        Index(64, "ivf")


def test_build_from_a_memory_map_in_small_chunks_equals_the_array(tmp_path):
    db, q = randn(500, 32), randn(70, 32)
    np.save(tmp_path / "ref.npy", db)
    for kind in ("flat", "fp16", "hnsw"):
        want = Index.build(db, kind, check_recall=False).search(q, 10)
        index = Index.build(tmp_path / "ref.npy", kind, chunk_rows=7, check_recall=False)
        assert index.name == "ref.npy" and index.ntotal == 500
        for got, w in zip(index.search(q, 10), want):
            np.testing.assert_array_equal(got, w)
    grown = Index(32)
    for i in range(0, 500, 123):
        grown.add(db[i : i + 123])
    for got, w in zip(grown.search(q, 10), Index.build(db).search(q, 10)):
        np.testing.assert_array_equal(got, w)


@pytest.mark.parametrize("kind", Index.KINDS)
def test_save_and_load_give_the_same_answers(tmp_path, kind):
    x, q = clustered(1500, 32), randn(70, 32)
    np.save(tmp_path / "ref.npy", x)
    index = Index.build(tmp_path / "ref.npy", kind, name="sunset1", nbits=6)
    index.save(tmp_path / "ref.index")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ref.index", "ref.npy"]  # no temporary left behind
    loaded = Index.load(tmp_path / "ref.index")
    assert (loaded.kind, loaded.name, loaded.ntotal, loaded.dim, loaded.params) == (kind, "sunset1", 1500, 32, index.params)
    assert loaded.build_report == index.build_report and loaded.nbytes == index.nbytes
    for got, want in zip(loaded.search(q, 10), index.search(q, 10)):
        np.testing.assert_array_equal(got, want)
    assert loaded.agreement(q) == index.agreement(q)  # the exact rows come from the recorded ref.npy


def test_loading_a_missing_truncated_or_foreign_file_names_it(tmp_path):
    Index.build(randn(300, 16)).save(tmp_path / "good.index")
    data = (tmp_path / "good.index").read_bytes()
    (tmp_path / "cut.index").write_bytes(data[: len(data) // 2])
    (tmp_path / "garbage.index").write_bytes(RNG.bytes(5000))
    (tmp_path / "header.index").write_bytes(data[:40])
    faiss.write_index(faiss.IndexFlatIP(16), str(tmp_path / "bare.faiss"))
    with pytest.raises(FileNotFoundError, match="missing.index"):
        Index.load(tmp_path / "missing.index")
    for name, why in [("cut", "truncated or corrupt"), ("header", "truncated or corrupt"), ("garbage", "not a megaevent index"), ("bare", "not a megaevent index")]:
        path = next(tmp_path.glob(f"{name}.*"))
        with pytest.raises(ValueError, match=f"{path.name}.*{why}|{why}.*{path.name}"):
            Index.load(path)


def bad(row: int, value: float, n: int = 20, d: int = 8) -> np.ndarray:
    x = randn(n, d)
    x[row, 0] = value
    return x


@pytest.mark.parametrize(
    "db,match",
    [
        (bad(12, np.nan), "reference descriptors: row 12 has NaN"),
        (bad(3, np.inf), "reference descriptors: row 3 has inf"),
        (randn(20, 8) * np.r_[np.ones(5), 2, np.ones(14)][:, None].astype(np.float32), "reference descriptors: row 5 has L2 norm 2, not 1"),
        (randn(1, 8)[0], r"reference descriptors: expected a 2-D array .*shape \(8,\)"),
        (np.empty((0, 8), np.float32), r"reference descriptors: empty \(0 rows\)"),
        (np.eye(8, dtype=np.int64), "reference descriptors: dtype int64 refused"),
    ],
)
def test_bad_databases_are_refused_naming_the_set_and_row(db, match):
    with pytest.raises(DescriptorError, match=match):
        search(db, randn(2, 8), 1)
    with pytest.raises(DescriptorError, match=match.replace("reference descriptors", "query descriptors")):
        search(randn(20, 8), db, 1)


def test_bad_rows_are_found_in_files_and_late_chunks_with_their_file_row(tmp_path):
    np.save(tmp_path / "ref.npy", bad(12, np.nan, n=40))
    with pytest.raises(DescriptorError, match=f"reference descriptors {tmp_path / 'ref.npy'}: row 12 has NaN"):
        Index.build(tmp_path / "ref.npy", name="reference", chunk_rows=5)
    with pytest.raises(DescriptorError, match="row 12 has NaN"):
        Index.build(bad(12, np.nan, n=40), "ivfpq", nlist=1, m=2, nbits=2)  # already while sampling the training rows
    with pytest.raises(FileNotFoundError, match="nothere.npy"):
        Index.build(tmp_path / "nothere.npy")


def test_sizes_k_and_dimensions_are_checked_naming_both():
    index = Index.build(randn(10, 64))
    with pytest.raises(DescriptorError, match="query descriptors: dimension 32, but the reference index has dimension 64"):
        index.search(randn(3, 32), 1)
    with pytest.raises(DescriptorError, match=r"query descriptors: empty \(0 rows\)"):
        index.search(np.empty((0, 64), np.float32), 1)
    for k in (0, 11):
        with pytest.raises(ValueError, match=f"k={k} is out of range: the reference index holds 10 rows"):
            index.search(randn(3, 64), k)
        with pytest.raises(ValueError, match=f"k={k} is out of range: the reference set holds 10 rows"):
            search(randn(10, 64), randn(3, 64), k)
    with pytest.raises(DescriptorError, match="dimension 8, but the reference index has dimension 64"):
        index.add(randn(2, 8))


def test_check_descriptors_converts_without_copying_float32():
    x = randn(100, 16)
    assert check_descriptors(x) is x
    for dtype in (np.float16, np.float64):
        y = check_descriptors(x.astype(dtype))
        assert y.dtype == np.float32 and y.flags.c_contiguous and np.allclose(y, x, atol=1e-3)
    assert check_descriptors(x[:, ::-1]).flags.c_contiguous
    with pytest.raises(DescriptorError, match="gallery: dimension 16, expected 8"):
        check_descriptors(x, "gallery", dim=8)
    with pytest.raises(DescriptorError, match="row 0 has L2 norm 1.01"):
        check_descriptors(x * np.float32(1.01))
    assert check_descriptors(x * np.float32(1.01), atol=0.02) is not None


@pytest.mark.skipif(not Path("/proc/self/status").is_file(), reason="needs Linux /proc for the peak RSS")
def test_building_from_a_file_stays_near_the_index_size(tmp_path):
    """Peak RSS over the build, in a fresh process: the index plus a chunk, not the index plus the mapped file."""
    db = tmp_path / "ref.npy"
    out = np.lib.format.open_memmap(db, mode="w+", dtype=np.float32, shape=(16384, 4096))  # 256 MiB
    for i in range(0, len(out), 2048):
        out[i : i + 2048] = randn(2048, 4096)
    out.flush()
    del out
    # VmHWM, not ru_maxrss: a child's ru_maxrss starts from its parent's peak at the fork
    code = (
        "import re, numpy, faiss; from megaevent.retrieval import Index;"
        "r = lambda: int(re.search(r'VmHWM:\\s+(\\d+)', open('/proc/self/status').read()).group(1)) * 1024; a = r();"
        f"i = Index.build({str(db)!r}); print((r() - a) / i.nbytes)"
    )
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(Path(megaevent.__file__).parents[1]), os.environ.get("PYTHONPATH", "")]))
    ratio = float(subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True).stdout)
    assert 0.9 < ratio < 1.2


def test_megaevent_retrieval_runs_without_torch():
    code = (
        "import sys, numpy as np, megaevent.retrieval as r;"
        "r.search(np.eye(4, dtype=np.float32), np.eye(4, dtype=np.float32), 2);"
        "r.Index.build(np.eye(4, dtype=np.float32), 'hnsw', check_recall=False);"
        "assert 'torch' not in sys.modules, 'torch was imported'"
    )
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(Path(megaevent.__file__).parents[1]), os.environ.get("PYTHONPATH", "")]))
    done = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
