"""Minimal PNG writing with the standard library, so the core install needs numpy only."""

from __future__ import annotations

import os
import struct
import secrets
import zlib
from pathlib import Path
from typing import Union

import numpy as np


def encode_png(image: np.ndarray, level: int = 6) -> bytes:
    """PNG bytes of an ``(H, W)`` or ``(H, W, 3)`` uint8 image."""
    image = np.ascontiguousarray(image)
    if image.dtype != np.uint8 or image.ndim not in (2, 3) or (image.ndim == 3 and image.shape[2] != 3):
        raise ValueError(f"PNG needs a uint8 (H, W) or (H, W, 3) image, got {image.dtype} {image.shape}")
    h, w = image.shape[:2]
    colour = 2 if image.ndim == 3 else 0
    rows = image.reshape(h, -1)
    raw = np.concatenate([np.zeros((h, 1), np.uint8), rows], axis=1).tobytes()

    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)

    header = struct.pack(">IIBBBBB", w, h, 8, colour, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", header) + chunk(b"IDAT", zlib.compress(raw, level)) + chunk(b"IEND", b"")


def _create_temp(path: Path) -> "tuple[int, Path]":
    """A new, empty temporary file beside ``path``, opened for writing. Created with
    ``os.open(..., 0o666)`` so it gets the mode a plain ``open(path, "wb")`` would
    (``0o666 & ~umask``), not ``tempfile.mkstemp``'s private 0600."""
    flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_BINARY", 0) | getattr(os, "O_CLOEXEC", 0)
    for _ in range(100):
        tmp = path.parent / f".{path.name}.{secrets.token_hex(4)}.part"
        try:
            return os.open(tmp, flags, 0o666), tmp
        except FileExistsError:
            continue
    raise FileExistsError(f"no free temporary name beside {path}")


def write_atomic(path: Union[str, Path], data: bytes) -> None:
    """Writes ``data`` to a temporary file beside ``path`` and renames it into place, so a
    reader never sees a half-written file. The file gets the mode a plain ``open()`` would
    give it (``0o666`` less the umask)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = _create_temp(path)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        os.replace(tmp, path)
    except OSError as e:
        tmp.unlink(missing_ok=True)
        if e.filename is None:  # a failed write (disk full, file too large) names no file
            raise OSError(e.errno, e.strerror, str(path)) from e
        raise
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
