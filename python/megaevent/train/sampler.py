"""P x K sampling: each step, P places of a stream and K images of each, from one seed.

Everything a step draws is a pure function of ``(seed, stream, step)``: an "epoch" is one pass
over a random permutation of the stream's places (of one group for SF-XL, whose epochs cycle
through its groups), step ``s`` takes the next P places of it, and each place picks K of its
images without replacement. So a run is reproducible, a resumed run needs only its step to
continue exactly, and the global batch does not depend on how many ranks share it: rank ``r``
of ``w`` takes places ``[r P / w, (r + 1) P / w)`` of it.

Draw ``j`` of a step (image ``k`` of place slot ``i`` is ``j = i K + k``) has the sample index
``(step << 28) | (stream << 20) | j``: the augmentation and the on-the-fly I2E of that image are
seeded by it, so neither worker count nor batch split changes a pixel.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from typing import List, Tuple

import numpy as np

from .streams import Stream, StreamError

_SLOT_BITS, _STREAM_BITS = 20, 8


def derive(seed: int, *keys: object) -> int:
    """A 63-bit seed for one use of the run's seed (``derive(seed, "i2e")``), so the kernels seeded
    by the same sample index draw independent numbers."""
    digest = hashlib.blake2b(repr((int(seed),) + keys).encode(), digest_size=8).digest()
    return int.from_bytes(digest, "little") >> 1


def sample_index(step: int, stream: int, slot: int) -> int:
    """The index that seeds draw ``slot`` of ``stream`` at ``step`` (I2E, noise, swap, crop)."""
    return (int(step) << (_SLOT_BITS + _STREAM_BITS)) | (int(stream) << _SLOT_BITS) | int(slot)


@dataclass(frozen=True)
class Draw:
    """One rank's share of one stream's batch: ``files[i, k]`` is image k of place ``places[i]``."""

    stream: int
    step: int
    places: np.ndarray  # (P / world,) place indices within the stream
    files: np.ndarray  # (P / world, K) file indices
    first_sample: int  # sample index of files[0, 0]; the rest follow row-major


class PKSampler:
    """P places x K images of one stream per step (see the module docstring)."""

    def __init__(self, stream: Stream, index: int, places_per_batch: int, images_per_place: int, seed: int) -> None:
        self.stream, self.index, self.P, self.K, self.seed = stream, int(index), int(places_per_batch), int(images_per_place), int(seed)
        if self.P * self.K >= 1 << _SLOT_BITS or self.index >= 1 << _STREAM_BITS:
            raise StreamError(f"stream {stream.name}: P x K = {self.P * self.K} draws a step is more than {1 << _SLOT_BITS}")
        groups = stream.groups if stream.groups is not None else [np.arange(len(stream), dtype=np.int64)]
        self.groups = [g for g in groups if len(g) >= self.P]
        if not self.groups:
            biggest = max((len(g) for g in groups), default=0)
            what = f"its largest group has {biggest}" if stream.groups is not None else f"it has {len(stream)}"
            raise StreamError(f"stream {stream.name} ({stream.root}): needs at least P = {self.P} usable places a step, "
                              f"{what} ({stream.describe()})")
        self.steps_per_epoch = np.asarray([len(g) // self.P for g in self.groups], np.int64)
        self.cycle = np.concatenate([[0], np.cumsum(self.steps_per_epoch)])

    def _rng(self, *keys: int) -> np.random.Generator:
        return np.random.default_rng([self.seed, self.index, *(int(k) for k in keys)])

    def epoch_of(self, step: int) -> Tuple[int, int]:
        """``(epoch, step within it)``; epoch ``e`` uses group ``e mod groups``."""
        cycles, rest = divmod(int(step), int(self.cycle[-1]))
        g = int(np.searchsorted(self.cycle, rest, side="right") - 1)
        return cycles * len(self.groups) + g, rest - int(self.cycle[g])

    def places_at(self, step: int) -> np.ndarray:
        epoch, within = self.epoch_of(step)
        group = self.groups[epoch % len(self.groups)]
        order = self._rng(0, epoch).permutation(len(group))
        return group[order[within * self.P:(within + 1) * self.P]]

    def draw(self, step: int, rank: int = 0, world: int = 1) -> Draw:
        if self.P % world:
            raise StreamError(f"stream {self.stream.name}: P = {self.P} places do not split evenly over {world} ranks")
        places = self.places_at(step)
        files = np.empty((self.P, self.K), np.int64)
        for i, p in enumerate(places):
            own = self.stream.places[int(p)]
            files[i] = self._rng(1, step, p).choice(own, self.K, replace=len(own) < self.K)
        share = self.P // world
        part = slice(rank * share, (rank + 1) * share)
        return Draw(self.index, int(step), places[part], files[part], sample_index(step, self.index, rank * share * self.K))

    def replacement(self, step: int, place: int, slot: int, attempt: int, exclude: List[int]) -> int:
        """Another image of ``place`` for draw ``slot`` after ``attempt`` failures; -1 when none is left."""
        own = [int(f) for f in self.stream.places[int(place)] if int(f) not in exclude]
        if not own:
            return -1
        return own[int(self._rng(2, step, slot, attempt).integers(len(own)))]


__all__ = ["Draw", "PKSampler", "derive", "sample_index"]
