"""Progress of a conversion on stderr."""

from __future__ import annotations

import sys
import time
from typing import Optional


class _Progress:
    """tqdm when installed and wanted, else a line every few seconds on stderr."""

    def __init__(self, total: int, enabled: Optional[bool]) -> None:
        self.total, self.done, self.failed = total, 0, 0
        self.enabled = sys.stderr.isatty() if enabled is None else enabled
        self.bar = None
        self.start = self.last = time.perf_counter()
        if self.enabled:
            try:
                from tqdm import tqdm

                self.bar = tqdm(total=total, unit="img", dynamic_ncols=True, smoothing=0.1, file=sys.stderr)
            except ImportError:
                pass

    def update(self, n: int, failed: int) -> None:
        self.done += n
        self.failed += failed
        if self.bar is not None:
            self.bar.update(n)
            if failed:
                self.bar.set_postfix(failed=self.failed, refresh=False)
        elif self.enabled:
            now = time.perf_counter()
            if now - self.last >= 5 or self.done == self.total:
                self.last = now
                rate = self.done / max(now - self.start, 1e-9)
                eta = (self.total - self.done) / rate if rate > 0 else float("inf")
                print(f"{self.done:,}/{self.total:,} images, {rate:,.0f} images/s, ETA {eta:,.0f} s, {self.failed:,} failed", file=sys.stderr)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
