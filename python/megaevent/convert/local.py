"""The runner of a conversion on this machine: the core's thread pool, fed from a background thread."""

from __future__ import annotations

import queue
import threading
from pathlib import Path
from typing import Any, Dict, Iterable, Iterator, List, Tuple

from .. import _core
from .plan import Job
from .runner import BatchResult, Runner


class LocalRunner(Runner):
    """Runs chunks on this machine's Rust thread pool. One background thread calls the core so
    the main thread stays free for signals, the progress bar and the manifest while the next
    chunk converts."""

    def __init__(self, src: Path, dst: Path, options: Dict[str, Any], workers: int) -> None:
        self.src, self.dst, self.workers = src, dst, workers
        self.options = _core.ConvertOptions(**options)
        self.flag = _core.CancelFlag()
        self.forced = False

    def cancel(self) -> None:
        self.flag.set()

    def abandon(self) -> None:
        self.forced = True
        self.flag.set()

    def run(self, chunks: Iterable[List[Job]]) -> Iterator[Tuple[List[Job], BatchResult]]:
        results: "queue.Queue[Any]" = queue.Queue(maxsize=2)
        done = object()

        def put(item: Any) -> None:
            while True:  # a consumer that left (a forced exit) takes nothing more: drop it
                try:
                    results.put(item, timeout=0.2)
                    return
                except queue.Full:
                    if self.forced:
                        return

        def work() -> None:
            try:
                for chunk in chunks:
                    if self.flag.is_set():
                        break
                    res = _core.convert_batch(
                        [str(self.src / j.source) for j in chunk],
                        [str(self.dst / j.output) for j in chunk],
                        [j.index for j in chunk],
                        self.options,
                        self.workers,
                        self.flag,
                    )
                    put((chunk, res))
                put(done)
            except BaseException as e:  # surfaced in the caller's thread
                put(e)

        thread = threading.Thread(target=work, name="megaevent-convert", daemon=True)
        thread.start()
        try:
            while True:
                try:
                    item = results.get(timeout=0.2)
                except queue.Empty:
                    continue
                if item is done:
                    break
                if isinstance(item, BaseException):
                    raise item
                yield item
        except KeyboardInterrupt:  # a forced exit
            self.abandon()
            raise
        finally:
            # Reached early only on an error or a forced exit: stop. On an error let the worker
            # finish its images in flight; on a forced exit leave at once (the thread is a daemon,
            # and the outputs it still writes appear whole or not at all).
            self.flag.set()
            while not self.forced and thread.is_alive():
                try:
                    results.get(timeout=0.1)
                except queue.Empty:
                    pass
            if not self.forced:
                thread.join()
