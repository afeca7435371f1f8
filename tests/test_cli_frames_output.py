"""``megaevent frames``: bad options and unusable OUT paths are refused cleanly, files get the
umask's mode, and a rerun into an OUT that holds an export is refused unless ``--overwrite``,
which replaces that export (and only it)."""

from __future__ import annotations

import csv
import json
import os
import stat
from pathlib import Path

import pytest

from megaevent.cli import main

SENSOR = ["--sensor-size", "304", "240"]


@pytest.fixture
def ncars(events_dir: Path) -> Path:
    return events_dir / "prophesee_dat/tonic_sample_ncars.dat"  # 9 windows of 10 ms, 1 of 50 ms


def frames_cmd(src: Path, out: Path, *extra: str) -> list:
    return ["frames", str(src), str(out), *SENSOR, "--no-progress", *extra]


def csv_frames(path: Path) -> list:
    with open(path, newline="") as f:
        return [int(r[0]) for r in list(csv.reader(f))[1:]]


def refused(argv: list, capsys) -> str:
    with pytest.raises(SystemExit) as info:
        main(argv)
    assert info.value.code == 2
    return capsys.readouterr().err


# --- 11, 12: option values ------------------------------------------------------------------

@pytest.mark.parametrize("option, value", [("--batch-size", "0"), ("--batch-size", "-1"), ("--limit", "0"), ("--limit", "-1")])
def test_non_positive_batch_size_or_limit_is_an_argparse_error(tmp_path: Path, ncars: Path, capsys, option: str, value: str):
    err = refused(frames_cmd(ncars, tmp_path / "o", option, value), capsys)
    assert f"argument {option}: must be a positive whole number (>= 1), got {value}" in err
    assert not (tmp_path / "o").exists()


def test_voxel_with_zero_bins_is_an_argparse_error(tmp_path: Path, ncars: Path, capsys):
    err = refused(frames_cmd(ncars, tmp_path / "o", "-r", "voxel", "--bins", "0"), capsys)
    assert "argument --bins: must be a positive whole number (>= 1), got 0" in err


def test_small_batches_and_a_limit_give_a_manifest_that_counts_the_frames_written(tmp_path: Path, ncars: Path):
    assert main(frames_cmd(ncars, tmp_path / "o", "--window-ms", "10", "--batch-size", "2", "--limit", "5")) == 0
    folder = tmp_path / "o" / ncars.stem
    assert csv_frames(folder / "frames.csv") == [0, 1, 2, 3, 4]
    assert sorted(p.name for p in folder.glob("*.png")) == [f"{k:06d}.png" for k in range(5)]
    assert json.loads((tmp_path / "o" / "manifest.json").read_text())["sets"][ncars.stem]["frames"] == 5
    assert not (folder / "frames.csv.part").exists()


# --- 13: unusable OUT -----------------------------------------------------------------------

def test_out_that_is_a_file_is_an_error_naming_it(tmp_path: Path, ncars: Path, capsys):
    (tmp_path / "afile").write_text("x")
    assert main(frames_cmd(ncars, tmp_path / "afile")) == 2
    assert f"megaevent frames: error: {tmp_path / 'afile'}: exists and is not a directory" in capsys.readouterr().err
    assert (tmp_path / "afile").read_text() == "x"


def test_out_below_a_file_is_an_error_naming_it(tmp_path: Path, ncars: Path, capsys):
    (tmp_path / "afile").write_text("x")
    assert main(frames_cmd(ncars, tmp_path / "afile" / "sub")) == 2
    assert f"megaevent frames: error: {tmp_path / 'afile' / 'sub'}: Not a directory" in capsys.readouterr().err


# --- 14: file modes -------------------------------------------------------------------------

@pytest.mark.skipif(os.name != "posix", reason="POSIX file modes")
@pytest.mark.parametrize("umask", [0o022, 0o027])
@pytest.mark.parametrize("fmt", ["png", "npz"])
def test_every_output_file_gets_the_mode_of_a_plain_open(tmp_path: Path, ncars: Path, umask: int, fmt: str):
    old = os.umask(umask)
    try:
        assert main(frames_cmd(ncars, tmp_path / "o", "--window-ms", "10", "--limit", "3", "-f", fmt)) == 0
    finally:
        os.umask(old)
    files = [p for p in (tmp_path / "o").rglob("*") if p.is_file()]
    assert len(files) == 3 + 2  # frames, frames.csv, manifest.json
    assert {p.name: oct(stat.S_IMODE(p.stat().st_mode)) for p in files} == {p.name: oct(0o666 & ~umask) for p in files}


