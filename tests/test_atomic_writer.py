"""``megaevent._atomic``, the one writer of the Python outputs: the target is replaced only by a
finished file, an error (KeyboardInterrupt included) leaves the previous file and no temporary, a
write error names the target, and ``fsync`` flushes before the rename."""

from __future__ import annotations

import errno
import os
import re
from pathlib import Path

import pytest

from megaevent import _atomic, _core
from megaevent._atomic import atomic_file, atomic_path, write_atomic


def test_the_temporary_is_a_hidden_part_file_beside_the_target(tmp_path: Path) -> None:
    target = tmp_path / "sub" / "out.bin"
    with atomic_path(target) as tmp:
        assert tmp.parent == target.parent and re.fullmatch(r"\.out\.bin\.\d+-\d+" + re.escape(_core.temp_suffix()), tmp.name), tmp.name
        assert tmp.is_file() and tmp.stat().st_size == 0 and not target.exists()
        tmp.write_bytes(b"whole")
    assert target.read_bytes() == b"whole"
    assert [p.name for p in target.parent.iterdir()] == ["out.bin"]


@pytest.mark.parametrize("error", [KeyboardInterrupt, RuntimeError])
@pytest.mark.parametrize("how", ["file", "path"])
def test_an_error_mid_write_keeps_the_previous_file_and_leaves_no_temporary(tmp_path: Path, error: type, how: str) -> None:
    target = tmp_path / "out.bin"
    write_atomic(target, b"previous")
    with pytest.raises(error):
        if how == "file":
            with atomic_file(target) as f:
                f.write(b"half")
                raise error()
        else:
            with atomic_path(target) as tmp:
                tmp.write_bytes(b"half")
                raise error()
    assert target.read_bytes() == b"previous"
    assert [p.name for p in tmp_path.iterdir()] == ["out.bin"]


def test_a_write_error_that_names_no_file_is_raised_naming_the_target(tmp_path: Path) -> None:
    target = tmp_path / "out.bin"
    with pytest.raises(OSError) as info:
        with atomic_file(target):
            raise OSError(errno.ENOSPC, "No space left on device")
    assert info.value.errno == errno.ENOSPC and info.value.filename == str(target)
    assert not list(tmp_path.iterdir())


@pytest.mark.skipif(not os.path.isdir("/proc/self/fd"), reason="names descriptors through /proc")
@pytest.mark.parametrize("how", ["file", "path"])
def test_fsync_flushes_the_temporary_before_the_rename(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, how: str) -> None:
    calls = []
    real_fsync, real_replace = os.fsync, os.replace
    monkeypatch.setattr(_atomic.os, "fsync", lambda fd: (calls.append(("fsync", os.readlink(f"/proc/self/fd/{fd}"))), real_fsync(fd)))
    monkeypatch.setattr(_atomic.os, "replace", lambda a, b: (calls.append(("replace", os.fspath(a))), real_replace(a, b)))
    target = tmp_path / "out.bin"
    if how == "file":
        with atomic_file(target, fsync=True) as f:
            f.write(b"data")
    else:
        with atomic_path(target, fsync=True) as tmp:
            tmp.write_bytes(b"data")
    assert [c[0] for c in calls] == ["fsync", "replace"] and calls[0][1] == calls[1][1]
    assert target.read_bytes() == b"data"
    calls.clear()
    write_atomic(target, b"again")
    assert [c[0] for c in calls] == ["replace"]  # no fsync unless asked
