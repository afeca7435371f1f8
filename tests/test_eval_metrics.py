"""Ground truth and recall of megaevent.eval.metrics against plain brute-force NumPy versions."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import pytest

from megaevent.eval import metrics as M

UTM0 = np.array([500_000.0, 5_000_000.0])  # realistic UTM magnitudes: cancellation in dx matters


def brute_positives(ref, qry, r):
    d = qry[:, None, :] - ref[None, :, :]
    d2 = d[..., 0] * d[..., 0] + d[..., 1] * d[..., 1]
    return [np.flatnonzero(row <= r * r) for row in d2]


def brute_recall(ids, pos, n, convention):
    hits = [bool(set(ids[i, :n].tolist()) & set(np.asarray(p).tolist())) for i, p in enumerate(pos)]
    keep = [i for i, p in enumerate(pos) if len(p)] if convention == "scorable" else list(range(len(pos)))
    return sum(hits[i] for i in keep) / len(keep) if keep else math.nan


def assert_same_positives(got, want):
    assert len(got) == len(want)
    for g, w in zip(got, want):
        assert g.dtype == np.int64
        assert np.all(np.diff(g) > 0)
        np.testing.assert_array_equal(g, w)


def track(rng, n, step=2.0):
    """A wandering vehicle track in UTM metres."""
    heading = np.cumsum(rng.normal(0, 0.05, n))
    xy = np.cumsum(np.stack([np.cos(heading), np.sin(heading)], 1) * step, 0)
    return UTM0 + xy


# ----------------------------------------------------------------------------- positives


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_positives_random_matches_brute_force(seed):
    rng = np.random.default_rng(seed)
    ref = UTM0 + rng.uniform(0, 300, (800, 2))
    qry = UTM0 + rng.uniform(-50, 350, (300, 2))
    for r in (25.0, 7.5, 100.0):
        assert_same_positives(M.positives(ref, qry, r), brute_positives(ref, qry, r))


def test_positives_grid_has_exact_boundary_hits():
    # A 5 m grid puts many references at exactly 25 m: (25, 0), (15, 20), (20, 15), (0, 25), ...
    g = np.arange(0, 100, 5.0)
    ref = UTM0 + np.stack(np.meshgrid(g, g), -1).reshape(-1, 2)
    qry = ref[::7] + 0.0
    got = M.positives(ref, qry, 25.0)
    assert_same_positives(got, brute_positives(ref, qry, 25.0))
    d = ref[got[0]] - qry[0]
    assert np.any(np.isclose(np.hypot(d[:, 0], d[:, 1]), 25.0))


def test_positives_boundary_included_and_just_beyond_excluded():
    q = np.array([[0.0, 0.0]])
    ref = np.array([[25.0, 0.0], [15.0, 20.0], [-7.0, -24.0], [np.nextafter(25.0, 30.0), 0.0], [25.0, 1e-6], [30.0, 0.0]])
    np.testing.assert_array_equal(M.positives(ref, q, 25.0)[0], [0, 1, 2])
    # the same at UTM magnitudes, one ulp of 500,025 beyond the boundary
    utm = ref + UTM0
    utm[3, 0] = np.nextafter(UTM0[0] + 25.0, np.inf)
    assert utm[3, 0] - UTM0[0] > 25.0
    np.testing.assert_array_equal(M.positives(utm, q + UTM0, 25.0)[0], [0, 1, 2])


def test_has_positive_matches_brute_force_at_the_boundary():
    rng = np.random.default_rng(4)
    ref = track(rng, 400)
    qry = np.concatenate([ref[::7] + rng.normal(0, 20, (len(ref[::7]), 2)), UTM0 + [[5000.0, 0.0]],
                          ref[:1] + [[25.0, 0.0]], ref[:1] + [[np.nextafter(25.0, 30.0), 0.0]]])
    want = np.array([len(p) > 0 for p in brute_positives(ref, qry, 25.0)])
    np.testing.assert_array_equal(M.has_positive(ref, qry, 25.0), want)
    assert want[-2] and not want[-3]


def test_positives_empty_results_are_int64():
    pos = M.positives([[0.0, 0.0]], [[1000.0, 0.0], [10.0, 0.0]], 25.0)
    assert pos[0].dtype == np.int64 and pos[0].size == 0
    np.testing.assert_array_equal(pos[1], [0])
    assert pos[1].dtype == np.int64


def test_positives_large_runs_and_matches_brute_force_on_a_subset():
    rng = np.random.default_rng(7)
    ref = track(rng, 100_000, step=1.0)
    qry = ref[rng.integers(0, len(ref), 2000)] + rng.normal(0, 15, (2000, 2))
    got = M.positives(ref, qry)
    assert len(got) == 2000 and sum(p.size for p in got) > 2000
    sub = rng.choice(2000, 40, replace=False)
    assert_same_positives([got[i] for i in sub], brute_positives(ref, qry[sub], 25.0))


# ----------------------------------------------------------------------------- recall


def retrieval_case(seed=3, q=120, n=400, k=20):
    rng = np.random.default_rng(seed)
    ref = UTM0 + rng.uniform(0, 500, (n, 2))
    qry = UTM0 + rng.uniform(-100, 600, (q, 2))  # some far outside: no positive
    near = np.argsort(((qry[:, None] - ref[None]) ** 2).sum(-1), axis=1)[:, : k // 2]
    ids = np.concatenate([near, rng.integers(0, n, (q, k - k // 2))], 1)
    ids = np.take_along_axis(ids, rng.permuted(np.tile(np.arange(k), (q, 1)), axis=1), 1)
    ids[::5, 1] = ids[::5, 0]  # duplicates
    return ref, qry, ids.astype(np.int64)


@pytest.mark.parametrize("convention", M.CONVENTIONS)
def test_recall_at_and_curve_match_a_plain_loop(convention):
    ref, qry, ids = retrieval_case()
    pos = M.positives(ref, qry)
    assert any(p.size == 0 for p in pos) and any(p.size for p in pos)
    got = M.recall_at(ids, pos, ns=(1, 5, 10, 20), convention=convention)
    assert list(got) == [1, 5, 10, 20]
    for n, v in got.items():
        assert v == pytest.approx(brute_recall(ids, pos, n, convention), abs=1e-12)
        assert 0.0 <= v <= 1.0
    curve = M.recall_curve(ids, pos, max_n=20, convention=convention)
    assert curve.shape == (20,)
    np.testing.assert_allclose(curve, [brute_recall(ids, pos, n, convention) for n in range(1, 21)], atol=1e-12)
    assert np.all(np.diff(curve) >= 0)


def test_all_is_at_most_scorable_and_first_hit():
    ref, qry, ids = retrieval_case(seed=4)
    pos = M.positives(ref, qry)
    s = M.recall_at(ids, pos, convention="scorable")
    a = M.recall_at(ids, pos, convention="all")
    assert all(a[n] <= s[n] for n in M.NS) and a[20] < s[20]
    hits = M.first_hit(ids, pos)
    want = [next((j for j in range(ids.shape[1]) if ids[i, j] in set(p.tolist())), ids.shape[1]) for i, p in enumerate(pos)]
    np.testing.assert_array_equal(hits, want)
    assert hits.dtype == np.int64


def test_recall_hand_case_duplicates_and_no_positive():
    ids = np.array([[3, 3, 1], [0, 2, 2], [5, 6, 7], [9, 9, 9]])
    pos = [np.array([1]), np.array([2, 4]), np.array([], np.int64), [9]]
    np.testing.assert_array_equal(M.first_hit(ids, pos), [2, 1, 3, 0])
    assert M.recall_at(ids, pos, ns=(1, 2, 3)) == {1: 1 / 3, 2: 2 / 3, 3: 1.0}
    assert M.recall_at(ids, pos, ns=(1, 2, 3), convention="all") == {1: 0.25, 2: 0.5, 3: 0.75}
    none = [np.array([], np.int64)] * 4
    assert math.isnan(M.recall_at(ids, none, ns=(1,))[1])
    assert M.recall_at(ids, none, ns=(1,), convention="all")[1] == 0.0


def test_recall_refuses_bad_n_convention_and_mismatch():
    ids = np.zeros((3, 5), np.int64)
    pos = [np.array([0])] * 3
    assert M.recall_at(ids, pos, ns=(5,))[5] == 1.0  # n == k is fine
    for bad in ((6,), (0,), (1, 20)):
        with pytest.raises(ValueError, match="ns"):
            M.recall_at(ids, pos, ns=bad)
    with pytest.raises(ValueError, match="max_n"):
        M.recall_curve(ids, pos, max_n=6)
    with pytest.raises(ValueError, match="convention"):
        M.recall_at(ids, pos, convention="paper")
    with pytest.raises(ValueError, match="positives"):
        M.recall_at(ids, pos[:2])
    with pytest.raises(ValueError, match="ids"):
        M.recall_at(ids[0], pos)
    with pytest.raises(ValueError, match="ids"):
        M.recall_at(ids - 1, pos)
    with pytest.raises(ValueError, match="ids"):
        M.recall_at(ids.astype(float), pos)


# ----------------------------------------------------------------------------- distances


@pytest.mark.parametrize("convention", M.CONVENTIONS)
def test_recall_at_distances_matches_brute_force(convention):
    ref, qry, ids = retrieval_case(seed=5)
    ts = (10.0, 25.0, 50.0, 100.0)
    got = M.recall_at_distances(ids, ref, qry, thresholds=ts, ns=(1, 5), convention=convention)
    assert list(got) == list(ts)
    for t in ts:
        pos_t = brute_positives(ref, qry, t)
        for n in (1, 5):
            assert got[t][n] == pytest.approx(brute_recall(ids, pos_t, n, convention), abs=1e-12)
    # at the recall radius it is recall_at
    pos = M.positives(ref, qry, 25.0)
    assert got[25.0] == M.recall_at(ids, pos, ns=(1, 5), convention=convention)


def test_recall_at_distances_boundary():
    # nearest reference exactly at the threshold (scorable, correct) or one ulp beyond (unscorable)
    ref = UTM0 + np.array([[0.0, 0.0]])
    qry = UTM0 + np.array([[25.0, 0.0], [0.0, 0.0], [15.0, 20.0], [30.0, 0.0]])
    qry[1, 0] = np.nextafter(UTM0[0] + 25.0, np.inf)
    ids = np.zeros((4, 1), np.int64)
    for c, want25 in (("scorable", 1.0), ("all", 0.5)):
        got = M.recall_at_distances(ids, ref, qry, thresholds=(25.0, 30.0), convention=c)
        assert got == {25.0: {1: want25}, 30.0: {1: 1.0}}


def test_retrieved_distances_and_quantiles():
    ref, qry, ids = retrieval_case(seed=6)
    d = M.retrieved_distances(ref, qry, ids)
    want = np.array([[math.dist(qry[i], ref[j]) for j in row] for i, row in enumerate(ids)])
    np.testing.assert_allclose(d, want, rtol=1e-9, atol=1e-6)
    qs = (0.25, 0.5, 0.75, 0.9, 0.95)
    got = M.distance_quantiles(d, qs)
    assert list(got) == ["p25", "p50", "p75", "p90", "p95"]
    np.testing.assert_allclose(list(got.values()), np.quantile(d[:, 0], qs))
    assert M.distance_quantiles(d[:, 0], qs) == got
    with pytest.raises(ValueError, match="ids"):
        M.retrieved_distances(ref, qry, ids[:-1])
    with pytest.raises(ValueError, match="ids"):
        M.retrieved_distances(ref, qry, ids + len(ref))


# ----------------------------------------------------------------------------- summary and table


def test_summary_is_json_and_consistent():
    ref, qry, ids = retrieval_case(seed=8, k=10)
    s = M.summary(ids, ref, qry)
    text = json.dumps(s, allow_nan=False)
    assert json.loads(text) == s
    pos = M.positives(ref, qry)
    assert s["queries"] == len(qry) and s["scorable"] + s["unscorable"] == len(qry)
    assert s["scorable"] == sum(p.size > 0 for p in pos) and s["unscorable"] > 0
    for c in M.CONVENTIONS:
        r = M.recall_at(ids, pos, ns=(1, 5, 10), convention=c)
        assert s["recall"][c] == {f"R@{n}": v for n, v in r.items()}  # R@20 left out: k = 10
        np.testing.assert_allclose(s["curve"][c], M.recall_curve(ids, pos, 10, c))  # clipped to k
        rd = M.recall_at_distances(ids, ref, qry, convention=c)
        assert s["recall_at_distance"][c] == {f"{t:g}": {"R@1": v[1]} for t, v in rd.items()}
    top1 = M.retrieved_distances(ref, qry, ids)[:, 0]
    assert s["top1_distance_m"]["p50"] == pytest.approx(np.median(top1))
    assert s["top1_distance_m"]["mean"] == pytest.approx(top1.mean())


def test_summary_nan_becomes_none():
    s = M.summary([[0]], [[0.0, 0.0]], [[1000.0, 0.0]], ns=(1,), max_n=1, thresholds=(25.0,))
    json.dumps(s, allow_nan=False)
    assert s["recall"]["scorable"]["R@1"] is None and s["recall"]["all"]["R@1"] == 0.0
    assert s["recall_at_distance"]["scorable"]["25"]["R@1"] is None


def test_markdown_table():
    ref, qry, ids = retrieval_case(seed=9)
    s = M.summary(ids, ref, qry)
    s10 = M.summary(ids[:, :10], ref, qry)
    text = M.markdown_table({"MegaEvent ViT/B": s, "k = 10 | short": s10})
    lines = text.strip().splitlines()
    assert "scorable = the paper's tables" in lines[0]
    table = [l for l in lines if l.startswith("|")]
    assert len(table) == 4 and table[0].count("|") == 11
    row = [c.strip() for c in table[2].strip("|").split("|")]
    assert row[0] == "MegaEvent ViT/B"
    assert row[1] == f"{100 * s['recall']['scorable']['R@1']:.1f}"
    assert row[8] == f"{100 * s['recall']['all']['R@20']:.1f}"
    assert row[9] == f"{s['scorable']}/{s['queries']}"
    assert "–" in table[3] and "\\|" in table[3]


# ----------------------------------------------------------------------------- bad input


def test_bad_positions_name_the_argument_and_row():
    good = np.zeros((3, 2))
    bad = good.copy()
    bad[2, 1] = np.nan
    with pytest.raises(ValueError, match=r"query_utm: row 2"):
        M.positives(good, bad)
    with pytest.raises(ValueError, match=r"reference_utm: row 2"):
        M.positives(bad, good)
    with pytest.raises(ValueError, match="reference_utm.*shape"):
        M.positives(np.zeros((3, 3)), good)
    with pytest.raises(ValueError, match="query_utm"):
        M.positives(good, np.zeros((0, 2)))
    with pytest.raises(ValueError, match="query_utm"):
        M.summary(np.zeros((3, 1), np.int64), good, np.full((3, 2), np.inf))
    for r in (0.0, -5.0, np.nan, np.inf):
        with pytest.raises(ValueError, match="radius_m"):
            M.positives(good, good, r)
    with pytest.raises(ValueError, match="thresholds"):
        M.recall_at_distances(np.zeros((3, 1), np.int64), good, good, thresholds=(25.0, 0.0))


def test_importing_metrics_and_figures_loads_no_heavy_modules():
    # Measured against the package itself, so only what these two modules pull in counts.
    code = (
        "import sys, megaevent.eval; heavy = ('matplotlib', 'torch', 'faiss', 'scipy');"
        "before = {m for m in heavy if m in sys.modules};"
        "import megaevent.eval.metrics, megaevent.eval.figures;"
        "print(sorted(m for m in heavy if m in sys.modules and m not in before))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"