@pytest.mark.skipif(os.name != "posix", reason="POSIX file modes")
def test_write_atomic_and_demo_follow_the_umask(tmp_path: Path):
    from megaevent._atomic import write_atomic

    old = os.umask(0o002)
    try:
        write_atomic(tmp_path / "sub" / "a.bin", b"abc")
        assert main(["demo", str(tmp_path / "demo"), "--stream-only", "--seconds", "0.1"]) == 0
    finally:
        os.umask(old)
    assert (tmp_path / "sub" / "a.bin").read_bytes() == b"abc"
    assert stat.S_IMODE((tmp_path / "sub" / "a.bin").stat().st_mode) == 0o664
    demo = sorted((tmp_path / "demo").iterdir())
    assert [p.name for p in demo] == ["000000.png", "000001.png"]  # no temporaries left
    assert all(stat.S_IMODE(p.stat().st_mode) == 0o664 for p in demo)
    assert [p.name for p in (tmp_path / "sub").iterdir()] == ["a.bin"]


# --- 15: reruns into an existing OUT ---------------------------------------------------------

def test_help_documents_overwrite(capsys):
    with pytest.raises(SystemExit) as info:
        main(["frames", "--help"])
    assert info.value.code == 0
    text = " ".join(capsys.readouterr().out.split())
    assert "--overwrite" in text and "refused unless --overwrite" in text and "never touches other files" in text


def test_rerun_into_an_export_is_refused_and_leaves_it_as_it_was(tmp_path: Path, ncars: Path, capsys):
    out = tmp_path / "o"
    assert main(frames_cmd(ncars, out, "--window-ms", "10")) == 0
    before = {p: p.read_bytes() for p in out.rglob("*") if p.is_file()}
    capsys.readouterr()
    assert main(frames_cmd(ncars, out)) == 2
    err = capsys.readouterr().err
    assert f"megaevent frames: error: {out}: already holds a frames export" in err and "--overwrite" in err
    assert {p: p.read_bytes() for p in out.rglob("*") if p.is_file()} == before


def test_overwrite_replaces_the_previous_export_and_keeps_unrelated_files(tmp_path: Path, ncars: Path):
    out = tmp_path / "o"
    folder = out / ncars.stem
    assert main(frames_cmd(ncars, out, "--window-ms", "10")) == 0
    assert len(list(folder.glob("*.png"))) == 9
    (folder / "notes.txt").write_text("mine")
    (folder / "999999.png").write_bytes(b"not listed in frames.csv")
    (out / "other").mkdir()
    (out / "other" / "000000.png").write_bytes(b"not in an export set")
    assert main(frames_cmd(ncars, out, "--overwrite")) == 0
    assert csv_frames(folder / "frames.csv") == [0]
    assert sorted(p.name for p in folder.iterdir()) == ["000000.png", "999999.png", "frames.csv", "notes.txt"]
    assert (folder / "notes.txt").read_text() == "mine" and (folder / "999999.png").read_bytes() == b"not listed in frames.csv"
    assert (out / "other" / "000000.png").read_bytes() == b"not in an export set"
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["window_ms"] == 50.0 and manifest["sets"][ncars.stem]["frames"] == 1


def _failing_after(png, n: int):  # type: ignore[no-untyped-def]
    real, calls = png.write_atomic, []

    def failing(path, data):  # type: ignore[no-untyped-def]
        calls.append(path)
        if len(calls) > n:
            raise OSError(28, "No space left on device")
        real(path, data)

    return failing


