"""What runs the chunks of a conversion: the interface the local and the Ray runners share."""

from __future__ import annotations

from pathlib import Path
from typing import Any, Callable, Dict, Iterable, Iterator, List, Optional, Tuple

import numpy as np

from .plan import Job

BatchResult = Tuple[np.ndarray, np.ndarray, List[Optional[str]], np.ndarray, np.ndarray]


class Runner:
    """Runs chunks of jobs somewhere and yields ``(chunk, result)`` as they finish (any order);
    after ``cancel()`` it yields what is in flight, with unstarted jobs marked cancelled, and
    stops. ``result`` is what ``_core.convert_batch`` returns."""

    def cancel(self) -> None:
        raise NotImplementedError

    def abandon(self) -> None:
        """A forced exit (a second Ctrl-C): stop as ``cancel()`` does, and let the caller leave
        without waiting for the images in flight."""
        self.cancel()

    def run(self, chunks: Iterable[List[Job]]) -> Iterator[Tuple[List[Job], BatchResult]]:
        raise NotImplementedError


#: Builds the runner of a conversion from ``(src, dst, core options, workers)``.
RunnerFactory = Callable[[Path, Path, Dict[str, Any], int], Runner]
