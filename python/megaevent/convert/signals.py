"""Ctrl-C and SIGTERM during a conversion."""

from __future__ import annotations

import signal
import threading
from typing import Any, Callable, Dict, Optional


def _install_handlers(handler: Callable[[int, Any], None]) -> Optional[Dict[int, Any]]:
    """Ctrl-C and SIGTERM (a scheduler's time limit) stop the run between images. Signal
    handlers can only be set from the main thread; elsewhere the defaults stay."""
    if threading.current_thread() is not threading.main_thread():
        return None
    previous = {}
    for sig in (signal.SIGINT, signal.SIGTERM):
        try:
            previous[sig] = signal.signal(sig, handler)
        except (ValueError, OSError):
            pass
    return previous


def _restore_handlers(previous: Optional[Dict[int, Any]]) -> None:
    for sig, old in (previous or {}).items():
        signal.signal(sig, old)
