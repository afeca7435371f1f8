"""The ``tiny`` preset learns: trained on a generated geo-tagged place dataset, it localises queries
of places it never saw far better than the same network untrained.

Each place is a street scene; its views differ by a viewpoint shift, a lighting change (gain and
gamma) and clutter. Training reads RGB views through the on-the-fly saccade I2E; the held-out
places' reference and query views are converted with independent I2E seeds, and R@1 counts a
query as localised when its nearest reference is its own place (50 m from any other).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("pytorch_metric_learning")

from megaevent import i2e  # noqa: E402
from megaevent.eval import describe_frames  # noqa: E402
from megaevent.train import build_model, load_config, model_from, train  # noqa: E402
from megaevent.train import checkpoint as ckpt_io  # noqa: E402
from megaevent.train.synthetic import place_views, write_places  # noqa: E402

torch.set_num_threads(2)
TRAIN_PLACES, HELD_OUT, STEPS, MARGIN = 200, 60, 100, 0.15


def _recall_at_1(net, refs: list, queries: list) -> float:
    a, b = describe_frames(net, refs, batch_size=64), describe_frames(net, queries, batch_size=64)
    return float((np.argmax(b @ a.T, axis=1) == np.arange(len(b))).mean())


def test_tiny_learns_to_localise_unseen_places(tmp_path: Path) -> None:
    write_places(tmp_path / "train", range(TRAIN_PLACES), 4, size=128, seed=0)
    refs, queries = [], []
    for p in range(10_000, 10_000 + HELD_OUT):  # places of their own: never in training
        views = np.stack(place_views(p, 2, 128, seed=0))
        refs.append(i2e.to_frames(views[0], "accumulate", "saccade", seed=101, first_index=p))
        queries.append(i2e.to_frames(views[1], "accumulate", "saccade", seed=202, first_index=p))
    ckpt = train("tiny", tmp_path / "run", streams=[tmp_path / "train"], steps=STEPS, seed=0, progress=False,
                 overrides=["run.tensorboard=false"])
    state = ckpt_io.load(ckpt)
    untrained = build_model(load_config(state["config"]), state["mean"], state["std"]).eval()
    before, after = _recall_at_1(untrained, refs, queries), _recall_at_1(model_from(state), refs, queries)
    print(f"\ntiny preset, {HELD_OUT} held-out places, R@1: untrained {before:.3f}, trained {after:.3f} ({STEPS} steps)")
    assert after >= before + MARGIN, (before, after)
