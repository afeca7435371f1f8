"""``megaevent convert``: resuming an interrupted ``--overwrite``, setup and I/O errors reported
as errors (exit 2), option ranges, a forced second Ctrl-C, non-regular files and links in the
source, and a source inside the destination."""

from __future__ import annotations

import errno
import json
import os
import threading
import time
from pathlib import Path
from typing import Any, Dict, Iterable, Iterator, List, Tuple

import pytest

from megaevent.convert import driver as conv
from megaevent.cli import main
from megaevent.convert import SETTINGS_FILE, ConvertError, Job, LocalRunner, Runner, Settings, convert
from tests.test_convert import jpeg, tree  # the sibling module's image and folder makers

SMALL = Settings(size=(40, 30))
NEW = Settings(size=(40, 30), seed=1, training=True)  # other bytes than SMALL


def records(path: Path) -> List[dict]:
    return [json.loads(line) for line in path.read_text().splitlines()]


def stopping_after(n_chunks: int):
    """A runner factory that converts the first ``n_chunks`` chunks and then stops as an
    interrupted run does (the remaining chunks never start): a deterministic Ctrl-C."""

    class Stopping(Runner):
        def __init__(self, src: Path, dst: Path, options: Dict[str, Any], workers: int) -> None:
            self.inner = LocalRunner(src, dst, options, workers)

        def cancel(self) -> None:
            self.inner.cancel()

        def run(self, chunks: Iterable[List[Job]]) -> Iterator[Tuple[List[Job], Any]]:
            for i, chunk in enumerate(chunks):
                if i >= n_chunks:
                    return
                yield from self.inner.run([chunk])

    return Stopping


@pytest.fixture
def six(tmp_path: Path) -> Path:
    return tree(tmp_path / "src", {f"d/{i}.jpg": jpeg(i) for i in range(6)})


def _reference(src: Path, dst: Path, settings: Settings) -> Dict[str, bytes]:
    convert(src, dst, settings, progress=False)
    return {p.relative_to(dst).as_posix(): p.read_bytes() for p in sorted(dst.rglob("*.png"))}


def _bytes(dst: Path) -> Dict[str, bytes]:
    return {p.relative_to(dst).as_posix(): p.read_bytes() for p in sorted(dst.rglob("*.png"))}


@pytest.mark.parametrize("again_with_overwrite", [False, True])
def test_an_interrupted_overwrite_is_continued_by_the_next_run(six: Path, tmp_path: Path, again_with_overwrite: bool) -> None:
    dst = tmp_path / "out"
    old = _reference(six, tmp_path / "old", SMALL)
    new = _reference(six, tmp_path / "new", NEW)
    assert all(old[k] != new[k] for k in new)
    convert(six, dst, SMALL, progress=False)
    s = convert(six, dst, NEW, overwrite=True, progress=False, chunk_size=2, runner=stopping_after(1))
    assert s.interrupted and s.converted == 2 and s.exit_code() == 130
    text = s.describe()
    assert "4 outputs still have the previous settings" in text and "with or without --overwrite" in text
    got = _bytes(dst)
    assert sum(got[k] == new[k] for k in new) == 2 and sum(got[k] == old[k] for k in old) == 4
    # The rerun replaces the four stale outputs, whether or not it says --overwrite again.
    s = convert(six, dst, NEW, overwrite=again_with_overwrite, progress=False)
    assert (s.converted, s.skipped, s.failed) == (4, 2, 0) and s.ok and not s.overwriting
    assert _bytes(dst) == new
    assert "overwrite" not in json.loads((dst / SETTINGS_FILE).read_text())
    recs = records(dst / "manifest.jsonl")
    assert len(recs) == 6 and all(r["status"] == "ok" and "overwrite" not in r for r in recs)
    # Finished: the next run trusts every output; the old settings are refused.
    assert convert(six, dst, NEW, progress=False).skipped == 6
    with pytest.raises(ConvertError, match="other settings"):
        convert(six, dst, SMALL, progress=False)


def test_an_overwrite_interrupted_twice_and_with_its_manifest_lost_still_ends_right(six: Path, tmp_path: Path) -> None:
    dst = tmp_path / "out"
    new = _reference(six, tmp_path / "new", NEW)
    convert(six, dst, SMALL, progress=False)
    convert(six, dst, NEW, overwrite=True, progress=False, chunk_size=2, runner=stopping_after(1))
    s = convert(six, dst, NEW, progress=False, chunk_size=2, runner=stopping_after(1))
    assert s.interrupted and (s.converted, s.skipped) == (2, 2)
    (dst / "manifest.jsonl").unlink()  # without the record of what was replaced, all is redone
    s = convert(six, dst, NEW, progress=False)
    assert (s.converted, s.skipped) == (6, 0) and s.ok and _bytes(dst) == new


