"""A training checkpoint that cannot be written (issue 26): the disk fills during ``latest.pt``'s
save; the run stops with an error naming the checkpoint, the previous ``latest.pt`` is intact and
loads, no temporary file is left, and ``--resume auto`` continues from it to the same weights as
a run that never stopped.

A full disk is played by RLIMIT_FSIZE in the child (see test_disk_full.py): writes past the limit
fail with EFBIG, through the same write() error path as ENOSPC."""

from __future__ import annotations

import hashlib
import resource
import signal
import subprocess
import sys
from pathlib import Path
from typing import Optional

import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("pytorch_metric_learning")

from megaevent.train import checkpoint as ckpt_io  # noqa: E402
from megaevent.train.synthetic import write_places  # noqa: E402

QUICK = ["--set", "data.places_per_batch=4", "--set", "data.image_size=84", "--set", "model.image_size=84",
         "--set", "data.stats_images=16", "--set", "data.workers=0", "--set", "run.tensorboard=false",
         "--set", "run.save_every=2", "--set", "optim.warmup=1"]


def _train(*args: str, limit: Optional[int] = None) -> subprocess.CompletedProcess:
    def limited() -> None:
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # EFBIG from write() instead of a kill
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))

    return subprocess.run([sys.executable, "-m", "megaevent", "train", *args, "--no-progress", "--device", "cpu"],
                          capture_output=True, text=True, timeout=600, preexec_fn=limited if limit is not None else None)


@pytest.fixture(scope="module")
def places(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("places")
    write_places(root, range(8), 5, size=64)
    return root


def _digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_a_checkpoint_save_on_a_full_disk_keeps_the_previous_one_and_resume_continues(places: Path, tmp_path: Path) -> None:
    run = ("--preset", "tiny", "--stream", str(places), "--steps", "4", "--seed", "1", *QUICK)
    full = tmp_path / "full"
    assert _train(str(full), *run).returncode == 0
    out = tmp_path / "run"
    first = _train(str(out), *run, "--stop-at", "2")
    assert first.returncode == 0, first.stderr[-3000:]
    latest = out / ckpt_io.LATEST
    kept, size = _digest(latest), latest.stat().st_size
    assert ckpt_io.load(latest)["step"] == 2

    # Room for the config and the metrics, not for a checkpoint (a few MB).
    stuck = _train(str(out), "--resume", "auto", limit=size // 2)
    assert stuck.returncode == 1, stuck.stderr[-3000:]
    assert "Traceback" not in stuck.stderr
    assert f"megaevent train: error: {latest}: cannot write the checkpoint: File too large" in stuck.stderr, stuck.stderr[-3000:]
    assert _digest(latest) == kept and ckpt_io.load(latest)["step"] == 2
    assert sorted(p.name for p in out.iterdir() if p.name.startswith(".")) == [], "a temporary checkpoint was left"

    again = _train(str(out), "--resume", "auto")
    assert again.returncode == 0 and "resumed" in again.stderr and "at step 2" in again.stderr, again.stderr[-3000:]
    a, b = ckpt_io.load(full / ckpt_io.LATEST), ckpt_io.load(latest)
    assert a["step"] == b["step"] == 4
    for k, v in a["model"].items():
        assert torch.equal(v, b["model"][k]), k


def test_save_that_cannot_write_names_the_checkpoint_and_keeps_the_old_one(tmp_path: Path) -> None:
    path = tmp_path / ckpt_io.LATEST
    ckpt_io.save(path, {"step": 1, "weights": torch.zeros(4)})
    kept = _digest(path)
    code = (f"import resource, signal, torch; from megaevent.train import checkpoint as c\n"
            f"signal.signal(signal.SIGXFSZ, signal.SIG_IGN); resource.setrlimit(resource.RLIMIT_FSIZE, (4096, 4096))\n"
            f"try:\n    c.save({str(path)!r}, {{'step': 2, 'weights': torch.ones(1 << 16)}})\n"
            f"except c.CheckpointError as e:\n    print(e)\n")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert proc.stdout.startswith(f"{path}: cannot write the checkpoint: File too large"), proc.stdout
    assert _digest(path) == kept and ckpt_io.load(path)["step"] == 1
    assert [p.name for p in tmp_path.iterdir()] == [ckpt_io.LATEST]


def _can_mount_tmpfs() -> bool:
    try:
        return subprocess.run(["unshare", "-m", "--propagation", "private", "sh", "-c", "mount -t tmpfs -o size=64k tmpfs /mnt"],
                              capture_output=True, timeout=30).returncode == 0
    except (OSError, subprocess.TimeoutExpired):
        return False


@pytest.mark.skipif(not _can_mount_tmpfs(), reason="no tmpfs can be mounted here (needs root or a user namespace with unshare)")
def test_a_checkpoint_on_a_really_full_tmpfs_is_an_error_naming_it_and_the_old_one_loads(tmp_path: Path) -> None:
    """The same on a real ENOSPC: a 1 MiB tmpfs, mounted in the child's own mount namespace, holds
    a small checkpoint and then has no room for a 4 MB one."""
    disk = tmp_path / "disk"
    disk.mkdir()
    code = (f"import hashlib, torch; from megaevent.train import checkpoint as c\n"
            f"p = {str(disk / ckpt_io.LATEST)!r}\n"
            f"c.save(p, {{'step': 1, 'weights': torch.zeros(16)}}); kept = open(p, 'rb').read()\n"
            f"try:\n    c.save(p, {{'step': 2, 'weights': torch.ones(1 << 20)}})\n"
            f"except c.CheckpointError as e:\n    print(e)\n"
            f"import os; print(open(p, 'rb').read() == kept, c.load(p)['step'], sorted(os.listdir({str(disk)!r})))\n")
    proc = subprocess.run(["unshare", "-m", "--propagation", "private", "sh", "-c", f"mount -t tmpfs -o size=1m tmpfs {disk} && "
                           'exec "$@"', "sh", sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    error, state = proc.stdout.splitlines()
    assert error.startswith(f"{disk / ckpt_io.LATEST}: cannot write the checkpoint: No space left on device"), error
    assert state == "True 1 ['latest.pt']", state
