"""``megaevent eval`` end to end on generated places, and the descriptor cache it resumes from."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("faiss")
pytest.importorskip("scipy")

from megaevent import i2e  # noqa: E402
from megaevent.cli import main  # noqa: E402
from megaevent.eval.descriptors import checkpoint_sha256, describe, describe_frames  # noqa: E402
from megaevent.eval.sets import FileSet, image_folder, open_set  # noqa: E402
from megaevent.model import MegaEvent, SaladConfig, ViTConfig  # noqa: E402
from megaevent._core import encode_png  # noqa: E402
from megaevent.samples import scene, vpr_name  # noqa: E402

torch.set_num_threads(2)
SPACING_M = 10.0
FAR_M = 5_000.0


def _frame(place: int, shift: int) -> np.ndarray:
    img = scene(place, 64, 80)
    img = np.roll(img, shift, axis=1)
    return i2e.to_frames(img, "accumulate", "saccade", seed=place, first_index=shift)


def make_sets(root: Path, places: int = 24, far: int = 2, zone: str = "10@S") -> tuple:
    ref, query = root / "reference", root / "query"
    ref.mkdir(parents=True)
    query.mkdir(parents=True)
    z, band = zone.split("@")
    for i in range(places):
        (ref / vpr_name(500_000 + i * SPACING_M, 4_000_000.0, int(z), band).replace(".jpg", ".png")).write_bytes(encode_png(_frame(i, 0)))
        if i % 2 == 0:
            (query / vpr_name(500_003 + i * SPACING_M, 4_000_004.0, int(z), band).replace(".jpg", ".png")).write_bytes(encode_png(_frame(i, 3)))
    for j in range(far):  # queries with no reference within 25 m
        (query / vpr_name(500_000 + FAR_M + j, 4_000_000.0, int(z), band).replace(".jpg", ".png")).write_bytes(encode_png(_frame(100 + j, 0)))
    return ref, query


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory) -> Path:
    torch.manual_seed(0)
    net = MegaEvent(ViTConfig(embed_dim=32, depth=2, num_heads=2, init_values=0.5),
                    salad=SaladConfig(num_clusters=8, cluster_dim=16, token_dim=16, hidden_dim=32), descriptor_dim=64, image_size=56)
    return net.save(tmp_path_factory.mktemp("ckpt") / "tiny")


def _positions(names) -> np.ndarray:
    return np.array([[float(n.split("@")[1]), float(n.split("@")[2])] for n in names])


def test_eval_end_to_end(tmp_path, checkpoint, capsys):
    ref, query = make_sets(tmp_path)
    out = tmp_path / "out"
    rc = main(["eval", "--reference", str(ref), "--query", str(query), "--checkpoint", str(checkpoint), str(out),
               "--workers", "1", "--no-progress", "--batch-size", "5"])
    assert rc == 0, capsys.readouterr().err
    for f in ("metrics.json", "predictions.csv", "results.md"):
        assert (out / f).stat().st_size > 0
    report = json.loads((out / "metrics.json").read_text())
    figs = report["pairs"]["reference-vs-query"]["figures"]
    for key in ("recall_curve", "map", "preview_random", "preview_failed"):
        assert (out / figs[key]).stat().st_size > 1000, key
    assert report["checkpoint"]["sha256"] == checkpoint_sha256(checkpoint)
    n_query = len(list(query.iterdir()))
    assert report["queries"] == n_query and report["unscorable"] == 2

    # recompute everything from predictions.csv and the file names alone
    rows = list(csv.DictReader(open(out / "predictions.csv")))
    ref_names = sorted(p.name for p in ref.iterdir())
    q_names = sorted(p.name for p in query.iterdir())
    ref_pos, q_pos = _positions(ref_names), _positions(q_names)
    k = max(int(r["rank"]) for r in rows)
    assert k == 20 and len(rows) == n_query * k
    first = np.full(n_query, k)
    for r in rows:
        qi, ri = int(r["query_index"]), int(r["reference_index"])
        assert r["query"] == q_names[qi] and r["reference"] == ref_names[ri]
        d = np.hypot(*(ref_pos[ri] - q_pos[qi]))
        assert abs(float(r["distance_m"]) - d) < 1e-2
        assert int(r["correct"]) == int(d <= 25.0)
        if d <= 25.0:
            first[qi] = min(first[qi], int(r["rank"]) - 1)
    has_pos = np.array([(np.hypot(*(ref_pos - q).T) <= 25.0).any() for q in q_pos])
    for n in (1, 5, 10, 20):
        assert report["recall"]["all"][f"R@{n}"] == pytest.approx((first < n).mean())
        assert report["recall"]["scorable"][f"R@{n}"] == pytest.approx((first[has_pos] < n).mean())
    # scores are best first and the table is there with both conventions
    for qi in range(n_query):
        s = [float(r["score"]) for r in rows if int(r["query_index"]) == qi]
        assert s == sorted(s, reverse=True)
    table = (out / "results.md").read_text()
    assert "scorable" in table and "all" in table


def test_eval_cli_subprocess(tmp_path, checkpoint):
    """The exact command outside checks call, as a process."""
    ref, query = make_sets(tmp_path, places=8, far=0)
    out = tmp_path / "out"
    proc = subprocess.run([sys.executable, "-m", "megaevent", "eval", "--reference", str(ref), "--query", str(query),
                           "--checkpoint", str(checkpoint), str(out), "--no-progress", "--no-figures"],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    report = json.loads((out / "metrics.json").read_text())
    assert set(report["recall"]) == {"scorable", "all"}
    assert "R@1" in proc.stdout


class _Counting(FileSet):
    """A file set that counts the rows it loads and can raise after some batches."""

    calls: list
    fail_after: int = -1

    def load(self, rows):
        if len(self.calls) == self.fail_after:
            raise KeyboardInterrupt
        self.calls.append(list(rows))
        return super().load(rows)


def _counting(folder: Path, fail_after: int = -1) -> _Counting:
    base = image_folder(folder)
    s = _Counting(base.name, base.source, base.positions, base.labels, base.zone, base.fingerprint, base.options)
    s.files, s.calls, s.fail_after = base.files, [], fail_after
    return s


def test_interrupted_describe_resumes_without_recomputing(tmp_path, checkpoint):
    ref, _ = make_sets(tmp_path, places=12, far=0)
    model = MegaEvent.from_checkpoint(checkpoint).eval()
    sha = checkpoint_sha256(checkpoint)
    expected = describe_frames(model, open_set(ref).load(range(12)))

    cut = _counting(ref, fail_after=2)
    with pytest.raises(KeyboardInterrupt):
        describe(model, cut, checkpoint_sha=sha, cache_dir=tmp_path / "cache", batch_size=4, progress=False)
    again = _counting(ref)
    got = describe(model, again, checkpoint_sha=sha, cache_dir=tmp_path / "cache", batch_size=4, progress=False)
    assert again.calls == [[8, 9, 10, 11]]  # the two finished batches came from the cache
    np.testing.assert_allclose(got, expected, atol=1e-5)
    third = _counting(ref)
    describe(model, third, checkpoint_sha=sha, cache_dir=tmp_path / "cache", batch_size=4, progress=False)
    assert third.calls == []
    # another checkpoint is another cache entry
    other = MegaEvent.from_checkpoint(checkpoint).eval()
    fourth = _counting(ref)
    describe(other, fourth, checkpoint_sha="0" * 64, cache_dir=tmp_path / "cache", batch_size=4, progress=False)
    assert len(fourth.calls) == 3


def _err(capsys) -> str:
    return capsys.readouterr().err


def test_eval_bad_input(tmp_path, checkpoint, capsys):
    ref, query = make_sets(tmp_path, places=6, far=0)
    out = tmp_path / "out"
    base = ["eval", "--checkpoint", str(checkpoint), "--no-progress", "--no-figures"]
    # a stale complete report is removed by a run that then fails
    out.mkdir()
    (out / "metrics.json").write_text("{}")
    (query / "holiday.png").write_bytes(encode_png(_frame(0, 0)))
    assert main(base + ["--reference", str(ref), "--query", str(query), str(out)]) == 1
    err = _err(capsys)
    assert "holiday.png" in err and "@utm_east@utm_north@" in err and "Traceback" not in err
    assert not (out / "metrics.json").exists()
    (query / "holiday.png").unlink()

    assert main(base + ["--reference", str(tmp_path / "nope"), "--query", str(query), str(out)]) == 2
    assert "nope does not exist" in _err(capsys)

    other = tmp_path / "zone33"
    _, q33 = make_sets(other, places=2, far=0, zone="33@T")
    assert main(base + ["--reference", str(ref), "--query", str(q33), str(out)]) == 1
    assert "10S" in (e := _err(capsys)) and "33T" in e

    garbage = tmp_path / "garbage.safetensors"
    garbage.write_bytes(b"not a checkpoint at all")
    assert main(["eval", "--checkpoint", str(garbage), "--reference", str(ref), "--query", str(query), str(out), "--no-progress"]) == 1
    assert "garbage.safetensors" in _err(capsys)

    assert main(base + ["--reference", str(ref), str(out)]) == 2
    assert "--query" in _err(capsys)

    empty = tmp_path / "empty"
    empty.mkdir()
    assert main(base + ["--reference", str(empty), "--query", str(query), str(out)]) == 1
    assert "no images" in _err(capsys)


def test_i2e_option_converts_intensity_images(tmp_path, checkpoint, capsys):
    """--i2e: RGB images become frames through the Rust I2E, seeded so two runs agree."""
    folder = tmp_path / "rgb"
    folder.mkdir()
    for i in range(3):
        (folder / vpr_name(500_000 + i * 100, 4_000_000.0).replace(".jpg", ".png")).write_bytes(encode_png(scene(i, 48, 64)))
    s = open_set(folder, i2e=True)
    frames = s.load([0, 1, 2])
    img = scene(0, 48, 64)
    np.testing.assert_array_equal(frames[0], i2e.to_frames(img, "accumulate", "saccade", seed=0, first_index=0))
    assert not np.array_equal(frames[0], img)
    out = tmp_path / "out"
    rc = main(["eval", "--reference", str(folder), "--query", str(folder), "--i2e", "--checkpoint", str(checkpoint), str(out),
               "--no-progress", "--no-figures"])
    assert rc == 0, _err(capsys)
    report = json.loads((out / "metrics.json").read_text())
    assert report["recall"]["all"]["R@1"] == 1.0  # each image retrieves itself


def _generic_dataset(root: Path) -> None:
    """Two recordings (reference, query) of one 250 m drive, in the generic dataset layout."""
    rng = np.random.default_rng(5)
    rows = ["recording,t,lat,lon,split"]
    for name, split, dlat in (("ref/a.npz", "reference", 0.0), ("qry/b.npz", "query", 4e-5)):
        (root / name).parent.mkdir(parents=True, exist_ok=True)
        n = 20_000
        t = np.sort(rng.integers(0, 1_000_000, n))
        np.savez(root / name, x=rng.integers(0, 64, n), y=rng.integers(0, 48, n), t=t, p=rng.integers(0, 2, n), sensor_size=[64, 48])
        rows += [f"{name},{k * 100_000},{51.5 + dlat + k * 2.25e-4},-0.12,{split}" for k in range(11)]
    (root / "positions.csv").write_text("\n".join(rows) + "\n")


def test_eval_dataset_mode_renders_the_adapters_windows(tmp_path, checkpoint, capsys):
    from megaevent.datasets import open_dataset
    from megaevent.eval.sets import window_set

    data = tmp_path / "data"
    _generic_dataset(data)
    (pair,) = open_dataset(data, "generic").pairs()
    ws = window_set(pair.query)
    want = np.concatenate([b.frames for b, _ in pair.query.iter_frames("accumulate")])
    rows = np.array([5, 0, 18, 3])
    np.testing.assert_array_equal(np.stack(ws.load(rows)), want[rows])

    out = tmp_path / "out"
    assert main(["eval", str(data), "--dataset", "generic", "--checkpoint", str(checkpoint), str(out), "--no-progress"]) == 0, _err(capsys)
    report = json.loads((out / "metrics.json").read_text())
    entry = report["pairs"]["reference-vs-query"]
    assert entry["query"]["frames"] == len(pair.query) and entry["reference"]["frames"] == len(pair.reference)
    n_pred = sum(1 for _ in open(out / "predictions.csv")) - 1
    assert n_pred == len(pair.query) * min(20, len(pair.reference))
    assert main(["eval", str(data), "--dataset", "generic", "--protocol", "pooled", "--checkpoint", str(checkpoint), str(out)]) == 1
    assert "pooled" in _err(capsys)


def test_torchrun_ranks_share_the_descriptors(tmp_path, checkpoint):
    """Two gloo ranks describe disjoint shares into one cache; the report equals one process's."""
    torchrun = Path(sys.executable).with_name("torchrun")
    if not torchrun.exists():
        pytest.skip(f"torchrun not found beside {sys.executable}")
    ref, query = make_sets(tmp_path, places=10, far=1)
    args = ["-m", "megaevent", "eval", "--reference", str(ref), "--query", str(query), "--checkpoint", str(checkpoint),
            "--no-progress", "--no-figures", "--batch-size", "2"]
    one = subprocess.run([sys.executable, *args, str(tmp_path / "one")], capture_output=True, text=True, timeout=300)
    assert one.returncode == 0, one.stderr
    two = subprocess.run([str(torchrun), "--nproc-per-node", "2", "--master-port", "29533", *args, str(tmp_path / "two")],
                         capture_output=True, text=True, timeout=300)
    assert two.returncode == 0, two.stderr
    for rank in (0, 1):  # 10 references in batches of 2: 3 batches to rank 0, 2 to rank 1
        assert f"rank {rank}/2: described {6 if rank == 0 else 4} of 10 frames of reference" in two.stderr
    a = list(csv.DictReader(open(tmp_path / "one" / "predictions.csv")))
    b = list(csv.DictReader(open(tmp_path / "two" / "predictions.csv")))
    assert [r["reference_index"] for r in a] == [r["reference_index"] for r in b]
    np.testing.assert_allclose([float(r["score"]) for r in a], [float(r["score"]) for r in b], atol=1e-5)
    assert json.loads((tmp_path / "two" / "metrics.json").read_text())["world_size"] == 2


