"""Run control: exact resume, export with identical descriptors, ``--steps 0``, a changed architecture
refused, a non-finite loss stopped with the last good checkpoint kept, SIGTERM, validation and best."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

import megaevent

torch = pytest.importorskip("torch")
pytest.importorskip("pytorch_metric_learning")

from megaevent.model import MegaEvent  # noqa: E402
from megaevent.train import CheckpointError, TrainError, build_model, export, load_config, model_from, train  # noqa: E402
from megaevent.train import checkpoint as ckpt_io  # noqa: E402
from megaevent.train.synthetic import place_views, write_places  # noqa: E402

torch.set_num_threads(2)
# the folder holding the megaevent this process imported (the source tree with its built _core, or site-packages)
PACKAGE_ROOT = str(Path(megaevent.__file__).resolve().parents[1])
# Small and quick: 4 places x 4 images a step at 84 px, dropout on so the RNG handling is exercised.
QUICK = ["data.places_per_batch=4", "data.image_size=84", "model.image_size=84", "data.stats_images=24",
         "data.workers=0", "model.salad.dropout=0.3", "optim.warmup=2", "run.save_every=2", "run.tensorboard=false"]


@pytest.fixture(scope="module")
def places(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("places")
    write_places(root, range(8), 5, size=64)
    return root


def _losses(out: Path) -> list:
    rows = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    assert all(set(r) == {"step", "metric", "value"} for r in rows)
    return [(r["step"], r["value"]) for r in rows if r["metric"] == "loss"]


def _frames(n: int = 6) -> list:
    from megaevent import i2e

    return list(i2e.to_frames(np.stack(place_views(500, n, 64, 1)), "accumulate", "saccade", seed=2))


def test_resume_continues_exactly(places: Path, tmp_path: Path) -> None:
    kw = dict(streams=[places], steps=6, seed=3, progress=False, overrides=QUICK + ["run.milestones=[4]"])
    full = train("tiny", tmp_path / "full", **kw)
    part = train("tiny", tmp_path / "part", stop_at=3, **kw)
    assert torch.load(part, weights_only=True)["step"] == 3
    with pytest.raises(TrainError, match="already holds a run"):
        train("tiny", tmp_path / "part", **kw)
    resumed = train(None, tmp_path / "part", resume="auto", progress=False)  # the checkpoint's own config
    a, b = ckpt_io.load(full), ckpt_io.load(resumed)
    assert _losses(tmp_path / "full") == _losses(tmp_path / "part") and len(_losses(tmp_path / "full")) == 6
    assert a["step"] == b["step"] == 6 and a["mean"] == b["mean"]
    for k, v in a["model"].items():
        assert torch.equal(v, b["model"][k]), k
    assert (tmp_path / "full" / "step-000004.pt").is_file() and (tmp_path / "full" / "config.yaml").is_file()
    cfg = load_config(tmp_path / "full" / "config.yaml")
    assert cfg.optim.steps == 6 and cfg.data.mean == tuple(a["mean"])
    # a changed architecture is refused, naming the keys
    with pytest.raises(CheckpointError, match=r"model\.vit\.depth.*model\.vit\.embed_dim|model\.vit\.embed_dim.*depth"):
        train("tiny", tmp_path / "part", resume="auto", progress=False, streams=[places],
              overrides=QUICK + ["model.vit.depth=2", "model.vit.embed_dim=64"])


def test_export_gives_identical_descriptors(places: Path, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    from megaevent.cli import main
    from megaevent.eval import describe_frames

    ckpt = train("tiny", tmp_path / "run", streams=[places], steps=2, seed=0, progress=False, overrides=QUICK)
    assert main(["export", str(ckpt), str(tmp_path / "model")]) == 0
    loaded = MegaEvent.from_checkpoint(tmp_path / "model").eval()
    trained = model_from(ckpt_io.load(ckpt))
    state = ckpt_io.load(ckpt)
    assert loaded.mean == tuple(state["mean"]) and loaded.std == tuple(state["std"]) and loaded.image_size == 84
    frames = _frames()
    d1, d2 = describe_frames(loaded, frames), describe_frames(trained, frames)
    d3 = describe_frames(MegaEvent.from_checkpoint(tmp_path / "run" / "model").eval(), frames)
    assert np.array_equal(d1, d2) and np.array_equal(d1, d3) and d1.shape == (6, 256)
    # --steps 0: the untrained model, exactly as build_model makes it from the seed
    assert main(["train", str(tmp_path / "zero"), "--preset", "tiny", "--stream", str(places), "--steps", "0",
                 "--seed", "5", "--no-progress", *sum((["--set", o] for o in QUICK), [])]) == 0
    assert main(["export", str(tmp_path / "zero"), str(tmp_path / "zero-model")]) == 0
    zero = ckpt_io.load(tmp_path / "zero" / "latest.pt")
    fresh = build_model(load_config(zero["config"]), zero["mean"], zero["std"]).eval()
    assert zero["step"] == 0
    assert np.array_equal(describe_frames(MegaEvent.from_checkpoint(tmp_path / "zero-model").eval(), frames),
                          describe_frames(fresh, frames))
    capsys.readouterr()


def test_nan_loss_stops_and_keeps_the_last_good_checkpoint(places: Path, tmp_path: Path) -> None:
    # a dataset std of 1e-37 makes the normalised batch overflow: the first loss is NaN
    bad = QUICK + ["data.mean=[0.5, 0.5, 0.5]", "data.std=[1e-37, 1e-37, 1e-37]"]
    with pytest.raises(TrainError, match=r"(loss of stream \S+ is nan|gradient norm is (nan|inf)) at step 1"):
        train("tiny", tmp_path / "run", streams=[places], steps=6, seed=0, progress=False, overrides=bad)
    kept = ckpt_io.load(tmp_path / "run" / "latest.pt")
    fresh = build_model(load_config(kept["config"]), kept["mean"], kept["std"])
    assert kept["step"] == 0 and all(torch.equal(v, fresh.state_dict()[k]) for k, v in kept["model"].items())
    assert not (tmp_path / "run" / "model").exists()


def test_sigterm_writes_latest_and_resume_finishes(places: Path, tmp_path: Path) -> None:
    out = tmp_path / "run"
    args = [sys.executable, "-m", "megaevent", "train", str(out), "--preset", "tiny", "--stream", str(places),
            "--steps", "400", "--seed", "1", "--no-progress", *sum((["--set", o] for o in QUICK + ["run.save_every=1000"]), [])]
    env = dict(os.environ, PYTHONPATH=PACKAGE_ROOT + os.pathsep + os.environ.get("PYTHONPATH", ""))
    proc = subprocess.Popen(args, stderr=subprocess.PIPE, text=True, env=env)
    deadline = time.monotonic() + 240
    while time.monotonic() < deadline and proc.poll() is None:
        if (out / "metrics.jsonl").exists() and len(_losses(out)) >= 2:
            break
        time.sleep(0.2)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    latest = ckpt_io.load(out / "latest.pt")
    assert latest["step"] >= 2 and latest["step"] == _losses(out)[-1][0], err
    assert "resume with --resume auto" in err and "Traceback" not in err


def test_validation_picks_best(places: Path, tmp_path: Path) -> None:
    ref, query = tmp_path / "ref", tmp_path / "query"
    write_places(ref, range(600, 610), 1, size=64, layout="utm")
    write_places(query, range(600, 610), 1, size=64, layout="utm", first_view=1)
    ckpt = train("tiny", tmp_path / "run", streams=[places], steps=4, seed=0, progress=False,
                 validate=(ref, query), overrides=QUICK + ["validate.every=2", "validate.pairs.0.i2e=true"])
    state = ckpt_io.load(ckpt)
    steps = [h["step"] for h in state["history"]]
    assert steps == [0, 2, 4]
    best = ckpt_io.load(tmp_path / "run" / "best.pt")
    scores = [h["val/R@1"] for h in state["history"]]
    assert best["step"] == state["best"]["step"] == steps[int(np.argmax(scores))]
    assert all(0.0 <= s <= 1.0 for s in scores)
    rows = [json.loads(line) for line in (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()]
    assert [r["step"] for r in rows if r["metric"] == "val/R@1"] == [0, 2, 4]
