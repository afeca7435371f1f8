"""Read-only destinations (issue 26): every command that writes (convert, frames, eval, train,
export, demo, latency --json), pointed at a folder it cannot write, exits with its error status
and one line naming the path, without a traceback; the folder's earlier outputs are untouched and
nothing is written anywhere else.

Tests run as root here, where ``chmod 0o555`` does not stop writes: the folder is made read-only
by a read-only bind mount in a private mount namespace of the child (``unshare -m``), so the
real file system never changes. As another user, ``chmod`` does it. Skipped with the reason when
neither can make a folder unwritable."""

from __future__ import annotations

import hashlib
import os
import shlex
import stat
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Dict, Sequence

import pytest

from tests.test_convert import jpeg, tree

READ_ONLY = "Read-only file system"


def _method() -> str:
    """How a folder is made unwritable for the child: 'chmod', 'mount', or '' (no way)."""
    if os.geteuid() != 0:
        return "chmod"
    with tempfile.TemporaryDirectory() as d:
        try:
            proc = subprocess.run(["unshare", "-m", "--propagation", "private", "sh", "-c",
                                   f"mount --bind {d} {d} && mount -o remount,ro,bind {d} && ! touch {d}/probe"],
                                  capture_output=True, timeout=30)
        except (OSError, subprocess.TimeoutExpired):
            return ""
        return "mount" if proc.returncode == 0 and not os.path.exists(f"{d}/probe") else ""


METHOD = _method()
pytestmark = pytest.mark.skipif(not METHOD, reason="running as root without unshare/mount rights (no user or mount namespace): "
                                                   "nothing here can make a folder unwritable for root")
# What unwritable folders report: EROFS through the mount, EACCES through chmod.
DENIED = READ_ONLY if METHOD == "mount" else "Permission denied"


def run_readonly(read_only: Sequence[Path], *args: str, timeout: int = 600) -> subprocess.CompletedProcess:
    """``python -m megaevent ARGS`` with each folder of ``read_only`` unwritable for it."""
    return run_command_readonly(read_only, [sys.executable, "-m", "megaevent", *args], timeout)


def run_command_readonly(read_only: Sequence[Path], cmd: Sequence[str], timeout: int = 600) -> subprocess.CompletedProcess:
    if METHOD == "chmod":
        modes = {p: p.stat().st_mode for p in read_only}
        for p in read_only:
            p.chmod(0o555)
        try:
            return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)
        finally:
            for p, mode in modes.items():
                p.chmod(stat.S_IMODE(mode))
    mounts = " && ".join(f"mount --bind {shlex.quote(str(p))} {shlex.quote(str(p))} && mount -o remount,ro,bind {shlex.quote(str(p))}"
                         for p in read_only)
    return subprocess.run(["unshare", "-m", "--propagation", "private", "sh", "-c", f'{mounts} && exec "$@"', "sh", *cmd],
                          capture_output=True, text=True, timeout=timeout)


def snapshot(root: Path) -> Dict[str, str]:
    """Every file and folder under ``root`` with its content's digest ('' for a folder)."""
    return {p.relative_to(root).as_posix(): "" if p.is_dir() else hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*"))}


def assert_one_line_naming(proc: subprocess.CompletedProcess, code: int, path: Path) -> None:
    """Exit ``code``; no traceback; exactly one error line, naming ``path`` (or a file in it) and the cause."""
    assert proc.returncode == code, (proc.returncode, proc.stderr[-3000:])
    assert "Traceback" not in proc.stderr, proc.stderr[-3000:]
    errors = [line for line in proc.stderr.splitlines() if "error" in line.lower() or DENIED in line]
    assert len(errors) == 1, proc.stderr[-3000:]
    assert str(path) in errors[0] and DENIED in errors[0], errors[0]


def _cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "megaevent", *args], capture_output=True, text=True, timeout=600)


# --- convert, frames --------------------------------------------------------------------------

def test_convert_into_a_read_only_folder_fails_naming_it_and_keeps_its_outputs(tmp_path: Path) -> None:
    src = tree(tmp_path / "src", {f"{i}.jpg": jpeg(i, 30, 40) for i in range(3)})
    dst = tmp_path / "dst"
    dst.mkdir()
    conv = ("convert", str(src), str(dst), "--size", "32", "--workers", "1", "--no-progress")
    before = snapshot(tmp_path)
    assert_one_line_naming(run_readonly([dst], *conv), 2, dst)
    assert snapshot(tmp_path) == before
    # A destination that holds a finished conversion, and new images to convert.
    assert _cli(*conv).returncode == 0
    tree(src, {"new.jpg": jpeg(9, 30, 40)})
    before = snapshot(tmp_path)
    assert_one_line_naming(run_readonly([dst], *conv), 2, dst)
    assert snapshot(tmp_path) == before
    again = _cli(*conv)
    assert again.returncode == 0 and "1 converted, 3 already done, 0 failed" in again.stderr, again.stderr


def test_frames_into_a_read_only_folder_fails_naming_it_and_writes_nothing(events_dir: Path, tmp_path: Path) -> None:
    rec = events_dir / "prophesee_dat/tonic_sample_ncars.dat"
    out = tmp_path / "out"
    out.mkdir()
    args = ("frames", str(rec), str(out), "--sensor-size", "304", "240", "--window-ms", "10", "--no-progress")
    before = snapshot(tmp_path)
    assert_one_line_naming(run_readonly([out], *args), 2, out)
    # OUT not there yet, in a read-only folder: it cannot be made.
    assert_one_line_naming(run_readonly([out], "frames", str(rec), str(out / "new"), *args[3:]), 2, out / "new")
    assert snapshot(tmp_path) == before
    assert _cli(*args).returncode == 0 and (out / "manifest.json").is_file()


