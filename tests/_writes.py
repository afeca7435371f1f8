"""Watching how files come to be, for the atomic-output tests.

Two real observers, no stand-ins: a Python audit hook (``open`` and ``os.rename`` events, raised by
CPython for every ``open``, ``os.open``, ``os.rename`` and ``os.replace``) for writers in Python,
and ``strace`` for the Rust core, whose syscalls no hook sees. Both can also fail a rename on
purpose: the hook raises in place of the ``os.replace``, strace injects ``EIO`` into the syscall.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import time
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator, List, Optional, Set, Tuple

_WRITE_FLAGS = os.O_WRONLY | os.O_RDWR | os.O_CREAT | os.O_TRUNC | os.O_APPEND


class Writes:
    """Paths opened for writing and the (source, destination) of every rename, in order."""

    def __init__(self, fail_renames_onto: Set[str]) -> None:
        self.opened_for_writing: List[str] = []
        self.renames: List[Tuple[str, str]] = []
        self.fail_renames_onto = fail_renames_onto

    def renamed_onto(self) -> Set[str]:
        return {dst for _src, dst in self.renames}


_current: Optional[Writes] = None
_installed = False


def _hook(event: str, args: tuple) -> None:
    w = _current
    if w is None:
        return
    if event == "open":
        path, mode, flags = args
        if isinstance(path, int):  # os.fdopen of a descriptor already opened (and seen) by os.open
            return
        writing = (isinstance(mode, str) and any(c in mode for c in "wax+")) or bool((flags or 0) & _WRITE_FLAGS)
        if writing:
            w.opened_for_writing.append(os.path.abspath(os.fsdecode(path)))
    elif event == "os.rename":
        src, dst = (os.path.abspath(os.fsdecode(a)) for a in args[:2])
        if dst in w.fail_renames_onto:
            raise OSError(5, "rename failed on purpose (test)", dst)
        w.renames.append((src, dst))


@contextmanager
def watching_writes(fail_renames_onto: Tuple[Path, ...] = ()) -> Iterator[Writes]:
    """Records this process's opens-for-writing and renames; a rename onto one of
    ``fail_renames_onto`` raises ``OSError(EIO)`` instead of happening."""
    global _current, _installed
    if not _installed:  # an audit hook cannot be removed, so one stays, idle outside this block
        sys.addaudithook(_hook)
        _installed = True
    w = Writes({os.path.abspath(p) for p in fail_renames_onto})
    _current = w
    try:
        yield w
    finally:
        _current = None


def files_under(root: Path) -> List[Path]:
    return sorted(p for p in root.rglob("*") if p.is_file())


# --- strace --------------------------------------------------------------------------------

_SYSCALLS = "open,openat,openat2,creat,rename,renameat,renameat2"
_CALL = re.compile(r"^(\w+)\((.*)\)\s+=\s+(-?\d+)")
_STRING = re.compile(r'"((?:[^"\\]|\\.)*)"')


def strace_or_skip() -> str:
    """The strace binary, if it can trace a child here (it needs ptrace); else the test skips."""
    import pytest

    exe = shutil.which("strace")
    if exe is None:
        pytest.skip("strace is not installed (apt-get install strace): the Rust writer's syscalls cannot be watched")
    probe = subprocess.run([exe, "-f", "-qq", "-e", "trace=openat", "-o", os.devnull, "true"], capture_output=True, text=True)
    if probe.returncode != 0:
        pytest.skip(f"strace cannot trace here (ptrace not permitted?): {probe.stderr.strip()[:200]}")
    return exe


def strace_run(cmd: List[str], log: Path, env=None) -> subprocess.CompletedProcess:
    """Runs ``cmd`` under strace, logging file opens and renames (whole path strings) to
    ``log.<tid>``, one file per thread: in one file, calls of concurrent threads are split into
    "unfinished" and "resumed" halves that a line parser would miss."""
    exe = strace_or_skip()
    args = [exe, "-ff", "-qq", "-s", "4096", "-o", str(log), "-e", f"trace={_SYSCALLS}"]
    return subprocess.run(args + cmd, capture_output=True, text=True, env=env, timeout=300)


def python_failing_core_renames_onto(code: str, output: Path, env=None) -> subprocess.CompletedProcess:
    """Runs ``code`` in a Python child whose renames of the core's temporaries of ``output``
    (``.{name}.{pid}-{n}`` + the temp suffix, beside it) fail with ``EIO``, injected by strace.
    strace's ``-P`` matches the first path of a rename only, the temporary, whose name holds the
    child's pid: so strace attaches to the child once it has started and said its pid."""
    from megaevent import _core

    exe = strace_or_skip()
    waiting = "import os, sys; print(os.getpid(), flush=True); sys.stdin.readline()\n"
    child = subprocess.Popen([sys.executable, "-c", waiting + code], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, text=True, env=env)
    pid = int(child.stdout.readline())
    candidates = [output.with_name(f".{output.name}.{pid}-{n}{_core.temp_suffix()}") for n in range(64)]
    args = [exe, "-f", "-qq", "-o", os.devnull, "-p", str(pid), "-e", "trace=rename,renameat,renameat2",
            "-e", "inject=rename,renameat,renameat2:error=EIO"]
    for c in candidates:
        args += ["-P", str(c)]
    tracer = subprocess.Popen(args, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 30
    while _tracer_of(pid) == 0:  # the injection must be in place before the child goes on
        if tracer.poll() is not None or time.monotonic() > deadline:
            child.kill()
            child.wait()
            import pytest

            pytest.skip(f"strace cannot attach to a child here: {tracer.stderr.read()[:200] if tracer.stderr else ''}")
        time.sleep(0.02)
    out, err = child.communicate("go\n", timeout=300)
    tracer.wait(timeout=30)
    return subprocess.CompletedProcess(child.args, child.returncode, out, err)


def _tracer_of(pid: int) -> int:
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            if line.startswith("TracerPid:"):
                return int(line.split()[1])
    return 0


def _unescape(s: str) -> str:
    return s.encode("latin-1", "backslashreplace").decode("unicode_escape").encode("latin-1").decode("utf-8", "surrogateescape")


def parse_strace(log: Path) -> Writes:
    """Opens-for-writing (absolute paths only: the tests pass absolute folders) and renames that
    succeeded, from the logs of :func:`strace_run`."""
    w = Writes(set())
    logs = sorted(log.parent.glob(log.name + ".*"))
    assert logs, f"strace wrote no log {log}.*"
    lines = [line for f in logs for line in f.read_text(errors="replace").splitlines()]
    for line in lines:
        m = _CALL.match(line.strip())
        if not m:
            continue
        name, body, ret = m.group(1), m.group(2), int(m.group(3))
        paths = [_unescape(s) for s in _STRING.findall(body)]
        if name in ("open", "openat", "openat2", "creat"):
            if not paths:
                continue
            flags = body[_STRING.search(body).end():]  # what follows the path
            if name == "creat" or any(f in flags for f in ("O_WRONLY", "O_RDWR", "O_CREAT", "O_TRUNC", "O_APPEND")):
                w.opened_for_writing.append(paths[0])
        elif ret == 0 and len(paths) >= 2:
            w.renames.append((paths[0], paths[1]))
    return w