def test_an_overwrite_by_shards_ends_when_every_shard_has_replaced_its_outputs(six: Path, tmp_path: Path) -> None:
    dst = tmp_path / "out"
    new = _reference(six, tmp_path / "new", NEW)
    convert(six, dst, SMALL, progress=False)
    assert convert(six, dst, NEW, overwrite=True, shard="0/2", progress=False).converted == 3
    marker = json.loads((dst / SETTINGS_FILE).read_text())["overwrite"]
    assert marker["done"] == ["0/2"]
    s = convert(six, dst, NEW, shard="1/2", progress=False)  # shard 1 never saw --overwrite
    assert s.converted == 3 and s.ok
    assert "overwrite" not in json.loads((dst / SETTINGS_FILE).read_text())
    assert _bytes(dst) == new


def test_the_interrupt_message_of_a_plain_run_is_unchanged(six: Path, tmp_path: Path) -> None:
    s = convert(six, tmp_path / "out", SMALL, progress=False, chunk_size=2, runner=stopping_after(1))
    assert s.interrupted and "interrupted: rerun the same command to finish" in s.describe()
    assert convert(six, tmp_path / "out", SMALL, progress=False).converted == 4


# Setup and I/O errors: "megaevent convert: error: PATH: REASON", exit status 2.


def _cli(capsys: pytest.CaptureFixture, *args: str) -> Tuple[int, str]:
    rc = main(["convert", *args, "--size", "40x30", "--no-progress"])
    return rc, capsys.readouterr().err


