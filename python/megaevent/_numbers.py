"""Whole-number arguments: a fraction, NaN, infinity or text is an error naming the argument,
never a silent truncation."""

from __future__ import annotations

from typing import Optional, Tuple

import numpy as np


def integer(value) -> Optional[int]:
    """`value` as an int when it is a whole number, else None for the caller to name."""
    if isinstance(value, (str, bytes)):
        return None
    try:
        whole = int(value)
    except (TypeError, ValueError, OverflowError):  # OverflowError: an infinity
        return None
    return whole if whole == value else None


def not_whole(arr: np.ndarray) -> np.ndarray:
    """Mask of the entries of a numeric array that are not whole numbers (fractions, NaN, inf);
    all False for an integer array."""
    if arr.dtype.kind != "f":
        return np.zeros(arr.shape, bool)
    return ~(np.isfinite(arr) & (arr == np.round(arr)))


def seeds(seed, first_index, count: int) -> Tuple[int, int]:
    """`(seed, first_index)` as u64s for a call over `count` items: item `i` draws from
    `(seed, first_index + i)`, so the last index must fit a u64 too (it would wrap onto item 0's)."""
    s, f = integer(seed), integer(first_index)
    if s is None or f is None or not (0 <= s < 2**64 and 0 <= f and f + max(count, 1) <= 2**64):
        items = f"{count} item" + ("s" if count != 1 else "")
        raise ValueError(f"seed and first_index must be whole numbers in [0, 2**64), first_index + {items} included, got {seed!r} and {first_index!r}")
    return s, f
