"""Descriptor validation: the one place that decides what a usable descriptor set is.

A retrieval over NaN rows or unnormalised rows returns plausible-looking garbage, so every set that
enters an index or a search is checked here first: 2-D, non-empty, floating point, finite, every row of
unit L2 norm. The check walks the rows in blocks, so a memory-mapped 4.5 GB database is neither
copied whole nor left resident in the process afterwards (see :func:`release`).
"""

from __future__ import annotations

import mmap
from typing import Optional

import numpy as np

__all__ = ["DescriptorError", "check_descriptors"]

_FLOATS = (np.dtype(np.float16), np.dtype(np.float32), np.dtype(np.float64))
_BLOCK_BYTES = 8 << 20  # rows checked per step: a few MB of float32, small temporaries
RELEASE_BYTES = 64 << 20  # drop mapped pages after reading about this much


class DescriptorError(ValueError):
    """A descriptor set that cannot be searched; the message names the set, the first bad row and why."""


def release(x: np.ndarray) -> None:
    """Drop the resident pages of a read-only memory map that ``x`` views (no-op for other arrays).

    Pages read through a mapping count in the process RSS until it is closed; after a pass over a
    database file they would double the footprint of an index built from it. ``MADV_DONTNEED`` on a
    read-only shared mapping only unmaps them (the page cache keeps them; a later read refaults).
    """
    if isinstance(x, np.memmap) and x.mode in ("r", "readonly"):
        mm = getattr(x, "_mmap", None)
        if isinstance(mm, mmap.mmap) and hasattr(mmap, "MADV_DONTNEED"):
            try:
                mm.madvise(mmap.MADV_DONTNEED)
            except (OSError, ValueError):  # closed or unsupported: nothing to give back
                pass


def check_shape(x: object, name: str, *, dim: Optional[int] = None) -> np.ndarray:
    """``x`` as an array once its shape and dtype are acceptable (no pass over the values)."""
    a = x if isinstance(x, np.ndarray) else np.asarray(x)
    if a.ndim != 2:
        raise DescriptorError(f"{name}: expected a 2-D array (rows x dimension), got shape {a.shape}")
    if a.shape[0] == 0:
        raise DescriptorError(f"{name}: empty (0 rows)")
    if a.shape[1] == 0:
        raise DescriptorError(f"{name}: dimension 0")
    if a.dtype not in _FLOATS:
        raise DescriptorError(f"{name}: dtype {a.dtype} refused; descriptors must be float16, float32 or float64")
    if dim is not None and a.shape[1] != dim:
        raise DescriptorError(f"{name}: dimension {a.shape[1]}, expected {dim}")
    return a


def checked(
    x: object, name: str, *, dim: Optional[int] = None, atol: float = 1e-3, row0: int = 0, rows: Optional[np.ndarray] = None
) -> np.ndarray:
    """:func:`check_descriptors` that numbers rows from ``row0`` (or by ``rows``) in its messages."""
    a = check_shape(x, name, dim=dim)
    n, d = a.shape
    same = a.dtype == np.float32 and a.flags.c_contiguous
    out = a if same else np.empty((n, d), np.float32)
    step = max(1, _BLOCK_BYTES // (4 * d))
    since_release = 0
    for i in range(0, n, step):
        block = out[i : i + step]
        if not same:
            block[...] = a[i : i + step]
        norm = np.sqrt(np.einsum("ij,ij->i", block, block))
        bad = ~(np.abs(norm - 1.0) <= atol)  # NaN and inf rows fail this too
        if bad.any():
            r = int(np.argmax(bad))
            row = block[r]
            what = "NaN" if np.isnan(row).any() else "inf" if np.isinf(row).any() else None
            where = int(rows[i + r]) if rows is not None else row0 + i + r
            if what:
                raise DescriptorError(f"{name}: row {where} has {what}")
            raise DescriptorError(
                f"{name}: row {where} has L2 norm {float(norm[r]):.6g}, not 1 (tolerance {atol:g}); L2-normalise the descriptors"
            )
        since_release += block.nbytes
        if since_release >= RELEASE_BYTES:
            release(a)
            since_release = 0
    release(a)
    return out


def check_descriptors(x: object, name: str = "descriptors", *, dim: Optional[int] = None, atol: float = 1e-3) -> np.ndarray:
    """Validate a descriptor set and return it as a C-contiguous float32 array.

    Refuses (with a :class:`DescriptorError` naming ``name``, the first offending row and what is
    wrong) anything but a non-empty 2-D float16/float32/float64 array whose rows are finite with L2
    norm within ``atol`` of 1, and a dimension other than ``dim`` when given. A float32 C-contiguous
    input comes back as the same object (no copy); others are converted block by block.
    """
    return checked(x, name, dim=dim, atol=atol)