def test_thumbnail_baseline_is_the_centred_block_mean(tmp_path, capsys):
    from megaevent.eval.baseline import thumbnail

    rng = np.random.default_rng(1)
    frame = rng.integers(0, 256, (48, 64, 3), dtype=np.uint8)
    plain = frame.astype(np.float64).reshape(16, 3, 16, 4, 3).mean(axis=(1, 3))
    plain = (plain - plain.mean()).ravel()
    np.testing.assert_allclose(thumbnail(frame), plain / np.linalg.norm(plain), atol=1e-6)
    assert np.isclose(np.linalg.norm(thumbnail(np.full((20, 30, 3), 7, np.uint8))), 1.0)

    ref, query = make_sets(tmp_path, places=8, far=0)
    out = tmp_path / "out"
    assert main(["eval", "--reference", str(ref), "--query", str(query), "--baseline", "thumbnail", str(out), "--no-figures"]) == 0
    report = json.loads((out / "metrics.json").read_text())
    assert report["baseline"]["baseline"] == "thumbnail" and "checkpoint" not in report
    assert main(["eval", "--reference", str(ref), "--query", str(query), str(out)]) == 2
    assert "--checkpoint" in _err(capsys)


def _baseline_report(data: Path, dataset: str, out: Path, capsys, *extra: str) -> dict:
    rc = main(["eval", str(data), "--dataset", dataset, "--protocol", "pooled", "--baseline", "thumbnail", str(out),
               "--no-figures", *extra])
    assert rc == 0, _err(capsys)
    return json.loads((out / "metrics.json").read_text())["pairs"]


