"""Steps as DataLoader items: item ``(step, stream)`` is this rank's share of that stream's batch.

Loading runs in DataLoader workers (``data.workers``); every pixel is a function of the sample
index (see :mod:`.sampler`), so the result does not depend on the worker count. An unreadable
image is replaced by another image of its place, drawn from the seed, up to ``data.max_tries``
times; the item reports the replacements so the main process counts and logs them. A place
whose images all fail stops the run with the files named.
"""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any, Dict, List, Sequence

import numpy as np
import torch

from .augment import Augment
from .config import PLACE_OFFSET
from .sampler import PKSampler
from .streams import LoadError, Stream


@dataclass
class Batch:
    images: torch.Tensor  # (N, 3, S, S) normalised
    labels: torch.Tensor  # (N,) int64 place ids, offset by PLACE_OFFSET x stream
    stream: int
    step: int
    replaced: List[str]  # "path: reason -> replacement" for each unreadable image


_POOL: "dict[int, ThreadPoolExecutor]" = {}


def _pool() -> ThreadPoolExecutor:
    """One decoding pool per process (a forked DataLoader worker makes its own)."""
    pid = os.getpid()
    if pid not in _POOL:
        _POOL[pid] = ThreadPoolExecutor(max_workers=max(1, min(8, os.cpu_count() or 1)), thread_name_prefix="decode")
    return _POOL[pid]


def _try_read(stream: Stream, index: int) -> Any:
    try:
        return stream.read(index)
    except LoadError as exc:
        return exc


def load_draw(stream: Stream, sampler: PKSampler, step: int, rank: int, world: int, seed: int,
              max_tries: int) -> Dict[str, Any]:
    """The uint8 frames of one draw with unreadable images replaced."""
    draw = sampler.draw(step, rank, world)
    files = draw.files.reshape(-1)
    k = draw.files.shape[1]
    replaced: List[str] = []
    first = draw.first_sample
    if stream.input == "rgb":  # one Rust call reads, decodes, resizes and converts the whole draw
        got, why = stream.rgb_frames(files, range(first, first + len(files)), seed)
        frames: List[Any] = [LoadError(w) if w else got[j] for j, w in enumerate(why)]

        def again(f: int, j: int) -> Any:
            try:
                return stream.load(f, first + j, seed)
            except LoadError as exc:
                return exc
    else:
        frames = list(_pool().map(lambda f: _try_read(stream, int(f)), files))  # decoding releases the GIL

        def again(f: int, j: int) -> Any:
            return _try_read(stream, f)
    slot0 = first & ((1 << 20) - 1)
    for j in range(len(files)):
        place, tried, errors = int(draw.places[j // k]), [int(files[j])], []
        while isinstance(frames[j], LoadError):
            errors.append(str(frames[j]))
            nxt = sampler.replacement(step, place, slot0 + j, len(errors), tried) if len(errors) <= max_tries else -1
            if nxt < 0:
                raise LoadError(f"stream {stream.name}, place {stream.place_names[place]}: {len(errors)} images "
                                "failed: " + "; ".join(errors))
            replaced.append(f"{frames[j]} -> {stream.files[nxt]}")
            tried.append(nxt)
            frames[j] = again(nxt, j)
    if stream.input != "rgb":
        frames = stream.to_frames(frames, first, seed)
    labels = draw.stream * PLACE_OFFSET + np.repeat(draw.places, k)
    return {"frames": frames, "labels": labels, "first_sample": first, "replaced": replaced}


class StepBatches(torch.utils.data.Dataset):
    """Items ``i`` -> step ``start + i // streams``, stream ``i % streams`` (in order)."""

    def __init__(self, streams: Sequence[Stream], samplers: Sequence[PKSampler], augment: Augment, start: int,
                 stop: int, rank: int, world: int, seed: int, max_tries: int) -> None:
        self.streams, self.samplers, self.augment = list(streams), list(samplers), augment
        self.start, self.stop, self.rank, self.world, self.seed, self.max_tries = start, stop, rank, world, seed, max_tries

    def __len__(self) -> int:
        return max(self.stop - self.start, 0) * len(self.streams)

    def __getitem__(self, i: int) -> Batch:
        step, s = self.start + i // len(self.streams), i % len(self.streams)
        d = load_draw(self.streams[s], self.samplers[s], step, self.rank, self.world, self.seed, self.max_tries)
        images = self.augment(d["frames"], d["first_sample"])
        return Batch(images, torch.from_numpy(d["labels"].astype(np.int64)), s, step, d["replaced"])


def _items(batch: Batch) -> Batch:
    return batch


def _worker_init(_: int) -> None:
    torch.set_num_threads(1)


def loader(dataset: StepBatches, workers: int) -> torch.utils.data.DataLoader:
    return torch.utils.data.DataLoader(dataset, batch_size=None, shuffle=False, num_workers=workers,
                                       collate_fn=_items, worker_init_fn=_worker_init if workers else None,
                                       prefetch_factor=2 if workers else None, persistent_workers=False)


__all__ = ["Batch", "StepBatches", "load_draw", "loader"]
