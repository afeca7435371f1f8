"""What a destination holds besides the settings file: outputs, the temporaries of interrupted
writes, and the lock of the run writing into it."""

from __future__ import annotations

import os
import re
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator, List, Tuple

from .. import _core, _lock
from .settings import ConvertError

#: ``.{name}.{pid}-{n}{suffix}``: the core's temporary name of the output ``name``.
_TEMP_RE = re.compile(r"^\.(?P<name>.+)\.\d+-\d+" + re.escape(_core.temp_suffix()) + r"$")


def scan_outputs(dst: Path) -> Tuple[set, List[Tuple[str, Path]]]:
    """Relative paths of the files under ``dst`` and the temporary files of interrupted writes,
    as ``(relative target, temp path)``."""
    existing = set()
    temps: List[Tuple[str, Path]] = []
    if not dst.is_dir():
        return existing, temps
    for root, _dirs, files in os.walk(dst):
        rel_root = os.path.relpath(root, dst)
        for name in files:
            rel = name if rel_root == "." else os.path.join(rel_root, name)
            m = _TEMP_RE.match(name)
            if m:
                target = m.group("name") if rel_root == "." else os.path.join(rel_root, m.group("name"))
                temps.append((Path(target).as_posix(), Path(root) / name))
            else:
                existing.add(Path(rel).as_posix())
    return existing, temps


def _temp_beside(path: Path) -> Path:
    """The temporary name of a file this process writes whole and renames onto ``path`` (swept
    like the core's temporaries if a kill leaves it)."""
    return Path(_core.temp_path(path))


def _os_reason(e: OSError) -> str:
    return e.strerror or str(e)


def lock_path(dst: Path, k: int = 0, n: int = 1) -> Path:
    """The lock file a run of shard ``k`` of ``n`` holds in ``dst`` while it runs."""
    return dst / f".megaevent-convert-{k}-of-{n}.lock"


@contextmanager
def _run_lock(dst: Path, k: int, n: int) -> Iterator[None]:
    """Holds this shard's lock on ``dst`` (creating the folder) or refuses the run: two runs of
    one shard would sweep each other's temporaries and interleave one manifest."""
    path = lock_path(dst, k, n)
    held = _lock.exclusive(path)
    try:
        dst.mkdir(parents=True, exist_ok=True)
        held.__enter__()
    except _lock.Busy as e:
        shard = "" if n == 1 else f" (shard {k}/{n})"
        raise ConvertError(f"{dst}: another megaevent convert{shard} is running into this destination (pid {e.holder}, lock {path.name}); "
                           "wait for it to finish, or use another destination") from None
    except OSError as e:
        raise ConvertError(f"{path}: cannot create the lock file: {_os_reason(e)}") from e
    try:
        yield
    finally:
        held.__exit__(None, None, None)
