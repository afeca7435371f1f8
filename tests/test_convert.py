"""``megaevent convert``: layout, manifest, resumption after a kill or Ctrl-C, sharding, input
formats, settings and the CLI, on real files converted by the real core."""

from __future__ import annotations

import io
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Dict, List

import numpy as np
import pytest

from megaevent import _core
from megaevent.cli import main
from megaevent.convert import ConvertError, Settings, convert
from megaevent.samples import scene

Image = pytest.importorskip("PIL.Image")

TEMP = _core.temp_suffix()


def jpeg(seed: int, h: int = 60, w: int = 80) -> bytes:
    return _core.encode_jpeg(scene(seed, h, w), 90)


def tree(root: Path, files: Dict[str, bytes]) -> Path:
    for rel, data in files.items():
        (root / rel).parent.mkdir(parents=True, exist_ok=True)
        (root / rel).write_bytes(data)
    return root


def outputs(dst: Path) -> List[str]:
    """Relative paths of the outputs (manifest, settings and hidden files excluded)."""
    found = []
    for root, _dirs, files in os.walk(dst):
        for name in files:
            if not name.startswith(".") and not name.startswith("manifest"):
                found.append(Path(os.path.relpath(os.path.join(root, name), dst)).as_posix())
    return sorted(found)


def temps(dst: Path) -> List[Path]:
    return [Path(r) / n for r, _d, files in os.walk(dst) for n in files if n.endswith(TEMP)]


def manifest(path: Path) -> List[dict]:
    return [json.loads(line) for line in path.read_text().splitlines()]


SMALL = Settings(size=(40, 30))


def test_outputs_mirror_the_source_layout_and_keep_vpr_names(tmp_path: Path) -> None:
    vpr = "@0551000.00@4181000.00@10@S@037.77000@-122.42000@"
    src = tree(tmp_path / "src", {
        f"sf/frontal/{vpr}.jpg": jpeg(1),
        "sf/lateral/B.JPG": jpeg(2),
        "msls/x.jpeg": jpeg(3),
        "top.png": _core.encode_png(scene(4, 30, 40)),
        "notes.txt": b"not an image",
        ".hidden/c.jpg": jpeg(5),
        "sf/._appledouble.jpg": b"\x00\x05\x16\x07",
    })
    summary = convert(src, tmp_path / "out", SMALL, progress=False)
    assert summary.ok and summary.converted == 4
    assert outputs(tmp_path / "out") == sorted([f"sf/frontal/{vpr}.png", "sf/lateral/B.png", "msls/x.png", "top.png"])
    with Image.open(tmp_path / "out" / f"sf/frontal/{vpr}.png") as im:
        assert im.size == (40, 30) and im.mode == "RGB"


