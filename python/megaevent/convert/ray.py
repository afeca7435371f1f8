"""``megaevent convert`` on a Ray cluster: the same plan, manifest and guarantees as
:func:`megaevent.convert.convert`, with chunks of images converted by Ray tasks.

Every node must see ``src`` and ``dst`` at the same paths (a shared file system) and have
megaevent installed. Outputs are byte-identical to a local run: each image's randomness depends
on its relative path and the seed only. Ray is an extra (``pip install "megaevent[ray]"``); the
single-machine path never imports this module.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Dict, Iterable, Iterator, List, Optional, Tuple

import numpy as np

from .driver import convert
from .plan import Job
from .runner import BatchResult, Runner
from .settings import ConvertError, PathLike, Settings
from .summary import Summary


def _convert_chunk(sources: List[str], outputs: List[str], indices: List[int], options: Dict[str, Any], workers: int) -> BatchResult:
    """A Ray task: one chunk on the node's Rust thread pool."""
    from megaevent import _core

    return _core.convert_batch(sources, outputs, indices, _core.ConvertOptions(**options), workers)


def _failed(n: int, reason: str) -> BatchResult:
    zeros = np.zeros((n, 7), np.int64)
    return np.full(n, 2, np.uint8), np.full(n, -1, np.int64), [reason] * n, zeros, zeros


class RayRunner(Runner):
    """Keeps a bounded number of chunk tasks in flight (memory stays bounded on the driver) and
    yields them as they finish. ``cancel()`` stops submitting; tasks in flight finish."""

    def __init__(self, src: Path, dst: Path, options: Dict[str, Any], cpus_per_task: int, max_in_flight: Optional[int] = None) -> None:
        import ray

        self.ray = ray
        self.src, self.dst, self.options, self.cpus = src.resolve(), dst.resolve(), options, cpus_per_task
        self.task = ray.remote(num_cpus=cpus_per_task, max_retries=1)(_convert_chunk)
        cpus = float(ray.cluster_resources().get("CPU", 1))
        self.limit = max_in_flight or max(2, int(2 * cpus / cpus_per_task))
        self.cancelled = False

    def cancel(self) -> None:
        self.cancelled = True

    def run(self, chunks: Iterable[List[Job]]) -> Iterator[Tuple[List[Job], BatchResult]]:
        ray = self.ray
        pending = iter(chunks)
        in_flight: Dict[Any, List[Job]] = {}
        while True:
            while not self.cancelled and len(in_flight) < self.limit:
                chunk = next(pending, None)
                if chunk is None:
                    break
                ref = self.task.remote(
                    [str(self.src / j.source) for j in chunk],
                    [str(self.dst / j.output) for j in chunk],
                    [j.index for j in chunk],
                    self.options,
                    self.cpus,
                )
                in_flight[ref] = chunk
            if not in_flight:
                return
            ready, _ = ray.wait(list(in_flight), num_returns=1, timeout=0.2)
            for ref in ready:
                chunk = in_flight.pop(ref)
                try:
                    result = ray.get(ref)
                except Exception as e:  # a lost node or worker: the chunk's images are failures
                    result = _failed(len(chunk), f"Ray task failed: {type(e).__name__}: {e}")
                yield chunk, result


def convert_ray(
    src: PathLike,
    dst: PathLike,
    settings: Settings = Settings(),
    *,
    address: Optional[str] = None,
    cpus_per_task: int = 1,
    chunk_size: int = 0,
    max_in_flight: Optional[int] = None,
    **kwargs: Any,
) -> Summary:
    """:func:`megaevent.convert.convert` with Ray tasks of ``cpus_per_task`` threads each (in
    place of its ``workers``; its other arguments pass through). Uses
    the running Ray instance if there is one, else ``ray.init(address=address)`` (``"auto"``
    joins a cluster started with ``ray start``; None starts a local instance)."""
    try:
        import ray
    except ImportError as e:
        raise ConvertError('Ray is not installed: pip install "megaevent[ray]"') from e
    if cpus_per_task < 1:
        raise ConvertError(f"cpus_per_task must be >= 1, got {cpus_per_task}")
    if "workers" in kwargs:  # each task's thread count is cpus_per_task; said before Ray starts
        raise ConvertError("convert_ray takes cpus_per_task (threads per Ray task), not workers")
    if not ray.is_initialized():
        try:
            ray.init(address=address)
        except (ConnectionError, OSError, RuntimeError, ValueError) as e:  # no cluster there, or a bad address
            where = address if address is not None else "a new local instance"
            raise ConvertError(f"Ray at {where}: cannot connect: {e}") from e

    def factory(s: Path, d: Path, options: Dict[str, Any], _workers: int) -> Runner:
        return RayRunner(s, d, options, cpus_per_task, max_in_flight)

    return convert(src, dst, settings, workers=cpus_per_task, chunk_size=chunk_size or 32 * cpus_per_task, runner=factory, **kwargs)