def test_a_destination_that_is_a_file_or_lies_under_one_is_an_error(six: Path, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    f = tmp_path / "afile"
    f.write_text("x")
    rc, err = _cli(capsys, str(six), str(f))
    assert rc == 2 and err.startswith(f"megaevent convert: error: {f}: ") and "not a folder" in err
    rc, err = _cli(capsys, str(six), str(f / "out"))
    assert rc == 2 and err.startswith("megaevent convert: error: ") and str(f / "out") in err and "Traceback" not in err
    assert f.read_text() == "x"


def test_an_unwritable_destination_is_an_error(six: Path, tmp_path: Path, capsys: pytest.CaptureFixture, monkeypatch: pytest.MonkeyPatch) -> None:
    def refuse(self: Path, *a: Any, **k: Any) -> None:
        raise PermissionError(errno.EACCES, "Permission denied", str(self))

    monkeypatch.setattr(Path, "write_text", refuse)  # what a read-only folder does (root ignores modes)
    rc, err = _cli(capsys, str(six), str(tmp_path / "out"))
    assert rc == 2 and err.startswith(f"megaevent convert: error: {tmp_path / 'out' / SETTINGS_FILE}: ") and "Permission denied" in err


def test_a_manifest_that_is_a_folder_is_refused_before_anything_is_written(six: Path, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    (tmp_path / "mdir").mkdir()
    rc, err = _cli(capsys, str(six), str(tmp_path / "out"), "--manifest", str(tmp_path / "mdir"))
    assert rc == 2 and err.startswith(f"megaevent convert: error: {tmp_path / 'mdir'}: ") and "folder" in err
    assert not (tmp_path / "out").exists()


def test_a_manifest_write_failing_mid_run_is_an_error_and_a_rerun_finishes(six: Path, tmp_path: Path, capsys: pytest.CaptureFixture, monkeypatch: pytest.MonkeyPatch) -> None:
    real = conv._record_json
    calls = [0]

    def failing(*a: Any) -> str:
        calls[0] += 1
        if calls[0] > 2:
            raise OSError(errno.EFBIG, "File too large")
        return real(*a)

    monkeypatch.setattr(conv, "_record_json", failing)
    dst = tmp_path / "out"
    rc, err = _cli(capsys, str(six), str(dst))
    assert rc == 2 and err.startswith(f"megaevent convert: error: {dst / 'manifest.jsonl'}: ") and "File too large" in err
    assert "Traceback" not in err
    monkeypatch.setattr(conv, "_record_json", real)
    s = convert(six, dst, SMALL, progress=False)
    assert s.ok and len(records(dst / "manifest.jsonl")) == 6


@pytest.mark.parametrize("flag,value", [("--seed", "-1"), ("--seed", str(2**64)), ("--steps", "-1"), ("--short-side", "-3")])
def test_integer_options_out_of_range_are_clear_errors(six: Path, tmp_path: Path, capsys: pytest.CaptureFixture, flag: str, value: str) -> None:
    extra = ["--variant", "saccade"] if flag == "--steps" else []
    rc = main(["convert", str(six), str(tmp_path / "out"), flag, value, *extra, "--no-progress"])
    err = capsys.readouterr().err
    assert rc == 2 and err.startswith("megaevent convert: error: ") and flag in err and value in err, err
    assert not (tmp_path / "out").exists()
    with pytest.raises(ConvertError, match="seed"):
        convert(six, tmp_path / "out", Settings(seed=-1))


def test_a_source_inside_the_destination_is_refused(tmp_path: Path) -> None:
    src = tree(tmp_path / "out" / "images", {"a.jpg": jpeg(1)})
    with pytest.raises(ConvertError, match="contains the source"):
        convert(src, tmp_path / "out", SMALL, progress=False)
    assert main(["convert", str(src), str(tmp_path / "out"), "--no-progress"]) == 2
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == ["images"]


# Links, FIFOs and a forced exit.


def test_linked_folders_are_followed_and_a_link_cycle_is_noted_not_walked(tmp_path: Path) -> None:
    src = tree(tmp_path / "src", {"real/a.jpg": jpeg(1)})
    tree(tmp_path / "elsewhere", {"b.jpg": jpeg(2)})
    try:
        (src / "outside").symlink_to(tmp_path / "elsewhere", target_is_directory=True)
    except OSError as e:
        pytest.skip(f"cannot make symbolic links here: {e}")
    (src / "real" / "loop").symlink_to(src, target_is_directory=True)
    s = convert(src, tmp_path / "out", SMALL, progress=False)
    assert s.ok and s.converted == 2
    assert (tmp_path / "out" / "outside" / "b.png").is_file() and (tmp_path / "out" / "real" / "a.png").is_file()
    assert any("real/loop" in n and "not followed" in n for n in s.notes)
    assert "note: real/loop" in s.describe()


def _fifo(path: Path) -> Path:
    if not hasattr(os, "mkfifo"):
        pytest.skip("no FIFOs here")
    path.parent.mkdir(parents=True, exist_ok=True)
    os.mkfifo(path)
    return path


def _unblock_later(fifo: Path, delay: float) -> threading.Timer:
    """Lets a reader stuck opening ``fifo`` go on (it reads an empty file), so that a regression
    fails the test instead of hanging it."""

    def go() -> None:
        try:
            os.close(os.open(fifo, os.O_WRONLY | os.O_NONBLOCK))
        except OSError:
            pass

    t = threading.Timer(delay, go)
    t.daemon = True
    t.start()
    return t


def test_a_fifo_in_the_source_is_a_failure_not_a_hang(tmp_path: Path) -> None:
    src = tree(tmp_path / "src", {"a.jpg": jpeg(1)})
    fifo = _fifo(src / "pipe.jpg")
    timer = _unblock_later(fifo, 8.0)
    t0 = time.monotonic()
    s = convert(src, tmp_path / "out", SMALL, progress=False)
    timer.cancel()
    assert time.monotonic() - t0 < 6
    assert (s.converted, s.failed) == (1, 1)
    assert s.failures[0][0] == "pipe.jpg" and "FIFO" in s.failures[0][1]
    rec = {r["source"]: r for r in records(tmp_path / "out" / "manifest.jsonl")}
    assert rec["pipe.jpg"]["status"] == "failed" and "FIFO" in rec["pipe.jpg"]["reason"]


def test_a_second_ctrl_c_leaves_at_once(tmp_path: Path) -> None:
    import signal

    src = tree(tmp_path / "src", {"a.jpg": jpeg(1)})
    stuck = tmp_path / "stuck"
    fifo = _fifo(stuck / "a.jpg")  # the core blocks opening it, as on a hung network file system

    def factory(_s: Path, d: Path, options: Dict[str, Any], workers: int) -> Runner:
        return LocalRunner(stuck, d, options, workers)

    default = signal.getsignal(signal.SIGINT)

    def ctrl_c() -> None:
        deadline = time.monotonic() + 5
        while signal.getsignal(signal.SIGINT) is default and time.monotonic() < deadline:
            time.sleep(0.01)  # until convert has installed its handler
        time.sleep(0.3)
        os.kill(os.getpid(), signal.SIGINT)
        time.sleep(0.5)
        os.kill(os.getpid(), signal.SIGINT)

    timer = _unblock_later(fifo, 10.0)
    threading.Thread(target=ctrl_c, daemon=True).start()
    t0 = time.monotonic()
    s = convert(src, tmp_path / "out", SMALL, progress=False, runner=factory)
    elapsed = time.monotonic() - t0
    _unblock_later(fifo, 0.0).join()  # let the abandoned worker finish
    timer.cancel()
    assert s.interrupted and s.exit_code() == 130
    assert elapsed < 5, f"the second Ctrl-C waited {elapsed:.1f} s for the images in flight"
