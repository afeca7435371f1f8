"""Planning a conversion: the images under the source, their outputs and random streams, and a
shard's share of them."""

from __future__ import annotations

import hashlib
import os
import re
from pathlib import Path
from typing import Dict, Iterator, List, Optional, Sequence, Tuple

from .settings import ConvertError

IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png")


class Job:
    """One planned conversion; paths are relative to the source and destination folders.
    Slotted: a plan holds one per image of a dataset."""

    __slots__ = ("source", "output", "index")

    def __init__(self, source: str, output: str, index: int) -> None:
        self.source, self.output, self.index = source, output, index

    def __repr__(self) -> str:
        return f"Job({self.source!r}, {self.output!r}, {self.index})"


def parse_shard(text: str) -> Tuple[int, int]:
    """``"K/N"`` with ``0 <= K < N`` (job-array style: ``--shard $SLURM_ARRAY_TASK_ID/N``)."""
    m = re.fullmatch(r"\s*(\d+)\s*/\s*(\d+)\s*", text)
    if not m:
        raise ConvertError(f"shard must look like K/N, got {text!r}")
    k, n = int(m.group(1)), int(m.group(2))
    if n < 1 or not 0 <= k < n:
        raise ConvertError(f"shard {k}/{n}: need 0 <= K < N")
    return k, n


def image_index(rel: str) -> int:
    """The random stream of an image: blake2b-64 of its relative path (UTF-8)."""
    digest = hashlib.blake2b(rel.encode("utf-8", "surrogateescape"), digest_size=8).digest()
    return int.from_bytes(digest, "little")


def find_images(
    src: Path,
    exclude: Optional[Path] = None,
    problems: Optional[List[Tuple[str, str]]] = None,
    notes: Optional[List[str]] = None,
) -> List[str]:
    """Relative POSIX paths of the images under ``src``, sorted by code point. Hidden files and
    folders (names starting with ``.``, e.g. macOS ``._x.jpg``) are skipped, and so is ``exclude``
    (the destination, and anything inside it, should a folder or a link of the source lead
    there).

    Symbolic links to folders are followed, as if the folder were there; a link back to a folder
    it lies in (a cycle) is not, and is reported in ``notes``. An image name that is not a regular
    file (a FIFO, a socket, a device, a broken link) is never opened: it goes to ``problems`` as
    ``(relative path, reason)``."""
    found: List[str] = []
    exclude_real = os.path.realpath(exclude) if exclude is not None else None

    def excluded(real: str) -> bool:
        return exclude_real is not None and (real == exclude_real or real.startswith(exclude_real.rstrip(os.sep) + os.sep))

    def walk(folder: str, rel_root: str, ancestors: Tuple[Tuple[int, int], ...]) -> None:
        try:
            with os.scandir(folder) as it:
                entries = sorted(it, key=lambda e: e.name)
        except OSError as e:
            if not ancestors[1:]:  # the source itself
                raise
            if notes is not None:
                notes.append(f"{rel_root}: folder skipped, cannot be read ({e.strerror or e})")
            return
        for entry in entries:
            if entry.name.startswith("."):
                continue
            rel = entry.name if not rel_root else f"{rel_root}/{entry.name}"
            try:
                is_dir = entry.is_dir()  # follows links
            except OSError:
                is_dir = False
            if is_dir:
                real = os.path.realpath(entry.path)
                if excluded(real):
                    continue
                try:
                    st = os.stat(entry.path)
                except OSError:
                    continue
                key = (st.st_dev, st.st_ino)
                if key in ancestors:
                    if notes is not None:
                        notes.append(f"{rel}: link to a folder it lies in ({os.readlink(entry.path) if entry.is_symlink() else real}) not followed")
                    continue
                walk(entry.path, rel, ancestors + (key,))
                continue
            if not entry.name.lower().endswith(IMAGE_SUFFIXES):
                continue
            try:
                regular = entry.is_file()  # follows links
            except OSError:
                regular = False
            if regular:
                found.append(rel)
            elif problems is not None:
                problems.append((rel, _not_regular(entry.path)))

    top = os.stat(src)
    walk(os.fspath(src), "", ((top.st_dev, top.st_ino),))
    found.sort()
    return found


def _not_regular(path: str) -> str:
    """Why ``path`` is not read as an image."""
    import stat

    try:
        mode = os.stat(path).st_mode
    except OSError as e:
        if os.path.islink(path):
            return f"broken symbolic link ({e.strerror or e}); not read"
        return f"cannot be read ({e.strerror or e})"
    kind = (
        "a FIFO (named pipe)" if stat.S_ISFIFO(mode)
        else "a socket" if stat.S_ISSOCK(mode)
        else "a device" if stat.S_ISCHR(mode) or stat.S_ISBLK(mode)
        else "not a regular file"
    )
    return f"{kind}, not an image file; not read"


def plan_jobs(sources: Sequence[str], suffix: str, shard: Tuple[int, int] = (0, 1)) -> Tuple[List[Job], List[Tuple[str, str, str]]]:
    """Jobs of one shard and the sources that cannot be converted because their output name is
    taken by another source (``a.jpg`` and ``a.png`` both become ``a.png``): those are
    ``(source, output, reason)``. Collisions are resolved on the whole sorted list, before
    sharding, so every shard agrees on them."""
    k, n = shard
    owner: Dict[str, str] = {}
    jobs: List[Job] = []
    clashes: List[Tuple[str, str, str]] = []
    for i, rel in enumerate(sources):
        out = str(Path(rel).with_suffix(suffix).as_posix())
        first = owner.setdefault(out.lower(), rel)  # lower(): also clashes on case-insensitive disks
        mine = i % n == k
        if first != rel:
            if mine:
                clashes.append((rel, out, f"output name {out} is also the output of {first}; rename one of them"))
            continue
        if mine:
            jobs.append(Job(rel, out, image_index(rel)))
    return jobs, clashes


def _chunks(jobs: List[Job], size: int) -> Iterator[List[Job]]:
    for i in range(0, len(jobs), size):
        yield jobs[i : i + size]