def test_failed_run_leaves_no_manifest_and_a_journal_that_overwrite_cleans_up(tmp_path: Path, ncars: Path, monkeypatch, capsys):
    import megaevent._atomic as png

    out = tmp_path / "o"
    folder = out / ncars.stem
    real = png.write_atomic
    monkeypatch.setattr(png, "write_atomic", _failing_after(png, 6))
    assert main(frames_cmd(ncars, out, "--window-ms", "10")) == 1
    assert "No space left on device" in capsys.readouterr().err
    # visibly incomplete: no manifest, no frames.csv, a journal listing the frames written
    assert not (out / "manifest.json").exists() and not (folder / "frames.csv").exists()
    assert sorted(p.name for p in folder.glob("*.png")) == [f"{k:06d}.png" for k in range(6)]
    assert set(range(6)) <= set(csv_frames(folder / "frames.csv.part"))
    monkeypatch.setattr(png, "write_atomic", real)
    assert main(frames_cmd(ncars, out)) == 2  # an interrupted export counts as an export
    assert main(frames_cmd(ncars, out, "--overwrite")) == 0
    assert sorted(p.name for p in folder.iterdir()) == ["000000.png", "frames.csv"]
    assert json.loads((out / "manifest.json").read_text())["sets"][ncars.stem]["frames"] == 1


def test_failed_overwrite_leaves_the_old_export_as_it_was(tmp_path: Path, ncars: Path, monkeypatch, capsys):
    import megaevent._atomic as png

    out = tmp_path / "o"
    folder = out / ncars.stem
    assert main(frames_cmd(ncars, out, "--window-ms", "20")) == 0  # 4 frames
    before = {p: p.read_bytes() for p in out.rglob("*") if p.is_file()}
    real = png.write_atomic
    monkeypatch.setattr(png, "write_atomic", _failing_after(png, 6))
    assert main(frames_cmd(ncars, out, "--window-ms", "10", "--overwrite")) == 1
    err = capsys.readouterr().err
    assert "No space left on device" in err and f"the export in {out} is as it was" in err
    assert {p: p.read_bytes() for p in out.rglob("*") if p.is_file()} == before  # the new one's files are gone too
    assert csv_frames(folder / "frames.csv") == [0, 1, 2, 3]
    assert json.loads((out / "manifest.json").read_text())["window_ms"] == 20.0
    monkeypatch.setattr(png, "write_atomic", real)
    assert main(frames_cmd(ncars, out)) == 2
    assert main(frames_cmd(ncars, out, "--overwrite")) == 0
    assert sorted(p.name for p in folder.iterdir()) == ["000000.png", "frames.csv"]
    assert json.loads((out / "manifest.json").read_text())["sets"][ncars.stem]["frames"] == 1


def test_overwrite_ignores_set_names_that_leave_out(tmp_path: Path, ncars: Path):
    out, victim = tmp_path / "o", tmp_path / "victim"
    out.mkdir()
    victim.mkdir()
    (victim / "frames.csv").write_text("frame\n0\n")
    (victim / "000000.png").write_bytes(b"keep")
    (out / "manifest.json").write_text(json.dumps({"format": "png", "sets": {"../victim": {}, "..": {}}}))
    assert main(frames_cmd(ncars, out, "--overwrite")) == 0
    assert (victim / "000000.png").read_bytes() == b"keep" and (victim / "frames.csv").exists()
    assert json.loads((out / "manifest.json").read_text())["sets"][ncars.stem]["frames"] == 1


def test_overwrite_never_follows_a_linked_folder_into_another_export(tmp_path: Path, ncars: Path):
    # A folder in OUT that links to another export's set: --overwrite deleted that export's frames.
    other = tmp_path / "elsewhere"
    assert main(frames_cmd(ncars, other)) == 0
    kept = sorted(p.name for p in (other / ncars.stem).iterdir())
    out = tmp_path / "o"
    out.mkdir()
    (out / "mylink").symlink_to(other / ncars.stem, target_is_directory=True)
    assert main(frames_cmd(ncars, out, "--overwrite")) == 0
    assert sorted(p.name for p in (other / ncars.stem).iterdir()) == kept
    (out / "manifest.json").write_text(json.dumps({"format": "png", "sets": {"mylink": {}}}))  # named by a manifest too
    assert main(frames_cmd(ncars, out, "--overwrite")) == 0
    assert sorted(p.name for p in (other / ncars.stem).iterdir()) == kept
