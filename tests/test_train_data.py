"""Training data: generic streams (folders, CSV, @utm@ cells), input detection, P x K sampling
from one seed, replacement of unreadable images, and augmentation seeded per sample."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("pytorch_metric_learning")

from megaevent import _core, i2e  # noqa: E402
from megaevent.noise import inject_noise  # noqa: E402
from megaevent.train import (  # noqa: E402
    Augment,
    LoadError,
    PKSampler,
    StepBatches,
    StreamConfig,
    StreamError,
    crop_box,
    dataset_stats,
    load_draw,
    open_stream,
    preset,
)
from megaevent.train.batches import loader  # noqa: E402
from megaevent.train.config import PLACE_OFFSET  # noqa: E402
from megaevent.train.synthetic import write_places  # noqa: E402

torch.set_num_threads(2)


@pytest.fixture(scope="module")
def rgb_places(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("rgb")
    write_places(root, range(10), 5, size=64)
    return root


def _stream(path: Path, **kw) -> "object":
    return open_stream(StreamConfig(path=str(path), frame_size=kw.pop("frame_size", 56), **kw), 0, min_images=4)


def test_folder_stream_of_rgb_goes_through_i2e(rgb_places: Path) -> None:
    s = _stream(rgb_places)
    assert s.input == "rgb" and len(s) == 10 and s.place_names[0] == "place00000"
    assert all(len(p) == 5 for p in s.places)
    frame = s.load(0, sample=7, seed=3)
    img = _core.resize_image(_core.decode_image((rgb_places / s.files[0]).read_bytes()), 56, 56, "bicubic")
    assert np.array_equal(frame, i2e.to_frames(img, "accumulate", "saccade", seed=3, first_index=7))
    assert not np.array_equal(frame, s.load(0, sample=8, seed=3))  # each draw its own saccade


def test_frames_npz_csv_and_utm_layouts(rgb_places: Path, tmp_path: Path) -> None:
    frames_dir, npz_dir = tmp_path / "frames", tmp_path / "npz"
    rgb = _stream(rgb_places)
    rows = ["image,place"]
    for place, files in zip(rgb.place_names, rgb.places):
        for f in files:
            rel = rgb.files[int(f)]
            frame = rgb.load(int(f), int(f), 0)
            out = frames_dir / rel
            out.parent.mkdir(parents=True, exist_ok=True)
            out.write_bytes(_core.encode_png(frame, "fast"))
            ev = i2e.to_events(_core.decode_image((rgb_places / rel).read_bytes()), "saccade", seed=1)
            npz = npz_dir / Path(rel).with_suffix(".npz")
            npz.parent.mkdir(parents=True, exist_ok=True)
            np.savez(npz, x=ev["x"], y=ev["y"], t=ev["t"], p=ev["p"], resolution=np.array([64, 64]))
            rows.append(f"{rgb_places.name}/{rel},{place}-csv")
    s = _stream(frames_dir)
    assert s.input == "frames" and len(s) == 10
    assert np.array_equal(s.load(0, 0, 0), _core.decode_image((frames_dir / s.files[0]).read_bytes()))
    e = _stream(npz_dir)
    assert e.input == "events" and e.load(0, 0, 0).shape == (64, 64, 3)
    (rgb_places.parent / "places.csv").write_text("\n".join(rows) + "\n")
    c = _stream(rgb_places.parent / "places.csv")
    assert len(c) == 10 and c.place_names[0].endswith("-csv") and c.input == "rgb"
    utm = tmp_path / "utm"
    write_places(utm, range(6), 4, size=64, layout="utm")
    u = _stream(utm)  # 50 m apart, jittered by 4 m, 20 m cells: one place a cell (or two when jitter crosses)
    assert 6 <= len(u) + u.skipped["places with < 4 images"] * 1 and u.input == "rgb"
    assert sum(len(p) for p in u.places) + 4 * u.skipped["places with < 4 images"] >= 4 * len(u)


def test_too_few_places_is_an_error_naming_the_stream(rgb_places: Path) -> None:
    s = _stream(rgb_places)
    with pytest.raises(StreamError, match=r"needs at least P = 12 .*rgb"):
        PKSampler(s, 0, 12, 4, seed=0)
    (rgb_places.parent / "empty").mkdir(exist_ok=True)
    with pytest.raises(StreamError, match="no images"):
        _stream(rgb_places.parent / "empty")


def test_sampler_is_a_function_of_seed_and_step_and_splits_over_ranks(rgb_places: Path) -> None:
    s = _stream(rgb_places)
    a, b = PKSampler(s, 2, 4, 4, seed=5), PKSampler(s, 2, 4, 4, seed=5)
    for step in (0, 1, 7, 100):
        d = a.draw(step)
        assert np.array_equal(d.files, b.draw(step).files) and len(set(d.places.tolist())) == 4
        assert all(int(f) in set(s.places[int(p)].tolist()) for p, row in zip(d.places, d.files) for f in row)
        halves = [a.draw(step, r, 2) for r in range(2)]
        assert np.array_equal(np.concatenate([h.files for h in halves]), d.files)
        assert halves[1].first_sample == d.first_sample + 2 * 4
    epoch = np.concatenate([a.draw(k).places for k in range(2)])  # 10 places, 4 a step: 2 steps an epoch
    assert len(set(epoch.tolist())) == 8
    assert not np.array_equal(a.draw(0).files, PKSampler(s, 2, 4, 4, seed=6).draw(0).files)
    items = load_draw(s, a, 3, 0, 1, seed=0, max_tries=4)
    assert np.array_equal(items["labels"], 2 * PLACE_OFFSET + np.repeat(a.draw(3).places, 4))


def test_unreadable_images_are_replaced_and_counted(rgb_places: Path, tmp_path: Path) -> None:
    root = tmp_path / "broken"
    write_places(root, range(4), 5, size=64)
    (root / "place00001" / "view00.png").write_bytes(b"not an image")
    (root / "place00001" / "view01.png").write_bytes(b"")
    s = _stream(root)
    sampler = PKSampler(s, 0, 4, 4, seed=0)
    bad = {s.files.index("place00001/view00.png"), s.files.index("place00001/view01.png")}
    replaced = 0
    for step in range(6):
        d = load_draw(s, sampler, step, 0, 1, seed=0, max_tries=4)
        replaced += len(d["replaced"])
        assert len(d["frames"]) == 16 and all(f.shape == (56, 56, 3) for f in d["frames"])
    assert replaced >= 2 and all("place00001" in r for r in d["replaced"])
    for f in (root / "place00002").iterdir():
        f.write_bytes(b"")
    with pytest.raises(LoadError, match="place00002"):
        for step in range(6):
            load_draw(s, sampler, step, 0, 1, seed=0, max_tries=4)
    assert bad


def test_crop_box_follows_torchvision() -> None:
    rng = np.random.default_rng(0)
    boxes = np.array([crop_box(rng, 100, 120, (0.5, 1.0), (3 / 4, 4 / 3)) for _ in range(2000)])
    top, left, h, w = boxes.T
    area = h * w / (100 * 120)
    assert (top >= 0).all() and (left >= 0).all() and (top + h <= 100).all() and (left + w <= 120).all()
    assert area.min() >= 0.49 and area.max() <= 1.0 and 0.65 < area.mean() < 0.72  # rejections favour small crops
    try:
        from torchvision.transforms import RandomResizedCrop
    except ImportError:
        pass
    else:
        torch.manual_seed(0)
        theirs = np.array([RandomResizedCrop.get_params(torch.zeros(1, 100, 120), [0.5, 1.0], [3 / 4, 4 / 3])
                           for _ in range(2000)])
        assert abs((theirs[:, 2] * theirs[:, 3]).mean() / 12000 - area.mean()) < 0.015
    assert ((w / h) > 0.74).all() and ((w / h) < 1.35).all()
    assert crop_box(np.random.default_rng(1), 10, 200, (0.99, 1.0), (1.0, 1.0)) == (0, 95, 10, 10)  # centre fallback


def test_augmentation_is_seeded_per_sample(rgb_places: Path) -> None:
    s = _stream(rgb_places)
    frames = [s.load(i, i, 0) for i in range(8)]
    aug = Augment(preset("vits14").augment, 42, (0.9, 0.9, 0.9), (0.2, 0.2, 0.2), seed=11)
    whole = aug(frames, 100)
    parts = torch.cat([aug(frames[:3], 100), aug(frames[3:], 103)])
    assert torch.equal(whole, parts) and whole.shape == (8, 3, 42, 42)
    assert not torch.equal(whole[0], aug(frames[:1], 101)[0])
    # the noise is megaevent.noise's, swap and crop follow; swap_p=1 with a full crop is exactly the channel flip
    cfg = preset("tiny").augment
    cfg.swap_p, cfg.crop_scale, cfg.crop_ratio = 1.0, (1.0, 1.0), (1.0, 1.0)
    one = Augment(cfg, 56, (0.0, 0.0, 0.0), (1.0, 1.0, 1.0), seed=4)(frames[:1], 9)[0]
    expect = torch.from_numpy(inject_noise(frames[0], cfg.noise, 4, first_index=9)[..., ::-1].copy()).permute(2, 0, 1)
    assert torch.equal(one, expect)


def test_worker_count_changes_nothing(rgb_places: Path) -> None:
    s = _stream(rgb_places)
    samplers = [PKSampler(s, 0, 4, 4, seed=1)]
    aug = Augment(preset("vits14").augment, 42, (0.9, 0.9, 0.9), (0.2, 0.2, 0.2), seed=2)
    runs = []
    for workers in (0, 2):
        data = StepBatches([s], samplers, aug, 3, 6, 0, 1, seed=3, max_tries=4)
        runs.append([(b.step, b.images, b.labels) for b in loader(data, workers)])
    assert [r[0] for r in runs[0]] == [3, 4, 5]
    for (sa, ia, la), (sb, ib, lb) in zip(*runs):
        assert sa == sb and torch.equal(ia, ib) and torch.equal(la, lb)


def test_dataset_statistics_are_computed_once_and_cached(rgb_places: Path, tmp_path: Path) -> None:
    s = _stream(rgb_places)
    cache = tmp_path / "stats.json"
    mean, std = dataset_stats([s], 20, 42, seed=0, cache=cache)
    stack = np.stack([s.load(int(f), int(f), 0) for f in np.linspace(0, len(s.files) - 1, 20).round().astype(int)])
    assert np.allclose(mean, (stack / 255.0).mean(axis=(0, 1, 2)), atol=0.02)
    assert json.loads(cache.read_text())["images"] == 20
    data = json.loads(cache.read_text())
    data["mean"] = [0.1, 0.2, 0.3]
    cache.write_text(json.dumps(data))
    assert dataset_stats([s], 20, 42, seed=0, cache=cache)[0] == (0.1, 0.2, 0.3)  # read back, not recomputed
    assert dataset_stats([s], 20, 42, seed=1, cache=cache)[0] != (0.1, 0.2, 0.3)  # another key
