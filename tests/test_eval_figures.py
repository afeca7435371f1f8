"""The evaluation figures of megaevent.eval.figures: PNGs that open, with the expected content."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("matplotlib")
from matplotlib.image import imread  # noqa: E402
from scipy import ndimage  # noqa: E402

from megaevent.eval import figures as F  # noqa: E402


def read_png(path):
    assert path.is_file() and path.stat().st_size > 0
    img = imread(str(path))
    assert img.ndim == 3 and img.shape[2] in (3, 4)
    return img[..., :3]


def only(path):
    """No temporary file is left beside the output."""
    assert sorted(p.name for p in path.parent.iterdir()) == [path.name]


def test_recall_curve_figure(tmp_path):
    out = tmp_path / "curve.png"
    curves = {"ViT/B": np.linspace(0.5, 0.9, 20), "ViT/S": np.linspace(0.4, 0.8, 20)}
    got = F.recall_curve_figure(curves, out, title="Brisbane", convention="all")
    assert got == out
    img = read_png(out)
    assert 500 <= img.shape[1] <= 800 and 300 <= img.shape[0] <= 600
    only(out)
    # atomic overwrite of an existing figure
    F.recall_curve_figure({"one": [0.1, 0.2, 0.3]}, out)
    read_png(out)
    only(out)
    with pytest.raises(ValueError, match="convention"):
        F.recall_curve_figure(curves, tmp_path / "x.png", convention="paper")
    with pytest.raises(ValueError, match="curves"):
        F.recall_curve_figure({}, tmp_path / "x.png")


def test_error_map_colours(tmp_path):
    rng = np.random.default_rng(0)
    ref = np.array([500_000.0, 5_000_000.0]) + np.cumsum(rng.normal(0, 2, (3000, 2)), 0)
    qry = ref[::10] + rng.normal(0, 3, (300, 2))
    correct = np.arange(300) < 200
    out = F.error_map(qry, correct, tmp_path / "sub" / "map.png", reference_utm=ref, title="errors")
    img = read_png(out)
    assert 600 <= img.shape[1] <= 800 and 500 <= img.shape[0] <= 700
    green = (img[..., 1] > 0.5) & (img[..., 0] < 0.25) & (img[..., 2] < 0.25)
    red = (img[..., 0] > 0.6) & (img[..., 1] < 0.25) & (img[..., 2] < 0.25)
    assert green.sum() > 50 and red.sum() > 50
    only(out)
    F.error_map(qry, correct, tmp_path / "noref.png")  # references are optional
    with pytest.raises(ValueError, match="correct"):
        F.error_map(qry, correct[:-1], tmp_path / "bad.png")
    with pytest.raises(ValueError, match="query_utm"):
        F.error_map(np.full((3, 2), np.nan), [True] * 3, tmp_path / "bad.png")


def test_preview_grid_frames(tmp_path):
    grey = lambda h, w: np.full((h, w, 3), 128, np.uint8)  # noqa: E731
    queries = [grey(260, 346), grey(720, 1280)]
    matches = [[grey(260, 346), grey(100, 80)], [grey(480, 640), np.full((50, 60), 128, np.uint8)]]
    correct = np.array([[True, False], [False, True]])
    titles = [["3.1 m", "80.0 m"], ["41.5 m", "12.3 m"]]
    out = F.preview_grid(queries, matches, correct, tmp_path / "grid.png", titles=titles, query_labels=["q0", "q1"])
    img = read_png(out)
    h, w = img.shape[:2]
    assert 600 <= w <= 720 and 400 <= h <= 480
    only(out)
    r, g, b = img[..., 0], img[..., 1], img[..., 2]
    green = (g > 0.5) & (r < 0.2) & (b < 0.2)
    red = (r > 0.6) & (g < 0.2) & (b < 0.2)
    cells = []
    for colour, mask in (("green", green), ("red", red)):
        labels, _ = ndimage.label(mask, structure=np.ones((3, 3)))
        for box in ndimage.find_objects(labels):
            assert box[0].stop - box[0].start > 40 and box[1].stop - box[1].start > 40  # a frame, not a stray pixel
            cy, cx = (box[0].start + box[0].stop) // 2, (box[1].start + box[1].stop) // 2
            cells.append(((int(cy // (h / 2)), int(cx // (w / 3))), colour))
            # the middle of the left edge is frame-coloured, the middle of the box is the image itself
            edge = img[cy, box[1].start + 1]
            assert (edge[1] > 2 * max(edge[0], edge[2])) if colour == "green" else (edge[0] > 2 * max(edge[1], edge[2]))
            np.testing.assert_allclose(img[cy, cx], 128 / 255, atol=0.02)
    # the query column has no coloured frame; each match is framed by its own correctness
    assert sorted(cells) == sorted(((i, j + 1), "green" if correct[i, j] else "red") for i in range(2) for j in range(2))


def test_preview_grid_refuses_bad_input(tmp_path):
    img = np.zeros((10, 10, 3), np.uint8)
    with pytest.raises(ValueError, match="correct"):
        F.preview_grid([img], [[img, img]], np.ones((1, 3), bool), tmp_path / "x.png")
    with pytest.raises(ValueError, match="matches"):
        F.preview_grid([img], [[img], [img]], np.ones((1, 1), bool), tmp_path / "x.png")
    with pytest.raises(ValueError, match=r"matches\[0\]\[0\]"):
        F.preview_grid([img], [[img.astype(np.float32)]], np.ones((1, 1), bool), tmp_path / "x.png")
    with pytest.raises(ValueError, match="titles"):
        F.preview_grid([img], [[img]], np.ones((1, 1), bool), tmp_path / "x.png", titles=[["a", "b"]])
    assert not list(tmp_path.iterdir())
