"""Descriptors of frame sets: batched MegaEvent inference into a resumable, memory-mapped cache.

Frames are produced by :meth:`FrameSet.load` in DataLoader workers (the Rust kernels render
and decode there, one torch thread each) and preprocessed as the model's own transform; the
forward runs on CUDA under fp16 autocast where present, on the CPU otherwise.

The cache is a folder per (checkpoint, set, frame options, preprocessing) key holding
``descriptors.npy`` (float32, memory-mapped) and ``done.npy`` (one byte a row). Rows are marked
done only after their descriptors were flushed, so a run killed at any point resumes with what
it had. Under ``torchrun`` each rank describes every ``world``-th pending batch into the same
files; rank 0 creates them before the others open them.
"""

from __future__ import annotations

import functools
import hashlib
import json
import sys
import time
from pathlib import Path
from typing import Any, List, Optional, Sequence, Tuple, Union

import numpy as np
import torch
import torch.nn.functional as F
from numpy.lib.format import open_memmap

from .._atomic import atomic_path, write_atomic
from ..model import MegaEvent, preprocess
from .sets import FrameSet

PathLike = Union[str, Path]
CACHE_VERSION = 1
FLUSH_EVERY_S = 10.0


def checkpoint_sha256(path: PathLike) -> str:
    """SHA-256 of a checkpoint file, or of a saved model folder's ``model.safetensors`` + ``config.json``."""
    p = Path(path)
    files = [p] if p.is_file() else [f for f in (p / "model.safetensors", p / "config.json") if f.is_file()]
    h = hashlib.sha256()
    for f in files:
        with open(f, "rb") as fh:
            for block in iter(functools.partial(fh.read, 1 << 22), b""):
                h.update(block)
    return h.hexdigest()


def _dist() -> Tuple[int, int]:
    if torch.distributed.is_available() and torch.distributed.is_initialized():
        return torch.distributed.get_rank(), torch.distributed.get_world_size()
    return 0, 1


def _barrier() -> None:
    if _dist()[1] > 1:
        torch.distributed.barrier()


def cache_key(model: MegaEvent, frames: FrameSet, checkpoint_sha: str) -> str:
    spec = {"version": CACHE_VERSION, "checkpoint": checkpoint_sha, "set": frames.fingerprint, "image_size": model.image_size,
            "mean": model.mean, "std": model.std, "dim": model.descriptor_dim}
    return hashlib.sha256(json.dumps(spec, sort_keys=True).encode()).hexdigest()[:32]


class DescriptorCache:
    """``descriptors.npy`` + ``done.npy`` of one key under ``root``."""

    def __init__(self, root: PathLike, key: str, n: int, dim: int, about: Optional[dict] = None) -> None:
        self.folder = Path(root) / key
        self.n, self.dim, self.about = int(n), int(dim), about or {}
        self.desc_path, self.done_path = self.folder / "descriptors.npy", self.folder / "done.npy"

    def _fits(self) -> bool:
        try:
            d = np.load(self.desc_path, mmap_mode="r")
            m = np.load(self.done_path, mmap_mode="r")
            return d.shape == (self.n, self.dim) and d.dtype == np.float32 and m.shape == (self.n,)
        except (OSError, ValueError):
            return False

    def create(self) -> None:
        """Creates (or replaces a damaged or mismatched) cache; each file appears by rename."""
        if self._fits():
            return
        self.folder.mkdir(parents=True, exist_ok=True)
        for path, shape, dtype in ((self.desc_path, (self.n, self.dim), np.float32), (self.done_path, (self.n,), np.uint8)):
            with atomic_path(path) as tmp:
                arr = open_memmap(tmp, mode="w+", dtype=dtype, shape=shape)
                arr.flush()
                del arr
        write_atomic(self.folder / "about.json", (json.dumps({**self.about, "rows": self.n, "dim": self.dim}, indent=2) + "\n").encode())

    def open(self) -> Tuple[np.memmap, np.memmap]:
        return open_memmap(self.desc_path, mode="r+"), open_memmap(self.done_path, mode="r+")


class _Batches(torch.utils.data.Dataset):
    """Item ``i``: the rows of batch ``i`` and their preprocessed ``(B, 3, S, S)`` tensor."""

    def __init__(self, frames: FrameSet, batches: List[np.ndarray], transform: Any) -> None:
        self.frames, self.batches, self.transform = frames, batches, transform

    def __len__(self) -> int:
        return len(self.batches)

    def __getitem__(self, i: int) -> Tuple[np.ndarray, torch.Tensor]:
        rows = self.batches[i]
        return rows, self.transform(self.frames.load(rows))


