"""Data parallel: ``torchrun --nproc-per-node 2`` (gloo on CPU) makes the same updates as one process
on the same global batch: every rank draws its share of the global P x K batch, the loss is taken
over the gathered descriptors, and DDP's average gives the one-process gradient."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
from pathlib import Path

import pytest

import megaevent

torch = pytest.importorskip("torch")
pytest.importorskip("pytorch_metric_learning")
if not torch.distributed.is_available() or not torch.distributed.is_gloo_available():
    pytest.skip("torch.distributed with gloo is not available", allow_module_level=True)

from megaevent.train import checkpoint as ckpt_io  # noqa: E402
from megaevent.train import build_model, load_config, train  # noqa: E402
from megaevent.train.synthetic import write_places  # noqa: E402

# the folder holding the megaevent this process imported (the source tree with its built _core, or site-packages)
PACKAGE_ROOT = str(Path(megaevent.__file__).resolve().parents[1])
OVERRIDES = ["data.places_per_batch=4", "data.image_size=84", "model.image_size=84", "data.stats_images=24",
             "data.workers=0", "model.salad.dropout=0.0", "optim.warmup=1", "run.tensorboard=false"]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _metric(out: Path, name: str) -> list:
    rows = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    return [r["value"] for r in rows if r["metric"] == name]


def test_two_rank_gloo_equals_one_process(tmp_path: Path) -> None:
    places = tmp_path / "places"
    write_places(places, range(8), 4, size=64)
    one = train("tiny", tmp_path / "one", streams=[places], steps=3, seed=7, device="cpu", progress=False,
                overrides=OVERRIDES)
    env = dict(os.environ, PYTHONPATH=PACKAGE_ROOT + os.pathsep + os.environ.get("PYTHONPATH", ""),
               OMP_NUM_THREADS="1")
    cmd = [sys.executable, "-m", "torch.distributed.run", "--nnodes", "1", "--nproc-per-node", "2",
           "--master-addr", "127.0.0.1", "--master-port", str(_free_port()), "-m", "megaevent", "train",
           str(tmp_path / "two"), "--preset", "tiny", "--stream", str(places), "--steps", "3", "--seed", "7",
           "--device", "cpu", "--no-progress", *sum((["--set", o] for o in OVERRIDES), [])]
    res = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=480)
    assert res.returncode == 0, res.stderr[-3000:]
    a, b = ckpt_io.load(one), ckpt_io.load(tmp_path / "two" / "latest.pt")
    assert a["world_size"] == 1 and b["world_size"] == 2 and a["step"] == b["step"] == 3
    assert _metric(tmp_path / "one", "loss") == pytest.approx(_metric(tmp_path / "two", "loss"), rel=1e-5)
    assert _metric(tmp_path / "one", "grad_norm") == pytest.approx(_metric(tmp_path / "two", "grad_norm"), rel=1e-4)
    # Adam divides by sqrt(v) + eps, so a parameter whose gradient is ~0 turns float rounding of the
    # two reductions into visible update differences: bound those by a small share of one update.
    diff = torch.cat([(a["model"][k] - b["model"][k]).abs().flatten() for k in a["model"]])
    init = build_model(load_config(a["config"]), a["mean"], a["std"]).state_dict()
    moved = torch.cat([(a["model"][k] - init[k]).abs().flatten() for k in a["model"]])
    lr = load_config(a["config"]).optim.lr
    assert float(moved.max()) > lr  # it trained
    assert float(diff.max()) < 0.2 * lr and float((diff > 1e-6).float().mean()) < 1e-3, float(diff.max())