def test_manifest_records_corrupt_empty_and_non_image_files_and_exit_status_says_so(tmp_path: Path) -> None:
    good = jpeg(1)
    src = tree(tmp_path / "src", {
        "a/good.jpg": good,
        "a/truncated.jpg": good[: len(good) // 2],
        "a/empty.jpg": b"",
        "a/text.png": b"just some text, not a PNG",
        "b/good.png": _core.encode_png(scene(2, 30, 40)),
    })
    dst = tmp_path / "out"
    assert main(["convert", str(src), str(dst), "--format", "npz", "--size", "40x30", "--no-progress"]) == 1
    records = {r["source"]: r for r in manifest(dst / "manifest.jsonl")}
    assert set(records) == {"a/good.jpg", "a/truncated.jpg", "a/empty.jpg", "a/text.png", "b/good.png"}
    for ok in ("a/good.jpg", "b/good.png"):
        assert records[ok]["status"] == "ok" and records[ok]["events"] > 0 and records[ok]["reason"] is None
        with np.load(dst / records[ok]["output"]) as z:
            assert len(z["x"]) == records[ok]["events"]
    assert "corrupt or truncated JPEG" in records["a/truncated.jpg"]["reason"]
    assert "empty file" in records["a/empty.jpg"]["reason"]
    assert "not a JPEG or PNG" in records["a/text.png"]["reason"]
    assert all(records[s]["status"] == "failed" for s in ("a/truncated.jpg", "a/empty.jpg", "a/text.png"))
    assert outputs(dst) == ["a/good.npz", "b/good.npz"] and not temps(dst)
    # A rerun retries the failures only and keeps one record per source.
    assert main(["convert", str(src), str(dst), "--format", "npz", "--size", "40x30", "--no-progress"]) == 1
    again = manifest(dst / "manifest.jsonl")
    assert len(again) == 5 and {r["source"]: r for r in again} == records


def test_png_manifest_counts_the_same_events_as_the_npz_streams(tmp_path: Path) -> None:
    src = tree(tmp_path / "src", {f"p{i}.jpg": jpeg(i) for i in range(3)})
    for fmt in ("png", "npz"):
        assert main(["convert", str(src), str(tmp_path / fmt), "--format", fmt, "--size", "40x30", "--no-progress"]) == 0
    png = {r["source"]: r["events"] for r in manifest(tmp_path / "png" / "manifest.jsonl")}
    npz = {r["source"]: r["events"] for r in manifest(tmp_path / "npz" / "manifest.jsonl")}
    assert png == npz and all(n > 0 for n in png.values())


def test_rerun_skips_finished_outputs_and_removes_only_its_own_stale_temp_files(tmp_path: Path) -> None:
    src = tree(tmp_path / "src", {f"d/{i}.jpg": jpeg(i) for i in range(6)})
    dst = tmp_path / "out"
    convert(src, dst, SMALL, progress=False)
    (dst / "d/3.png").unlink()
    stale = dst / "d" / f".3.png.4242-7{TEMP}"  # what a kill mid-write leaves
    stale.write_bytes(b"\x89PNG half")
    foreign = dst / "d" / f".other.png.4242-8{TEMP}"  # another shard's or job's write in progress
    foreign.write_bytes(b"keep")
    summary = convert(src, dst, SMALL, progress=False)
    assert (summary.converted, summary.skipped, summary.failed) == (1, 5, 0)
    assert not stale.exists() and foreign.exists()
    assert len(manifest(dst / "manifest.jsonl")) == 6


def test_names_up_to_the_file_system_limit_convert_and_their_leftovers_are_swept(tmp_path: Path) -> None:
    # The temporary name adds about 25 bytes: names past ~230 bytes used to fail to write.
    long = "@" + "7" * 240 + "@"  # 242 bytes, 246 as .png: within the 255 a name may have
    src = tree(tmp_path / "src", {f"{long}.jpg": jpeg(1), "short.jpg": jpeg(2)})
    dst = tmp_path / "out"
    summary = convert(src, dst, SMALL, progress=False)
    assert (summary.converted, summary.failed) == (2, 0), summary.failures
    assert (dst / f"{long}.png").is_file()
    # A kill mid-write leaves a temporary named from the shortened stem; a rerun sweeps it.
    (dst / f"{long}.png").unlink()
    stale = dst / f".{_core.temp_stem(long + '.png')}.4242-7{TEMP}"
    stale.write_bytes(b"\x89PNG half")
    assert len(stale.name) <= 255
    summary = convert(src, dst, SMALL, progress=False)
    assert (summary.converted, summary.skipped) == (1, 1)
    assert not stale.exists() and temps(dst) == []


def _start(src: Path, dst: Path, *extra: str) -> subprocess.Popen:
    # Large outputs and one worker make each image take long enough to stop the run mid-way.
    cmd = [sys.executable, "-m", "megaevent", "convert", str(src), str(dst), "--size", "1024", "--workers", "1", "--no-progress", *extra]
    return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _wait_for_outputs(dst: Path, proc: subprocess.Popen, n: int) -> None:
    deadline = time.monotonic() + 60
    while len(list(dst.rglob("*.png"))) < n:
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < deadline, "no outputs appeared"
        time.sleep(0.005)


@pytest.fixture(scope="module")
def slow_src(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tree(tmp_path_factory.mktemp("slow"), {f"{i // 10}/{i:03d}.jpg": jpeg(i, 48, 64) for i in range(40)})


def test_after_sigkill_a_rerun_completes_the_set_with_no_partial_file(slow_src: Path, tmp_path: Path) -> None:
    dst = tmp_path / "out"
    proc = _start(slow_src, dst)
    _wait_for_outputs(dst, proc, 3)
    proc.send_signal(signal.SIGKILL)
    proc.communicate()
    done = sorted(dst.rglob("*.png"))
    assert 3 <= len(done) < 40
    for p in done:  # whatever was written before the kill is whole
        with Image.open(p) as im:
            im.load()
            assert im.size == (1024, 1024)
    summary = convert(slow_src, dst, Settings(size=(1024, 1024)), workers=2, progress=False)
    assert summary.ok and summary.converted + summary.skipped == 40 and summary.skipped >= len(done)
    assert len(outputs(dst)) == 40 and not temps(dst)
    records = manifest(dst / "manifest.jsonl")
    assert len(records) == 40 and all(r["status"] == "ok" for r in records)
    # Every output equals a fresh, uninterrupted conversion of its image.
    ref = tmp_path / "ref"
    picks = {"0/000.jpg", "3/039.jpg", Path(os.path.relpath(done[0], dst)).with_suffix(".jpg").as_posix()}
    convert(tree(tmp_path / "pick", {p: (slow_src / p).read_bytes() for p in picks}), ref, Settings(size=(1024, 1024)), progress=False)
    for p in picks:
        out = Path(p).with_suffix(".png")
        assert (ref / out).read_bytes() == (dst / out).read_bytes()


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_ctrl_c_or_sigterm_stops_cleanly_and_a_rerun_finishes(slow_src: Path, tmp_path: Path, sig: int) -> None:
    dst = tmp_path / "out"
    proc = _start(slow_src, dst)
    _wait_for_outputs(dst, proc, 2)
    proc.send_signal(sig)
    _out, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert "interrupted" in err
    assert not temps(dst)
    records = manifest(dst / "manifest.jsonl")
    assert records and all(r["status"] == "ok" and (dst / r["output"]).is_file() for r in records)
    assert len(records) == len(outputs(dst)) < 40
    summary = convert(slow_src, dst, Settings(size=(1024, 1024)), workers=2, progress=False)
    assert summary.ok and len(outputs(dst)) == 40


def test_shards_partition_the_set_and_equal_an_unsharded_run(tmp_path: Path) -> None:
    src = tree(tmp_path / "src", {f"{c}/{i}.jpg": jpeg(10 * ord(c) + i) for c in "ab" for i in range(5)})
    sharded, whole = tmp_path / "sharded", tmp_path / "whole"
    seen: List[str] = []
    for k in range(3):
        s = convert(src, sharded, Settings(format="npz", size=(40, 30), variant="saccade"), shard=f"{k}/3", progress=False)
        assert s.ok
        seen += [r["source"] for r in manifest(sharded / f"manifest-{k}-of-3.jsonl")]
    assert sorted(seen) == sorted(set(seen)) and len(seen) == 10  # disjoint, and together everything
    convert(src, whole, Settings(format="npz", size=(40, 30), variant="saccade"), progress=False)
    assert outputs(sharded) == outputs(whole)
    for rel in outputs(whole):
        assert (sharded / rel).read_bytes() == (whole / rel).read_bytes()


def test_grey_rgba_palette_and_16_bit_inputs_convert_like_their_rgb8_equivalents(tmp_path: Path) -> None:
    rgb = scene(9, 60, 80)
    grey = rgb[..., 1].copy()
    pal = Image.fromarray(rgb).convert("P")

    def png(arr: np.ndarray) -> bytes:
        return _core.encode_png(np.ascontiguousarray(arr))

    def pil_png(img: "Image.Image") -> bytes:
        buf = io.BytesIO()
        img.save(buf, "PNG")
        return buf.getvalue()

    pairs = {
        "grey": (png(grey), png(np.repeat(grey[..., None], 3, axis=2))),
        "grey_alpha": (png(np.stack([grey, np.full_like(grey, 7)], axis=2)), png(np.repeat(grey[..., None], 3, axis=2))),
        "rgba": (png(np.concatenate([rgb, np.zeros_like(rgb[..., :1])], axis=2)), png(rgb)),
        "rgb16": (png(rgb.astype(np.uint16) * 256 + 255), png(rgb)),
        "grey16": (png(grey.astype(np.uint16) * 256 + 3), png(np.repeat(grey[..., None], 3, axis=2))),
        "palette": (pil_png(pal), png(np.asarray(pal.convert("RGB")))),
    }
    files = {f"odd/{k}.png": a for k, (a, _) in pairs.items()}
    files.update({f"rgb/{k}.png": b for k, (_, b) in pairs.items()})
    files["odd/grey_jpeg.jpg"] = _core.encode_jpeg(grey, 90)
    src = tree(tmp_path / "src", files)
    dst = tmp_path / "out"
    assert convert(src, dst, Settings(format="npz", size=(40, 30)), progress=False).ok
    for k in pairs:
        with np.load(dst / f"odd/{k}.npz") as a, np.load(dst / f"rgb/{k}.npz") as b:
            # The index (random stream) differs by path, but the published I2E in evaluation mode uses none.
            assert len(a["x"]) > 0, k
            for key in "xytp":
                np.testing.assert_array_equal(a[key], b[key], err_msg=k)
    assert (dst / "odd/grey_jpeg.npz").is_file()


def test_a_destination_keeps_its_settings_unless_overwritten(tmp_path: Path) -> None:
    src = tree(tmp_path / "src", {"a.jpg": jpeg(1)})
    dst = tmp_path / "out"
    convert(src, dst, SMALL, progress=False)
    before = (dst / "a.png").read_bytes()
    with pytest.raises(ConvertError, match="variant: 'published' -> 'saccade'"):
        convert(src, dst, Settings(size=(40, 30), variant="saccade"), progress=False)
    assert main(["convert", str(src), str(dst), "--size", "40x30", "--variant", "saccade", "--no-progress"]) == 2
    # Another PNG compression level changes sizes only, so resuming with it is allowed.
    assert convert(src, dst, Settings(size=(40, 30), png_compression="best"), progress=False).skipped == 1
    s = convert(src, dst, Settings(size=(40, 30), variant="saccade"), overwrite=True, progress=False)
    assert s.converted == 1 and (dst / "a.png").read_bytes() != before


def test_output_name_collisions_are_failures_not_overwrites(tmp_path: Path) -> None:
    src = tree(tmp_path / "src", {"x/a.jpg": jpeg(1), "x/a.png": _core.encode_png(scene(2, 30, 40))})
    s = convert(src, tmp_path / "out", SMALL, progress=False)
    assert (s.converted, s.failed, s.exit_code()) == (1, 1, 1)
    assert s.failures == [("x/a.png", "output name x/a.png is also the output of x/a.jpg; rename one of them")]


def test_destination_inside_the_source_is_not_walked_and_bad_arguments_are_refused(tmp_path: Path) -> None:
    src = tree(tmp_path / "src", {"a.png": _core.encode_png(scene(1, 30, 40))})
    assert convert(src, src / "events", SMALL, progress=False).converted == 1
    assert convert(src, src / "events", SMALL, progress=False).planned == 1  # its own PNGs are not sources
    with pytest.raises(ConvertError, match="must differ"):
        convert(src, src, SMALL)
    with pytest.raises(ConvertError, match="0 <= K < N"):
        convert(src, tmp_path / "o", SMALL, shard="3/3")
    with pytest.raises(ConvertError, match="does not exist"):
        convert(tmp_path / "missing", tmp_path / "o", SMALL)
    with pytest.raises(ConvertError, match="accumulate or countmask"):
        convert(src, tmp_path / "o", Settings(representation="voxel"))
    assert main(["convert", str(src)]) == 2


def test_bare_convert_converts_the_built_in_sample_set(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("MEGAEVENT_SAMPLES", str(tmp_path / "samples"))
    monkeypatch.chdir(tmp_path)
    assert main(["convert", "--no-progress"]) == 0
    out = outputs(tmp_path / "megaevent-out")
    assert len(out) == 20 and any(p.startswith("database/@") for p in out) and "formats/rgb16.png" in out
    assert main(["convert", "--no-progress"]) == 0  # a second run finds everything done


def test_the_single_machine_path_never_imports_ray(tmp_path: Path) -> None:
    src = tree(tmp_path / "src", {"a.jpg": jpeg(1)})
    code = (
        "import sys; from megaevent.cli import main; "
        f"rc = main(['convert', {str(src)!r}, {str(tmp_path / 'out')!r}, '--no-progress']); "
        "assert rc == 0, rc; assert 'ray' not in sys.modules, 'ray imported'"
    )
    subprocess.run([sys.executable, "-c", code], check=True, capture_output=True)
