"""Writes that fail mid-run (issue 26): each output is whole or absent, the outputs of earlier runs
are untouched, the error names the file, and a rerun with room finishes.

A full disk is played by RLIMIT_FSIZE in the child (writes past the limit fail with EFBIG, the
same path as ENOSPC: a write that returns an error), since tests run as root, where a read-only
chmod does not stop writes, and no tmpfs or loop device can be mounted here."""

from __future__ import annotations

import hashlib
import resource
import signal
import subprocess
import sys
from pathlib import Path
from typing import Dict, Optional

from tests.test_convert import jpeg, manifest, outputs, temps, tree


def _run(*args: str, limit: Optional[int] = None) -> subprocess.CompletedProcess:
    def limited() -> None:
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # EFBIG from write() instead of a kill
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))

    return subprocess.run([sys.executable, "-m", "megaevent", *args], capture_output=True, text=True, timeout=300,
                          preexec_fn=limited if limit is not None else None)


def _digests(root: Path) -> Dict[str, str]:
    return {p.relative_to(root).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(root.rglob("*")) if p.is_file()}


def test_convert_with_no_room_fails_the_images_keeps_earlier_outputs_and_a_rerun_finishes(tmp_path: Path) -> None:
    src = tree(tmp_path / "src", {f"{i:03d}.jpg": jpeg(i, 48, 64) for i in range(6)})
    dst = tmp_path / "out"
    conv = ("convert", str(src), str(dst), "--size", "256", "--workers", "1", "--no-progress")
    assert _run(*conv).returncode == 0
    before = _digests(dst)
    tree(src, {f"new{i}.jpg": jpeg(100 + i, 48, 64) for i in range(4)})
    # Room for the journal's lines, not for a ~9 kB PNG.
    full = _run(*conv, limit=5000)
    assert full.returncode == 1, full.stderr
    assert "0 converted, 6 already done, 4 failed" in full.stderr and f"cannot write {dst}/new0.png: File too large" in full.stderr
    assert not temps(dst) and all(_digests(dst)[k] == v for k, v in before.items() if k != "manifest.jsonl")
    assert [r["status"] for r in manifest(dst / "manifest.jsonl") if r["source"].startswith("new")] == ["failed"] * 4
    # The manifest itself cannot grow: the run stops with exit 2, the manifest as it was.
    kept = (dst / "manifest.jsonl").read_bytes()
    stuck = _run(*conv, limit=len(kept))
    assert stuck.returncode == 2 and "cannot write the manifest: File too large" in stuck.stderr, stuck.stderr
    assert (dst / "manifest.jsonl").read_bytes() == kept and not temps(dst)
    again = _run(*conv)
    assert again.returncode == 0 and "4 converted, 6 already done, 0 failed" in again.stderr, again.stderr
    assert len(outputs(dst)) == 10 and all(r["status"] == "ok" for r in manifest(dst / "manifest.jsonl"))
    assert all(_digests(dst)[k] == v for k, v in before.items() if k != "manifest.jsonl")


def test_frames_with_no_room_names_the_file_leaves_nothing_and_a_rerun_finishes(events_dir: Path, tmp_path: Path) -> None:
    src = events_dir / "prophesee_evt2/expelliarmus_evt2_sample.raw"
    out = tmp_path / "out"
    args = ("frames", str(src), str(out), "--window-ms", "1", "--no-progress")
    full = _run(*args, limit=3000)  # smaller than one 640 x 480 PNG frame
    assert full.returncode == 1
    assert f"error: {out / src.stem / '000000.png'}: cannot write: File too large (rerun to export)" in full.stderr, full.stderr
    assert not out.exists()  # no frame was written, so nothing blocks the rerun
    again = _run(*args)
    assert again.returncode == 0, again.stderr
    assert len(list((out / src.stem).glob("*.png"))) == 50 and (out / "manifest.json").is_file()
