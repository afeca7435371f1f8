"""argparse types the commands share: numbers refused at parse time, with the option named by argparse."""

from __future__ import annotations

import argparse
import math
import sys
from typing import Callable


def failure(command: str, default_code: int) -> Callable[..., int]:
    """The ``_fail(message, code)`` of ``megaevent COMMAND``: one line on stderr, never a
    traceback, and the exit status to return (``default_code`` unless the call names one)."""

    def fail(message: str, code: int = default_code) -> int:
        print(f"megaevent {command}: error: {message}", file=sys.stderr)
        return code

    return fail


def _int(text: str) -> int:
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"invalid int value: {text!r}") from None


def positive_int(text: str) -> int:
    """A whole number >= 1."""
    value = _int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be a positive whole number (>= 1), got {value}")
    return value


def count(text: str) -> int:
    """A whole number >= 0."""
    value = _int(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be a whole number >= 0, got {value}")
    return value


def positive_float(text: str) -> float:
    """A finite number > 0 (NaN and infinity refused)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"invalid number: {text!r}") from None
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"must be a positive number, got {text}")
    return value