def test_pooled_protocols_pool_and_split_as_the_authors(tmp_path, capsys):
    pytest.importorskip("rosbags")
    from tests.test_datasets import brisbane_tree, nsavp_tree, nyc_tree

    from megaevent.datasets import open_dataset
    from megaevent.datasets.brisbane import TRAVERSES

    root = tmp_path / "brisbane"
    root.mkdir()
    brisbane_tree(root, names=tuple(TRAVERSES))
    sets = open_dataset(root, "brisbane", traverses=list(TRAVERSES)).window_sets()
    (entry,) = _baseline_report(root, "brisbane", tmp_path / "b", capsys).values()
    every5 = lambda n: len(range(0, n, 5))  # noqa: E731
    assert entry["query"]["frames"] == every5(len(sets["sunset1"]))
    assert entry["reference"]["frames"] == every5(sum(len(sets[t]) for t in TRAVERSES if t != "sunset1"))

    root = tmp_path / "nsavp"
    root.mkdir()
    nsavp_tree(root, seqs=("R0_FA0", "R0_FN0", "R0_FS0", "R0_RA0", "R0_RN0", "R0_RS0"))
    (entry,) = _baseline_report(root, "nsavp", tmp_path / "n", capsys).values()
    assert entry["query"]["name"] == "R0_FA0" and entry["reference"]["frames"] == 5 * entry["query"]["frames"]

    root = tmp_path / "nyc"
    nyc_tree(root, sessions=3)
    places = open_dataset(root, "nyc").window_sets()
    total = len(places["database"]) + len(places["queries"])
    pairs = _baseline_report(root, "nyc", tmp_path / "y", capsys)
    assert len(pairs) == 3
    assert sum(p["query"]["frames"] for p in pairs.values()) == total
    assert all(p["query"]["frames"] + p["reference"]["frames"] == total for p in pairs.values())
