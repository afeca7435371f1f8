"""Two runs into one destination at once (issue 26): the second is refused while the first holds
the destination's lock, the first's outputs and journal come out whole, and a later run works."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import List

import pytest

from megaevent.convert import lock_path
from tests.test_convert import jpeg, manifest, outputs, temps, tree


def _cli(*args: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "megaevent", *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _wait_for_lock(path: Path, proc: subprocess.Popen) -> None:
    """Until ``proc`` holds the lock: its pid is written there only once the flock is taken."""
    deadline = time.monotonic() + 60
    while True:
        try:
            if path.read_text().startswith(f"{proc.pid} "):
                return
        except FileNotFoundError:
            pass
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < deadline, f"{path} never held by {proc.pid}"
        time.sleep(0.005)


@pytest.fixture(scope="module")
def slow_src(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tree(tmp_path_factory.mktemp("slow"), {f"{i // 10}/{i:03d}.jpg": jpeg(i, 48, 64) for i in range(30)})


def _convert(src: Path, dst: Path, *extra: str) -> subprocess.Popen:
    # Large outputs and one worker keep the first run busy long after the second starts.
    return _cli("convert", str(src), str(dst), "--size", "1024", "--workers", "1", "--no-progress", *extra)


def _holder(path: Path, procs: List[subprocess.Popen]) -> subprocess.Popen:
    """Whichever of ``procs`` first holds the lock at ``path``."""
    deadline = time.monotonic() + 60
    while True:
        try:
            pid = int(path.read_text().split(" ", 1)[0])
            return next(p for p in procs if p.pid == pid)
        except (FileNotFoundError, ValueError, StopIteration):
            pass
        assert time.monotonic() < deadline, f"{path} never held by {[p.pid for p in procs]}"
        time.sleep(0.002)


def test_two_converts_started_together_one_runs_the_other_is_refused_naming_its_pid(slow_src: Path, tmp_path: Path) -> None:
    # Whichever takes the lock is stopped while it holds it, so the other surely meets it however
    # the machine schedules the two; a trial where the winner had already finished before the
    # other started (a loaded machine can serialise them) proves nothing and is run again.
    for trial in range(5):
        dst = tmp_path / f"out{trial}"
        procs = [_convert(slow_src, dst), _convert(slow_src, dst)]
        winner = _holder(lock_path(dst), procs)
        winner.send_signal(signal.SIGSTOP)
        finished_first = winner.poll() is not None
        (loser,) = [p for p in procs if p is not winner]
        try:
            _out, lost = loser.communicate(timeout=120)
        finally:
            winner.send_signal(signal.SIGCONT)
        _out, won = winner.communicate(timeout=300)
        assert winner.returncode == 0, won
        if finished_first:
            continue
        assert loser.returncode == 2, lost
        assert f"another megaevent convert is running into this destination (pid {winner.pid} on " in lost, lost
        break
    else:
        pytest.skip("in five trials the first run always finished before the second started")
    # Nothing of the refused run is in the destination: every output once, one record each.
    assert len(outputs(dst)) == 30 and not temps(dst) and not lock_path(dst).exists()
    records = manifest(dst / "manifest.jsonl")
    assert sorted(r["source"] for r in records) == sorted(p.relative_to(slow_src).as_posix() for p in slow_src.rglob("*.jpg"))
    assert all(r["status"] == "ok" for r in records)
    again = _convert(slow_src, dst)
    _out, err = again.communicate(timeout=120)
    assert again.returncode == 0 and "0 converted, 30 already done" in err, err


def test_a_second_convert_of_the_same_shard_is_refused_while_other_shards_run(slow_src: Path, tmp_path: Path) -> None:
    dst = tmp_path / "out"
    first = _convert(slow_src, dst, "--shard", "0/2")
    _wait_for_lock(lock_path(dst, 0, 2), first)
    # Stopped while it holds the lock, so the second run surely meets it however fast the first is.
    first.send_signal(signal.SIGSTOP)
    try:
        t0 = time.monotonic()
        same = _convert(slow_src, dst, "--shard", "0/2")
        _out, err = same.communicate(timeout=60)
        assert same.returncode == 2 and f"(shard 0/2) is running into this destination (pid {first.pid} on " in err, err
        assert time.monotonic() - t0 < 30  # refused at once, not after waiting for the first
        other = _convert(slow_src, dst, "--shard", "1/2")
        assert other.wait(timeout=300) == 0, other.communicate()
    finally:
        first.send_signal(signal.SIGCONT)
    assert first.wait(timeout=300) == 0, first.communicate()
    assert len(outputs(dst)) == 30 and not temps(dst)
    for k in range(2):
        assert len(manifest(dst / f"manifest-{k}-of-2.jsonl")) == 15
        assert not lock_path(dst, k, 2).exists()


def _frames(src: Path, out: Path) -> subprocess.Popen:
    # 1 ms PNG windows: 50 frames in one set.
    return _cli("frames", str(src), str(out), "--window-ms", "1", "--no-progress")


def _listed(out: Path) -> List[str]:
    return [line.split(",")[0] for line in next(out.glob("*/frames.csv")).read_text().splitlines()[1:]]


def test_a_second_frames_run_into_the_same_out_is_refused_and_the_first_export_is_whole(events_dir: Path, tmp_path: Path) -> None:
    src = events_dir / "prophesee_evt2/expelliarmus_evt2_sample.raw"
    out = tmp_path / "out"
    first = _frames(src, out)
    _wait_for_lock(out / ".megaevent-frames.lock", first)
    first.send_signal(signal.SIGSTOP)
    try:
        second = _frames(src, out)
        _out, err = second.communicate(timeout=60)
    finally:
        first.send_signal(signal.SIGCONT)
    assert second.returncode == 2 and f"another megaevent frames run is writing into it (pid {first.pid} on " in err, err
    _out, err = first.communicate(timeout=300)
    assert first.returncode == 0, err
    rows = _listed(out)
    pngs = sorted(p.stem for p in out.glob("*/*.png"))
    assert len(rows) >= 50 and pngs == [f"{int(r):06d}" for r in sorted(rows, key=int)]
    assert json.loads((out / "manifest.json").read_text())["sets"]
    assert sorted(os.listdir(out)) == sorted(["manifest.json", src.stem])  # the lock file is gone
    # A later run sees the finished export (and --overwrite replaces it).
    third = _frames(src, out)
    _out, err = third.communicate(timeout=60)
    assert third.returncode == 2 and "already holds a frames export" in err, err