def _worker_init(_: int) -> None:
    torch.set_num_threads(1)  # the workers render; the forward owns the cores


def describe(model: MegaEvent, frames: FrameSet, *, checkpoint_sha: str, cache_dir: PathLike, batch_size: int = 16,
             device: Union[str, torch.device] = "cpu", workers: int = 0, progress: bool = True) -> np.ndarray:
    """``(len(frames), model.descriptor_dim)`` float32 unit descriptors (a read-only memory map).

    Rows already in the cache are not recomputed. Under an initialised process group every
    rank computes its share and all ranks return the complete array."""
    rank, world = _dist()
    device = torch.device(device)
    n, dim = len(frames), model.descriptor_dim
    key = cache_key(model, frames, checkpoint_sha)
    cache = DescriptorCache(cache_dir, key, n, dim, {"set": frames.source, "name": frames.name, "checkpoint_sha256": checkpoint_sha})
    if rank == 0:
        cache.create()
    _barrier()
    desc, done = cache.open()
    starts = range(0, n, batch_size)
    pending = [np.arange(s, min(s + batch_size, n)) for s in starts if not done[s:s + batch_size].all()]
    _barrier()  # every rank has read the same done mask before any writes to it
    mine = pending[rank::world]
    if mine:
        transform = functools.partial(preprocess, image_size=model.image_size, mean=model.mean, std=model.std)
        loader = torch.utils.data.DataLoader(_Batches(frames, mine, transform), batch_size=None, shuffle=False,
                                             num_workers=int(workers), worker_init_fn=_worker_init if workers else None,
                                             pin_memory=device.type == "cuda", persistent_workers=False)
        unflushed: List[np.ndarray] = []
        last_flush = time.monotonic()

        def flush() -> None:
            if unflushed:
                desc.flush()
                rows = np.concatenate(unflushed)
                done[rows] = 1
                done.flush()
                unflushed.clear()

        bar = _progress(sum(len(b) for b in mine), f"describe {frames.name}" + (f" (rank {rank}/{world})" if world > 1 else ""),
                        progress and rank == 0, len(frames) - sum(len(b) for b in pending))
        was_training = model.training
        model.eval()
        try:
            with torch.inference_mode():
                for rows, x in loader:
                    x = x.to(device, non_blocking=True)
                    with torch.autocast("cuda", dtype=torch.float16, enabled=device.type == "cuda"):
                        d = model(x)
                    d = F.normalize(d.float(), dim=-1).cpu().numpy()
                    rows = np.asarray(rows)
                    desc[rows] = d
                    unflushed.append(rows)
                    bar.update(len(rows))
                    if time.monotonic() - last_flush > FLUSH_EVERY_S:
                        flush()
                        last_flush = time.monotonic()
        finally:
            flush()  # what was computed survives an interrupt
            bar.close()
            model.train(was_training)
    if world > 1:
        print(f"rank {rank}/{world}: described {sum(len(b) for b in mine)} of {n} frames of {frames.name}", file=sys.stderr)
    _barrier()
    del desc
    mask = np.load(cache.done_path, mmap_mode="r")
    if not mask.all():
        missing = int((mask == 0).sum())
        raise RuntimeError(f"{frames.source}: {missing} descriptors are still missing from the cache {cache.folder}")
    return np.load(cache.desc_path, mmap_mode="r")


class _NoBar:
    def update(self, n: int) -> None:
        pass

    def close(self) -> None:
        pass


def _progress(total: int, desc: str, enabled: bool, initial: int = 0) -> Any:
    if not enabled:
        return _NoBar()
    try:
        from tqdm import tqdm
    except ImportError:
        return _NoBar()
    return tqdm(total=total, desc=desc, unit="frame", file=sys.stderr, dynamic_ncols=True,
                postfix={"cached": initial} if initial else None)


def describe_frames(model: MegaEvent, frames: Sequence[np.ndarray], *, device: Union[str, torch.device] = "cpu",
                    batch_size: int = 16) -> np.ndarray:
    """Descriptors of uint8 frames in memory (no cache): for scripts and tests."""
    device = torch.device(device)
    out = []
    with torch.inference_mode():
        for s in range(0, len(frames), batch_size):
            x = model.preprocess(list(frames[s:s + batch_size])).to(device)
            with torch.autocast("cuda", dtype=torch.float16, enabled=device.type == "cuda"):
                d = model(x)
            out.append(F.normalize(d.float(), dim=-1).cpu().numpy())
    return np.concatenate(out) if out else np.zeros((0, model.descriptor_dim), np.float32)