# --- eval, train, export, latency, demo -------------------------------------------------------

@pytest.fixture(scope="module")
def sets(tmp_path_factory: pytest.TempPathFactory):
    pytest.importorskip("faiss")
    pytest.importorskip("scipy")
    from tests.test_eval_cli import make_sets

    return make_sets(tmp_path_factory.mktemp("sets"), places=6, far=0)


def test_eval_into_a_read_only_folder_fails_naming_it(sets, tmp_path: Path) -> None:
    ref, query = sets
    out = tmp_path / "out"
    args = ("eval", "--reference", str(ref), "--query", str(query), "--baseline", "thumbnail", str(out), "--no-figures", "--no-progress")
    assert _cli(*args).returncode == 0
    before = snapshot(tmp_path)
    # Refused before any work: the previous report, which this run would replace, cannot be removed.
    assert_one_line_naming(run_readonly([out], *args), 2, out)
    assert snapshot(tmp_path) == before


@pytest.fixture(scope="module")
def places(tmp_path_factory: pytest.TempPathFactory) -> Path:
    pytest.importorskip("torch")
    pytest.importorskip("pytorch_metric_learning")
    from megaevent.train.synthetic import write_places

    root = tmp_path_factory.mktemp("places")
    write_places(root, range(8), 5, size=64)
    return root


QUICK = ["--set", "data.places_per_batch=4", "--set", "data.image_size=84", "--set", "model.image_size=84",
         "--set", "data.stats_images=16", "--set", "data.workers=0", "--set", "run.tensorboard=false"]


def test_train_into_a_read_only_folder_fails_naming_it_and_keeps_the_checkpoint(places: Path, tmp_path: Path) -> None:
    out = tmp_path / "run"
    out.mkdir()
    args = ("train", str(out), "--preset", "tiny", "--stream", str(places), "--steps", "2", "--seed", "0", "--no-progress",
            "--device", "cpu", *QUICK)
    before = snapshot(tmp_path)
    assert_one_line_naming(run_readonly([out], *args), 2, out)
    assert snapshot(tmp_path) == before
    assert _cli(*args, "--stop-at", "1").returncode == 0 and (out / "latest.pt").is_file()
    before = snapshot(tmp_path)
    resume = ("train", str(out), "--resume", "auto", "--no-progress")
    assert_one_line_naming(run_readonly([out], *resume), 2, out)
    assert snapshot(tmp_path) == before
    done = _cli(*resume)
    assert done.returncode == 0 and "step 2 of 2" in done.stderr, done.stderr[-3000:]


@pytest.fixture(scope="module")
def model(tmp_path_factory: pytest.TempPathFactory) -> Path:
    torch = pytest.importorskip("torch")
    from megaevent.model import MegaEvent, SaladConfig, ViTConfig

    torch.manual_seed(0)
    net = MegaEvent(ViTConfig(embed_dim=32, depth=2, num_heads=2, init_values=0.5),
                    salad=SaladConfig(num_clusters=8, cluster_dim=16, token_dim=16, hidden_dim=32), descriptor_dim=64, image_size=56)
    return net.save(tmp_path_factory.mktemp("model") / "tiny")


def test_export_into_a_read_only_folder_fails_naming_it(places: Path, tmp_path: Path) -> None:
    run = tmp_path / "run"
    assert _cli("train", str(run), "--preset", "tiny", "--stream", str(places), "--steps", "0", "--no-progress", "--device", "cpu",
                *QUICK).returncode == 0
    dst = tmp_path / "model"
    dst.mkdir()
    before = snapshot(tmp_path)
    assert_one_line_naming(run_readonly([dst], "export", str(run), str(dst)), 2, dst)
    assert snapshot(tmp_path) == before


def test_latency_json_into_a_read_only_folder_fails_naming_it(model: Path, tmp_path: Path) -> None:
    pytest.importorskip("faiss")
    ro = tmp_path / "ro"
    ro.mkdir()
    before = snapshot(tmp_path)
    proc = run_readonly([ro], "latency", "--checkpoint", str(model), "--device", "cpu", "--gallery", "64", "--repeats", "1",
                        "--warmup", "0", "--json", str(ro / "latency.json"), "--no-progress")
    assert_one_line_naming(proc, 1, ro / "latency.json")
    assert snapshot(tmp_path) == before


def test_demo_into_a_read_only_folder_fails_naming_it(tmp_path: Path) -> None:
    out = tmp_path / "demo"
    out.mkdir()
    before = snapshot(tmp_path)
    assert_one_line_naming(run_readonly([out], "demo", str(out), "--stream-only", "--seconds", "0.2"), 1, out)
    assert snapshot(tmp_path) == before
    pytest.importorskip("torch")
    pytest.importorskip("faiss")
    pytest.importorskip("pytorch_metric_learning")
    assert_one_line_naming(run_readonly([out], "demo", str(out), "--places", "4", "--train-places", "4", "--steps", "0",
                                        "--no-progress", "--device", "cpu"), 1, out)
    assert snapshot(tmp_path) == before


def test_the_read_only_folder_really_refuses_writes(tmp_path: Path) -> None:
    """The premise: a child cannot create a file in the folder (else every test above proves nothing)."""
    d = tmp_path / "d"
    d.mkdir()
    proc = run_command_readonly([d], [sys.executable, "-c", f"open({str(d / 'x')!r}, 'w')"])
    assert proc.returncode != 0 and DENIED in proc.stderr and not (d / "x").exists()
