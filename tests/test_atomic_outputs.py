"""Outputs appear whole or not at all, tested as the property itself: a final output path is never
opened for writing and appears only by a rename, and a rename that fails (injected, between the
write and the rename) leaves the previous output, or none, never a partial or a new one.

Covers ``convert`` (the Rust core's writer, watched with strace), ``frames``, training
checkpoints, descriptor caches and the evaluation report (Python writers, watched with an audit
hook). Journals that are appended to by design (``manifest.jsonl`` of ``convert``,
``frames.csv.part`` of ``frames``) are not outputs of this kind and are left out."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import megaevent
from megaevent import _core
from megaevent.convert import Settings, convert
from megaevent.samples import scene

from tests._writes import files_under, parse_strace, python_failing_core_renames_onto, strace_run, watching_writes

TEMP = _core.temp_suffix()
PYTHONPATH = str(Path(megaevent.__file__).resolve().parents[1])  # the megaevent this process imported


def _assert_only_renamed_into_place(w, finals, what: str) -> None:
    finals = [os.path.abspath(p) for p in finals]
    assert finals, f"{what}: nothing was written"
    written_in_place = sorted(set(finals) & set(w.opened_for_writing))
    assert not written_in_place, f"{what}: final paths opened for writing: {written_in_place}"
    not_renamed = sorted(set(finals) - w.renamed_onto())
    assert not not_renamed, f"{what}: final paths that did not appear by rename: {not_renamed}"
    # The watcher saw the writers: every rename moved a file it saw opened for writing.
    assert all(src in w.opened_for_writing for src, _dst in w.renames), f"{what}: renamed a file not seen being written"


# --- convert: the Rust core, under strace -----------------------------------------------------

def _source(root: Path) -> Path:
    for i, rel in enumerate(["a.jpg", "b.jpg", "sub/c.jpg"]):
        (root / rel).parent.mkdir(parents=True, exist_ok=True)
        (root / rel).write_bytes(_core.encode_jpeg(scene(i, 30, 40), 90))
    return root


def _convert_code(src: Path, dst: Path, settings: str, overwrite: bool = False) -> str:
    return (f"from megaevent.convert import Settings, convert; "
            f"convert({str(src)!r}, {str(dst)!r}, Settings({settings}), workers=1, overwrite={overwrite}, progress=False)")


ENV = {**os.environ, "PYTHONPATH": PYTHONPATH}


@pytest.mark.parametrize("fmt", ["png", "npz"])
def test_convert_outputs_are_never_opened_for_writing_and_appear_only_by_rename(tmp_path: Path, fmt: str) -> None:
    src, dst, log = _source(tmp_path / "src"), tmp_path / "dst", tmp_path / "trace.txt"
    done = strace_run([sys.executable, "-c", _convert_code(src, dst, f"size=(40, 30), format={fmt!r}")], log, env=ENV)
    assert done.returncode == 0, done.stderr[-2000:]
    finals = [p for p in files_under(dst) if p.name != "manifest.jsonl"]
    assert sorted(p.relative_to(dst).as_posix() for p in finals) == [".megaevent-convert.json", f"a.{fmt}", f"b.{fmt}", f"sub/c.{fmt}"]
    _assert_only_renamed_into_place(parse_strace(log), finals, "convert")


def test_a_convert_rename_that_fails_leaves_the_previous_output_whole(tmp_path: Path) -> None:
    src, dst = _source(tmp_path / "src"), tmp_path / "dst"
    convert(src, dst, Settings(size=(40, 30), ratio=0.12), workers=1, progress=False)
    before = {p.name: p.read_bytes() for p in files_under(dst) if p.suffix == ".png"}
    # An overwrite with other settings, whose rename onto a.png fails.
    done = python_failing_core_renames_onto(_convert_code(src, dst, "size=(40, 30), ratio=0.3", overwrite=True), dst / "a.png", env=ENV)
    assert done.returncode == 0, done.stderr[-2000:]
    assert (dst / "a.png").read_bytes() == before["a.png"], "a.png is not the previous output"
    assert (dst / "b.png").read_bytes() != before["b.png"], "the overwrite did not run"
    records = {r["source"]: r for r in map(json.loads, (dst / "manifest.jsonl").read_text().splitlines())}
    assert records["a.jpg"]["status"] == "failed" and records["b.jpg"]["status"] == "ok"
    assert not [p for p in files_under(dst) if p.name.endswith(TEMP)]


def test_a_convert_rename_that_fails_leaves_no_output(tmp_path: Path) -> None:
    src, dst = _source(tmp_path / "src"), tmp_path / "dst"
    done = python_failing_core_renames_onto(_convert_code(src, dst, "size=(40, 30)"), dst / "sub" / "c.png", env=ENV)
    assert done.returncode == 0, done.stderr[-2000:]
    assert not (dst / "sub" / "c.png").exists()
    assert (dst / "a.png").is_file() and (dst / "b.png").is_file()
    assert not [p for p in files_under(dst) if p.name.endswith(TEMP)]


# --- frames -----------------------------------------------------------------------------------

@pytest.fixture
def ncars(events_dir: Path) -> Path:
    return events_dir / "prophesee_dat/tonic_sample_ncars.dat"


def _frames(src: Path, out: Path, *extra: str) -> int:
    from megaevent.cli import main

    return main(["frames", str(src), str(out), "--sensor-size", "304", "240", "--no-progress", "--window-ms", "10", "--limit", "3", *extra])


@pytest.mark.parametrize("fmt", ["png", "npz"])
def test_frames_outputs_are_never_opened_for_writing_and_appear_only_by_rename(tmp_path: Path, ncars: Path, fmt: str) -> None:
    out = tmp_path / "out"
    with watching_writes() as w:
        assert _frames(ncars, out, "--format", fmt) == 0
    finals = files_under(out)
    assert sorted(p.relative_to(out).as_posix() for p in finals) == sorted(
        ["manifest.json", f"{ncars.stem}/frames.csv"] + [f"{ncars.stem}/{k:06d}.{fmt}" for k in range(3)])
    _assert_only_renamed_into_place(w, finals, "frames")


def test_a_frames_rename_that_fails_leaves_no_frame_and_no_manifest(tmp_path: Path, ncars: Path, capsys) -> None:
    out = tmp_path / "out"
    failing = out / ncars.stem / "000001.png"
    with watching_writes(fail_renames_onto=(failing,)):
        assert _frames(ncars, out) == 1
    assert "rename failed on purpose" in capsys.readouterr().err
    assert not failing.exists()
    assert not (out / "manifest.json").exists(), "an export that failed looks complete"
    assert not [p for p in out.rglob(".*") if p.is_file()], "a temporary was left"


# --- training checkpoints ---------------------------------------------------------------------

def test_a_checkpoint_is_never_opened_for_writing_and_appears_only_by_rename(tmp_path: Path) -> None:
    from megaevent.train import checkpoint

    path = tmp_path / "run" / checkpoint.LATEST
    with watching_writes() as w:
        checkpoint.save(path, {"step": 1})
    _assert_only_renamed_into_place(w, [path], "checkpoint")


def test_a_checkpoint_save_whose_rename_fails_leaves_the_previous_checkpoint(tmp_path: Path) -> None:
    torch = pytest.importorskip("torch")
    from megaevent.train import checkpoint

    path = tmp_path / checkpoint.LATEST
    checkpoint.save(path, {"step": 1, "w": torch.ones(3)})
    with watching_writes(fail_renames_onto=(path,)), pytest.raises(checkpoint.CheckpointError, match="latest.pt: .*on purpose"):
        checkpoint.save(path, {"step": 2, "w": torch.zeros(3)})
    assert checkpoint.load(path)["step"] == 1
    assert [p.name for p in tmp_path.iterdir()] == [checkpoint.LATEST], "a temporary was left"


# --- descriptor caches ------------------------------------------------------------------------

def test_a_descriptor_cache_is_never_opened_for_writing_before_it_appears_by_rename(tmp_path: Path) -> None:
    from megaevent.eval.descriptors import DescriptorCache

    cache = DescriptorCache(tmp_path, "key", 5, 8, {"set": "s"})
    with watching_writes() as w:
        cache.create()
    finals = files_under(cache.folder)
    assert sorted(p.name for p in finals) == ["about.json", "descriptors.npy", "done.npy"]
    _assert_only_renamed_into_place(w, finals, "descriptor cache")


@pytest.mark.parametrize("name", ["descriptors.npy", "done.npy", "about.json"])
def test_a_descriptor_cache_whose_rename_fails_leaves_no_partial_file(tmp_path: Path, name: str) -> None:
    from megaevent.eval.descriptors import DescriptorCache

    cache = DescriptorCache(tmp_path, "key", 5, 8)
    with watching_writes(fail_renames_onto=(cache.folder / name,)), pytest.raises(OSError, match="on purpose"):
        cache.create()
    assert not (cache.folder / name).exists()
    assert not [p for p in cache.folder.iterdir() if p.name.startswith(".")], "a temporary was left"


# --- metrics.json (and the other evaluation files) --------------------------------------------

def _pair_result():
    pytest.importorskip("faiss")
    from megaevent.eval.evaluate import score_pair
    from megaevent.eval.sets import FrameSet

    rng = np.random.default_rng(0)
    pos = np.stack([np.arange(12) * 30.0, np.zeros(12)], axis=1)
    ref = FrameSet("ref", "ref", pos, [f"r{i}" for i in range(12)], "56J", "r")
    qry = FrameSet("qry", "qry", pos + 5.0, [f"q{i}" for i in range(12)], "56J", "q")
    d = rng.standard_normal((12, 16)).astype(np.float32)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return score_pair("p", ref, qry, d, d, ns=(1, 5))


def test_the_evaluation_report_is_never_opened_for_writing_and_appears_only_by_rename(tmp_path: Path) -> None:
    from megaevent.eval.evaluate import write_report

    res = _pair_result()
    with watching_writes() as w:
        write_report(tmp_path, [res], {"run": 1}, figures_on=False)
    finals = files_under(tmp_path)
    assert "metrics.json" in {p.name for p in finals}
    _assert_only_renamed_into_place(w, finals, "evaluation report")


def test_a_metrics_json_whose_rename_fails_leaves_the_previous_report(tmp_path: Path) -> None:
    from megaevent.eval.evaluate import write_report

    res = _pair_result()
    write_report(tmp_path, [res], {"run": 1}, figures_on=False)
    before = (tmp_path / "metrics.json").read_bytes()
    with watching_writes(fail_renames_onto=(tmp_path / "metrics.json",)), pytest.raises(OSError, match="on purpose"):
        write_report(tmp_path, [res], {"run": 2}, figures_on=False)
    assert (tmp_path / "metrics.json").read_bytes() == before
    assert not [p for p in tmp_path.rglob(".*") if p.is_file()], "a temporary was left"
