"""``megaevent frames --overwrite`` replaces an export only once the new one is complete (issue 26):
a run killed or interrupted while it writes leaves the old export as it was, listed by its
manifest, and a replacement cut short while it moves the new export in is finished by the next
run. The runs are child processes that signal themselves at a chosen write."""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

import megaevent
from megaevent.cli import main
from megaevent.frame_export import LOCK_NAME, STAGING_NAME

PYTHONPATH = str(Path(megaevent.__file__).resolve().parents[1])
SENSOR = ["--sensor-size", "304", "240"]

#: Runs ``megaevent frames ARGS...`` and sends itself SIGNAL at the Nth write of a frame file.
KILL_AT_WRITE = r"""
import os, sys
import megaevent._atomic as png
from megaevent.cli import main

sig, n = int(sys.argv[1]), int(sys.argv[2])
real, calls = png.write_atomic, []
def write_atomic(path, data):
    calls.append(path)
    if len(calls) == n:
        os.kill(os.getpid(), sig)
    real(path, data)
png.write_atomic = write_atomic
sys.exit(main(sys.argv[3:]))
"""

#: Runs ``megaevent frames ARGS...`` and kills itself (SIGKILL) at the Nth move of a staged file into OUT.
KILL_AT_MOVE = r"""
import os, signal, sys
from megaevent.cli import main

n, stage = int(sys.argv[1]), sys.argv[2]
real, moves = os.replace, []
def replace(src, dst):
    if stage in str(src) and stage not in str(dst):
        moves.append(dst)
        if len(moves) == n:
            os.kill(os.getpid(), signal.SIGKILL)
    return real(src, dst)
os.replace = replace
sys.exit(main(sys.argv[3:]))
"""


@pytest.fixture
def ncars(events_dir: Path) -> Path:
    return events_dir / "prophesee_dat/tonic_sample_ncars.dat"  # 9 windows of 10 ms, 4 of 20 ms, 1 of 50 ms


def frames_cmd(src: Path, out: Path, *extra: str) -> list:
    return ["frames", str(src), str(out), *SENSOR, "--no-progress", *extra]


def child(code: str, *args: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": PYTHONPATH}
    return subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True, env=env, timeout=300)


def export_files(out: Path) -> dict:
    """The bytes of every file of ``out`` but the staging folder and a lock file a killed run left."""
    return {p.relative_to(out).as_posix(): p.read_bytes() for p in out.rglob("*")
            if p.is_file() and STAGING_NAME not in p.parts and p.name != LOCK_NAME}


def assert_listed_by_its_manifest(out: Path, window_ms: float, frames: int) -> None:
    """The export in ``out`` is whole: its manifest's sets, each set's frames.csv and frame files agree."""
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["window_ms"] == window_ms
    for name, entry in manifest["sets"].items():
        with open(out / name / "frames.csv", newline="") as f:
            rows = [int(r[0]) for r in list(csv.reader(f))[1:]]
        assert entry["frames"] == len(rows) == frames
        assert sorted(p.name for p in (out / name).glob("*.png")) == [f"{k:06d}.png" for k in rows]


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGKILL], ids=["SIGINT", "SIGKILL"])
def test_an_overwrite_stopped_midway_leaves_the_old_export_listed_by_its_manifest(tmp_path: Path, ncars: Path, sig, capsys):
    out = tmp_path / "o"
    assert main(frames_cmd(ncars, out, "--window-ms", "20")) == 0
    before = export_files(out)
    assert_listed_by_its_manifest(out, 20.0, 4)
    done = child(KILL_AT_WRITE, str(int(sig)), "5", *frames_cmd(ncars, out, "--window-ms", "10", "--overwrite"))
    if sig == signal.SIGINT:
        assert done.returncode == 130 and "megaevent: interrupted" in done.stderr, done.stderr
        assert not (out / STAGING_NAME).exists(), "an interrupted run left its partial export"
    else:
        assert done.returncode == -signal.SIGKILL, done.stderr
        assert len(list((out / STAGING_NAME).rglob("*.png"))) == 4  # the new export, cut short beside the old one
    assert export_files(out) == before
    assert_listed_by_its_manifest(out, 20.0, 4)
    capsys.readouterr()
    assert main(frames_cmd(ncars, out, "--window-ms", "10")) == 2  # still an export: refused without --overwrite
    assert "already holds a frames export (manifest.json" in capsys.readouterr().err
    assert main(frames_cmd(ncars, out, "--window-ms", "10", "--overwrite")) == 0
    assert not (out / STAGING_NAME).exists()
    assert_listed_by_its_manifest(out, 10.0, 9)


def test_a_replacement_cut_short_while_moving_in_is_finished_by_the_next_run(tmp_path: Path, ncars: Path, capsys):
    clean = tmp_path / "clean"
    assert main(frames_cmd(ncars, clean, "--window-ms", "10")) == 0
    out = tmp_path / "o"
    assert main(frames_cmd(ncars, out, "--window-ms", "20")) == 0
    (out / ncars.stem / "notes.txt").write_text("mine")
    done = child(KILL_AT_MOVE, "2", STAGING_NAME, *frames_cmd(ncars, out, "--window-ms", "10", "--overwrite"))
    assert done.returncode == -signal.SIGKILL, done.stderr
    # Half moved: the old manifest is aside, one new frame is in place, the rest is staged.
    assert not (out / "manifest.json").exists() and (out / STAGING_NAME / "manifest.json").is_file()
    capsys.readouterr()
    assert main(frames_cmd(ncars, out, "--window-ms", "10")) == 2  # the finished replacement is an export
    err = capsys.readouterr().err
    assert "note: finished replacing the export" in err and "already holds a frames export" in err, err
    assert not (out / STAGING_NAME).exists()
    assert_listed_by_its_manifest(out, 10.0, 9)
    assert (out / ncars.stem / "notes.txt").read_text() == "mine"
    mine = export_files(out)
    del mine[f"{ncars.stem}/notes.txt"]
    want = export_files(clean)
    assert json.loads(mine.pop("manifest.json"))["sets"] == json.loads(want.pop("manifest.json"))["sets"]
    assert mine == want  # the frames and frames.csv a clean export writes


def test_a_failed_move_into_place_is_finished_by_the_next_run(tmp_path: Path, ncars: Path, monkeypatch, capsys):
    import megaevent.frame_export as fe

    out = tmp_path / "o"
    assert main(frames_cmd(ncars, out, "--window-ms", "20")) == 0
    real, moves = os.replace, []

    def failing(src, dst):  # type: ignore[no-untyped-def]
        if STAGING_NAME in str(src) and STAGING_NAME not in str(dst):
            moves.append(dst)
            if len(moves) == 3:
                raise PermissionError(13, "Permission denied", str(dst))
        return real(src, dst)

    monkeypatch.setattr(fe.os, "replace", failing)
    assert main(frames_cmd(ncars, out, "--overwrite")) == 1
    err = capsys.readouterr().err
    assert f"the new export is complete in {out / STAGING_NAME}, but moving it into place failed" in err, err
    monkeypatch.setattr(fe.os, "replace", real)
    assert main(frames_cmd(ncars, out, "--overwrite", "--window-ms", "10")) == 0  # finishes it, then replaces it
    assert "finished replacing the export" in capsys.readouterr().err
    assert not (out / STAGING_NAME).exists()
    assert_listed_by_its_manifest(out, 10.0, 9)
