"""``megaevent demo``: the whole pipeline on a small route, reproducible from its seed; and the
stream-only demo's argument checks and bounded, chunked rendering."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from megaevent.cli import main


def _demo(out: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "megaevent", "demo", str(out), "--places", "20", "--train-places", "16",
                           "--steps", "6", "--no-progress", "--device", "cpu"], capture_output=True, text=True, timeout=900)


def test_demo_runs_every_stage_and_a_rerun_prints_the_same_table(tmp_path):
    pytest.importorskip("torch")
    pytest.importorskip("faiss")
    pytest.importorskip("pytorch_metric_learning")
    out = tmp_path / "demo"
    first = _demo(out)
    assert first.returncode == 0, first.stderr
    for method in ("untrained", "trained", "thumbnail"):
        assert f"| {method} |" in first.stdout
        report = json.loads((out / "eval" / method / "metrics.json").read_text())
        assert report["queries"] == 22 and report["unscorable"] == 2  # 20 places + 2 off the mapped route
    assert (out / "recall.png").stat().st_size > 1000
    state = json.loads((out / "demo.json").read_text())
    assert state["peak_rss_mb"] > 0 and set(state["recall"]) == {"untrained", "trained", "thumbnail"}
    assert len(list((out / "events" / "train").rglob("*.npz"))) == 16 * 4  # training views became event streams
    assert len(list((out / "frames" / "query").glob("*.png"))) == 22
    table = (out / "results.md").read_text()

    (out / "keep.txt").write_text("mine")
    second = _demo(out)  # a rerun replaces the demo's own folders, leaves other files, and prints the same table
    assert second.returncode == 0, second.stderr
    assert "replacing the previous demo" in second.stderr
    assert (out / "results.md").read_text() == table
    assert (out / "keep.txt").read_text() == "mine"


@pytest.mark.parametrize("argv, message", [
    (["--stream-only", "--window-ms", "0"], "--window-ms: must be a positive number"),
    (["--stream-only", "--seconds", "0"], "--seconds: must be a positive number"),
    (["--stream-only", "--seconds", "-1"], "--seconds: must be a positive number"),
    (["--stream-only", "--seconds", "0.01"], "longer than the stream"),
    (["--places", "0"], "--places: must be a positive whole number"),
    (["--steps", "-3"], "--steps: must be a whole number >= 0"),
    (["--seconds", "0.1"], "--seconds go with --stream-only"),
])
def test_demo_refuses_bad_arguments_without_a_traceback(tmp_path, capsys, argv, message):
    try:
        code = main(["demo", str(tmp_path / "d"), *argv])
    except SystemExit as exc:  # argparse's own refusal
        code = exc.code
    err = capsys.readouterr().err
    assert code == 2 and message in err and "Traceback" not in err
    assert not (tmp_path / "d").exists()


def test_stream_only_renders_whole_windows_chunk_by_chunk(tmp_path):
    from megaevent import _core

    out = tmp_path / "s"
    assert main(["demo", str(out), "--stream-only", "--seconds", "2.5", "--window-ms", "100"]) == 0
    files = sorted(out.glob("*.png"))
    assert [f.name for f in files] == [f"{k:06d}.png" for k in range(25)]
    frames = [_core.decode_image(f.read_bytes()) for f in files[:3]]
    assert all(f.shape == (260, 346, 3) for f in frames)
    assert not np.array_equal(frames[0], frames[1])  # the bar moves
